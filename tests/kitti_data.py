"""Where the shared real data are: ../shared/data beside the checkout (KITTI object frames, the real rigs; their
licences are non-commercial: read in place, never copied).

A plain module (not conftest) so test files can import it without clashing with the sub-folders' conftest modules.
``require_shared`` is how a test asks for a path in it: skipped when it is missing, but failed with a clear message
when the environment says CI=true (a CI run must not pass by skipping the real-data tests).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def _find_shared_data() -> Path:
    """CALIB_APP_SHARED_DATA when set; else shared/data beside the checkout or beside a folder above it (a git
    worktree kept in a sub-folder of the main checkout's parent)."""
    if os.environ.get("CALIB_APP_SHARED_DATA"):
        return Path(os.environ["CALIB_APP_SHARED_DATA"])
    for parent in REPO.parents:
        if (parent / "shared" / "data").is_dir():
            return parent / "shared" / "data"
    return REPO.parent / "shared" / "data"


SHARED_DATA = _find_shared_data()
KITTI_OBJECT = SHARED_DATA / "kitti_object"
REAL_RIGS = SHARED_DATA / "real"


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("true", "1", "yes")


def require_shared(path: Path, what: str) -> Path:
    """``path`` when it exists; else skip the test, or fail it when CI=true, saying what is missing and where."""
    path = Path(path)
    if path.exists():
        return path
    message = (f"{what} not available: {path} is missing (the shared data belong in ../shared/data beside the "
               f"checkout, or set CALIB_APP_SHARED_DATA)")
    if in_ci():
        pytest.fail(f"CI=true: {message}", pytrace=False)
    pytest.skip(message)
KITTI_FRAME_IDS = ("000000", "000001", "000002")


@dataclass(frozen=True)
class KittiFrame:
    """Paths of one KITTI object-detection frame (calib serves as both intrinsics and extrinsic, camera 2)."""

    id: str
    cloud: Path
    image: Path
    calib: Path
    label: Path


def kitti_frame_paths(frame_id: str) -> KittiFrame:
    d = KITTI_OBJECT / frame_id
    return KittiFrame(frame_id, d / "velodyne" / f"{frame_id}.bin", d / "image_2" / f"{frame_id}.png",
                      d / "calib" / f"{frame_id}.txt", d / "label_2" / f"{frame_id}.txt")


def _line(key: str, values) -> str:
    return key + ": " + " ".join(f"{v:.12e}" for v in np.asarray(values, dtype=float).reshape(-1))


def write_raw_calib(folder: Path, calib_text: str, size=(1242, 375), velo=True, cams=True) -> Path:
    """A raw recording's two calib files made from an object-layout file's numbers (KITTI derived those from these:
    P_rect_0i = P_i, R_rect_00 = R0_rect, [R | T] = Tr_velo_to_cam), with the raw files' date lines."""
    vals = {ln.split(":")[0]: np.array(ln.split()[1:], float) for ln in calib_text.splitlines() if ln.strip()}
    folder.mkdir(parents=True, exist_ok=True)
    if cams:
        lines = ["calib_time: 09-Jan-2012 13:57:47", "corner_dist: 9.950000e-02"]
        for i in range(4):
            P = vals[f"P{i}"].reshape(3, 4)
            lines += [_line(f"S_0{i}", [1392.0, 512.0]), _line(f"K_0{i}", P[:, :3]),
                      _line(f"D_0{i}", [-0.37, 0.2, 0, 0, -0.07]), _line(f"R_0{i}", np.eye(3)),
                      _line(f"T_0{i}", [0.0, 0.0, 0.0]), _line(f"S_rect_0{i}", size),
                      _line(f"R_rect_0{i}", vals["R0_rect"] if i == 0 else np.eye(3)), _line(f"P_rect_0{i}", P)]
        (folder / "calib_cam_to_cam.txt").write_text("\n".join(lines) + "\n")
    if velo:
        tr = vals["Tr_velo_to_cam"].reshape(3, 4)
        (folder / "calib_velo_to_cam.txt").write_text("\n".join([
            "calib_time: 15-Mar-2012 11:37:16", _line("R", tr[:, :3]), _line("T", tr[:, 3]),
            "delta_f: 0.000000e+00 0.000000e+00", "delta_c: 0.000000e+00 0.000000e+00"]) + "\n")
    return folder
