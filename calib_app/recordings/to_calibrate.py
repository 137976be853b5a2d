"""A Recording -> the files ``run_calibrate`` reads, and the calibration YAML rewritten for the recording.

``prepare`` writes, into a temporary folder, each picked frame's scan moved to its image's time (motion compensated
and de-skewed when the recording has odometry, so that calibrate finds the rig's static extrinsic), the image, one
camera_info.yaml and the initial guess; calibrate writes its YAML there too. ``finish`` then writes the final YAML
to ``--out`` with the recording's frame ids and provenance (the recording, topics, picked stamps instead of the
temporary files) and the URDF / ROS 2 launch snippets beside it; the temporary folder is removed either way.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from calib_app.errors import InputError
from calib_app.io.atomic import atomic_write_text
from calib_app.io.calibration import read_calibration, write_calibration
from calib_app.io.clouds import write_cloud
from calib_app.io.images import write_image
from calib_app.recordings.exports import write_exports
from calib_app.recordings.frames import Recording
from calib_app.recordings.rig_writer import camera_info_yaml

SINGLE_FRAME_METHODS = ("learned", "distance")  # without an initial guess these search one frame only


@dataclass
class CalibrateFiles:
    """What run_calibrate takes: clouds, images (one per frame), intrinsics, init (or None), out (temporary)."""

    recording: Recording
    folder: Path
    clouds: list[str]
    images: list[str]
    intrinsics: str
    init: str | None
    out: str
    note: str = ""

    def cleanup(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


def check_out(out: str | Path) -> Path:
    """InputError unless ``out`` is a .yaml/.yml path that is not a folder (checked before the recording is read)."""
    out = Path(out)
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise InputError(out, "--out must end in .yaml or .yml")
    if out.is_dir():
        raise InputError(out, "--out is a folder; give a .yaml file path")
    return out


def prepare(rec: Recording, out: str | Path, init_from_tf: bool = False, init: str | Path | None = None,
            method: str = "auto") -> CalibrateFiles:
    """Write the recording's frames as calibrate's input files in a temporary folder beside ``out``."""
    if init_from_tf:
        tf_start(rec)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix=f".{out.stem}.frames.", dir=out.parent))
    files = CalibrateFiles(rec, folder, [], [], str(folder / "camera_info.yaml"), None, str(folder / "calib.yaml"))
    try:
        frames = rec.frames
        if init is None and not init_from_tf and method in SINGLE_FRAME_METHODS and len(frames) > 1:
            files.note = (f"without an initial guess --method {method} searches one frame: frame {frames[0].name} "
                          f"of the {len(frames)} picked (--init or --init-from-tf scores all of them together)")
            frames = frames[:1]
        for f in frames:
            cloud = files.folder / f"{f.name}.pcd"
            write_cloud(cloud, f.cloud_at_image_time())
            image = files.folder / f"{f.name}.png"
            write_image(image, f.image)
            files.clouds.append(str(cloud))
            files.images.append(str(image))
        atomic_write_text(files.intrinsics, camera_info_yaml(rec))
        if init_from_tf:
            files.init = str(folder / "init.txt")
            atomic_write_text(files.init, "\n".join(" ".join(repr(float(x)) for x in row) for row in rec.T_init)
                              + "\n")
        elif init is not None:
            files.init = str(init)
    except BaseException:
        files.cleanup()
        raise
    return files


def tf_start(rec: Recording) -> np.ndarray:
    """The recording's own LiDAR -> camera transform (4, 4) for --init-from-tf; InputError when it has none."""
    if rec.T_init is None:
        raise InputError(rec.source, f"--init-from-tf: {init_source(rec)} has no transform between "
                                     f"{rec.lidar_frame!r} and {rec.camera_frame!r}"
                         + (f" (camera {rec.camera_name}: no T_cam_lidar.txt or meta.yaml static_T_cam_lidar)"
                            if rec.kind == "rig" else ""))
    return rec.T_init


def init_source(rec: Recording) -> str:
    """Where --init-from-tf takes the start from: "/tf_static", "the dataset's calibration" or "the rig folder"."""
    return {"ros1": "/tf_static", "ros2": "/tf_static", "rig": "the rig folder"}.get(rec.kind,
                                                                                      "the dataset's calibration")


def recording_inputs(rec: Recording, files: CalibrateFiles, init_from_tf: bool) -> dict[str, Any]:
    """The provenance inputs of a calibration from a recording (a rig folder's also name the camera)."""
    label = {"/tf_static": "/tf_static", "the rig folder": "rig folder static_T_cam_lidar"}.get(
        init_source(rec), "dataset calibration")
    return {"recording": rec.source, "recording_kind": rec.kind, **{f"{k}_topic": v for k, v in rec.topics.items()},
            **({"camera": rec.camera_name} if rec.kind == "rig" else {}),
            "frames": [{"name": f.name, "scan_s": f.scan_s, "image_s": f.image_s,
                        "moved_to_image_time": not np.allclose(f.motion_T_lidar, np.eye(4), atol=1e-12)}
                       for f in rec.frames if str(Path(files.folder) / f"{f.name}.pcd") in files.clouds],
            "init": label if init_from_tf else files.init}


def finish(files: CalibrateFiles, out: str | Path, paths: dict[str, Any], init_from_tf: bool) -> dict[str, Any]:
    """Write the final YAML at ``out`` (frame ids, provenance of the recording) and the snippets beside it."""
    rec = files.recording
    calib = read_calibration(files.out)
    provenance = dict(calib.provenance)
    inputs = recording_inputs(rec, files, init_from_tf)
    provenance["inputs"] = {k: v for k, v in inputs.items() if v is not None}
    calib.provenance = provenance
    calib.lidar_frame, calib.camera_frame = rec.lidar_frame, rec.camera_frame
    write_calibration(out, calib)
    urdf, launch = write_exports(out, calib.T_cam_lidar, rec.lidar_frame, rec.camera_frame)
    keep = {k: v for k, v in paths.items() if k in ("trace", "trace_json", "checkpoint")}
    named = {k: v for k, v in provenance["inputs"].items() if isinstance(v, str)}  # the frames stay in the YAML
    return {"out": str(out), **keep, **named, "urdf": str(urdf), "launch": str(launch)}

