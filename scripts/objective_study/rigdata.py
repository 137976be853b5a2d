"""The study's frames through the project's rig reader (calib_app.io.rig): (Frame, reference T_cam_lidar, meta)."""

from __future__ import annotations

from pathlib import Path

from calib_app.io.rig import load_view, read_rig
from calib_app.retrieval.frames import Frame

ROOT = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real"
RIGS = {"kitti": "kitti_raw_2011_09_26", "nusc": "nuscenes_scene-0523", "ocalib": "opencalib_64beam",
        "tri": "tri_dgp_scene_01"}


def views(rig: str, camera: str | None, indices: list[int]) -> list[tuple[Frame, object, dict]]:
    """Frames ``indices`` (positions in the rig's time order) of ``camera`` (None: the rig's first camera)."""
    r = read_rig(ROOT / RIGS.get(rig, rig))
    camera = camera or r.cameras[0]
    pairs = r.views(camera)
    out = []
    for i in indices:
        frame, view = pairs[i]
        lv = load_view(frame, camera)
        f = Frame(points=lv.cloud.points, image=lv.image, camera=view.camera, intensity=lv.cloud.intensity,
                  ring=lv.cloud.ring)
        out.append((f, view.T_cam_lidar, {"motion": view.motion_T_lidar, "static": view.static_T_cam_lidar,
                                          "name": f"{r.name}/{frame.name}/{camera}"}))
    return out
