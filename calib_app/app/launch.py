"""Starting the app: a session from the user's files (validated before anything is written), serving until Ctrl-C."""

from __future__ import annotations

import ctypes
import datetime as _dt
import glob
import os
import shutil
import signal
import threading
from pathlib import Path
from typing import Any

import numpy
import numpy as np

from calib_app import session_rig
from calib_app.app import engine
from calib_app.app.controller import SessionController
from calib_app.app.server import CalibApp
from calib_app.errors import InputError
from calib_app.io.clouds import read_cloud
from calib_app.io.deskew import check_sweep_hz, parse_speeds
from calib_app.io.extrinsics import read_extrinsic
from calib_app.io.images import read_image
from calib_app.io.intrinsics import check_image_matches, read_intrinsics
from calib_app.io.rig import read_rig
from calib_app.sessions import Session, T_to_list, validate_session_name

_BLAS_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads", "openblas_set_num_threads64_",
                 "openblas_set_num_threads")


def limit_blas_threads(n: int = 1) -> bool:
    """Run numpy's OpenBLAS on ``n`` threads; True when it could be set.

    The app's hot paths are many small products ((N, 3) @ (3, 3)); with OpenBLAS's default threads on a busy
    2-core machine one such product of 113k points took 144 ms instead of 0.5 ms (measured here), which alone broke
    the 100 ms nudge budget. Equivalent to OPENBLAS_NUM_THREADS=1, but works after numpy is imported.
    """
    libs = glob.glob(os.path.join(os.path.dirname(numpy.__file__), os.pardir, "numpy.libs", "*openblas*.so*"))
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _BLAS_SETTERS:
            setter = getattr(lib, name, None)
            if setter is not None:
                setter(int(n))
                return True
    return False


def create_session_from_files(name: str | None, *, method: str | None = None, schedule: str | None = None,
                              copy_inputs: bool = False, root: str | Path | None = None,
                              ego_speed: str | float | None = None, sweep_hz: float = 10.0, spin: str = "cw",
                              **inputs: str | Path | None) -> Session:
    """Read and check every input (InputError naming the bad file), then create the session.

    name defaults to ``session_YYYYmmdd_HHMMSS``; schedule defaults to ``fine`` with an initial guess and to the
    global ``paper`` schedule without one; method defaults to ``engine.default_method``: ``edge`` with an initial
    guess, else ``learned`` when the shipped checkpoint is there, else ``edge``. ``ego_speed`` (m/s, the rig's
    forward speed when the scan was taken; None or 0: standing still) makes the session de-skew the cloud for it
    (``io.deskew``, a ``sweep_hz`` LiDAR spinning ``spin`` cw / ccw seen from above), as ``calibrate
    --ego-speed``; the app needs the one known speed (calibrate's ``auto`` tries several per run). ``inputs``:
    ``cloud``, ``image``, ``intrinsics`` and optionally ``init`` / ``gt`` files, as ``Session.create``.
    """
    name = name or _dt.datetime.now().strftime("session_%Y%m%d_%H%M%S")
    validate_session_name(name)
    if Session.exists(name, root):
        raise InputError(None, f"session {name!r} already exists: open it with --session {name} alone")
    cloud, image, intrinsics = inputs["cloud"], inputs["image"], inputs["intrinsics"]
    init, gt = inputs.get("init"), inputs.get("gt")
    read_cloud(cloud)
    img = read_image(image)
    camera = read_intrinsics(intrinsics, image_size=(img.shape[1], img.shape[0]))
    check_image_matches(camera, img, image, intrinsics)
    T_init = None if init is None else read_extrinsic(init)
    T_gt = None if gt is None else read_extrinsic(gt)
    schedule = schedule or ("fine" if T_init is not None else "paper")
    if schedule not in engine.available_schedules() and not Path(schedule).is_file():
        raise InputError(schedule, f"unknown schedule; use one of {', '.join(engine.available_schedules())}")
    motion = check_deskew(ego_speed, sweep_hz, spin)
    method = method or engine.default_method(T_init is not None)
    if method not in engine.available_methods():
        raise InputError(None, f"--method {method!r} is not available here; use one of "
                               f"{', '.join(engine.available_methods())}")
    return Session.create(name, **inputs, camera=camera, T_init=T_init, T_gt=T_gt, method=method,
                          schedule=schedule, copy_inputs=copy_inputs, root=root,
                          extra=None if motion is None else {"deskew": motion})


def create_rig_session(name: str | None, frames: list[dict[str, Any]], cameras: list[str], *,
                       T_inits: dict[str, Any] | None = None, method: str | None = None,
                       schedule: str | None = None, root: str | Path | None = None,
                       source: str | None = None, copy_inputs: bool = False,
                       extra: dict[str, Any] | None = None) -> Session:
    """A session of several frames and cameras (``calib_app.session_rig``): ``frames`` as its rig section holds
    them (every file already read and checked by the caller), ``T_inits`` {camera: (4, 4)} the initial guesses.
    ``copy_inputs``: every frame's files are copied into the session's ``inputs/`` folder (a failed copy leaves no
    session). ``extra`` goes into the state's ``extra`` (e.g. ``{"deskew": ...}``, ``check_deskew``)."""
    name = name or _dt.datetime.now().strftime("session_%Y%m%d_%H%M%S")
    validate_session_name(name)
    if Session.exists(name, root):
        raise InputError(None, f"session {name!r} already exists: open it with --session {name} alone")
    T_inits = {c: T_to_list(T) for c, T in (T_inits or {}).items()}
    has_init = all(T_inits.get(c) is not None for c in cameras)
    schedule = schedule or ("fine" if has_init else "paper")
    if schedule not in engine.available_schedules():
        raise InputError(None, f"--schedule {schedule!r}: use one of {', '.join(engine.available_schedules())}")
    method = method or "edge"  # several frames are scored by the edge scorer only
    if method not in ("edge", "auto"):
        raise InputError(None, f"--method {method}: a session of several frames runs the edge scorer (edge or auto)")
    try:
        rig = session_rig.make_rig(frames, cameras, T_inits, method, schedule)
    except ValueError as e:
        raise InputError(source, str(e)) from None
    f0 = frames[rig["frame"]]
    v0 = f0["views"][rig["camera"]]
    session = Session.create(name, cloud=f0["cloud"], image=v0["image"], intrinsics=v0["intrinsics"],
                             method=method, schedule=schedule, root=root,
                             extra={**(extra or {}), **({"rig_source": source} if source else {})})
    try:
        if copy_inputs:
            rig["frames"] = _copy_frames(rig["frames"], session.path / "inputs")
        st = session.state
        st["rig"] = rig
        st.update({k: v for k, v in rig["per_camera"][rig["camera"]].items()})
        session_rig.apply_view(st)
        session.save()
    except BaseException:
        shutil.rmtree(session.path, ignore_errors=True)  # a new session that could not be made complete
        raise
    session.log("rig", cameras=cameras, frames=[f["name"] for f in rig["frames"]], source=source,
                views=rig["frames"], T_inits=T_inits, method=method, schedule=schedule)
    return session


def _copy_frames(frames: list[dict[str, Any]], inputs: Path) -> list[dict[str, Any]]:
    """``frames`` with every file copied to ``inputs/FFF/`` (the cloud) and ``inputs/FFF/CAMERA/`` (image and
    intrinsics), FFF the frame's index; the paths in the copy point there."""
    def put(src: str, folder: Path, stem: str) -> str:
        folder.mkdir(parents=True, exist_ok=True)
        dst = folder / (stem + Path(src).suffix)
        shutil.copyfile(src, dst)
        return str(dst)

    out = []
    for k, f in enumerate(frames):
        fdir = inputs / f"{k:03d}"
        views = {cam: {**v, "image": put(v["image"], fdir / cam, "image"),
                       "intrinsics": put(v["intrinsics"], fdir / cam, "intrinsics")} for cam, v in f["views"].items()}
        out.append({**f, "cloud": put(f["cloud"], fdir, "cloud"), "views": views})
    return out


def rig_frames(rig_dir: str | Path, cameras: list[str] | None = None) -> tuple[list[dict[str, Any]], list[str]]:
    """(frames, cameras) of a rig folder (``calib_app.io.rig``: the layout of the shared real frames) for
    ``create_rig_session``; each view's reference is the rig's static extrinsic (its scan moved to the image's
    time by motion_T_lidar). InputError naming a camera the rig does not have."""
    rig = read_rig(rig_dir)
    cams = list(cameras or rig.cameras)
    for c in cams:
        if c not in rig.cameras:
            raise InputError(rig.root, f"no camera {c!r} in this rig (cameras: {', '.join(rig.cameras)})")
    frames = []
    for f in rig.frames:
        views = {}
        for c in cams:
            v = f.views.get(c)
            if v is None:
                continue
            ref = v.static_T_cam_lidar
            views[c] = {"image": str(Path(v.image_path).resolve()),
                        "intrinsics": str(Path(v.intrinsics_path).resolve()),
                        "camera": v.camera.to_dict(), "T_gt": None if ref is None else np.asarray(ref).tolist(),
                        "motion": np.asarray(v.motion_T_lidar).tolist() if v.has_motion else None}
        if views:
            frames.append({"name": f.name, "cloud": str(Path(f.cloud_path).resolve()), "views": views})
    return frames, cams


def file_frames(clouds: list[str], images: list[str], intrinsics: list[str],
                gt: str | None = None) -> list[dict[str, Any]]:
    """Frames of one camera (``camera``) from files, as ``calibrate`` takes them: one image per cloud, one
    intrinsics file for all or one per image; every file read and checked (InputError naming the bad one)."""
    if len(clouds) != len(images):
        raise InputError(None, f"give one --image per --cloud (got {len(clouds)} clouds and {len(images)} images)")
    if len(intrinsics) not in (1, len(images)):
        raise InputError(None, f"give one --intrinsics for all images or one per image (got {len(intrinsics)})")
    T_gt = None if gt is None else read_extrinsic(gt).tolist()
    frames = []
    for k, (c, i) in enumerate(zip(clouds, images)):
        intr = intrinsics[0] if len(intrinsics) == 1 else intrinsics[k]
        for f in (c, i, intr):
            if not Path(f).is_file():
                raise InputError(f, "no such file")
        read_cloud(c)
        img = read_image(i)
        cam = read_intrinsics(intr, image_size=(img.shape[1], img.shape[0]))
        check_image_matches(cam, img, i, intr)
        frames.append({"name": f"{k:03d}_{Path(c).stem}"[:64], "cloud": str(Path(c).resolve()),
                       "views": {"camera": {"image": str(Path(i).resolve()), "intrinsics": str(Path(intr).resolve()),
                                            "camera": cam.to_dict(), "T_gt": T_gt, "motion": None}}})
    return frames


def check_deskew(ego_speed: str | float | None, sweep_hz: float = 10.0, spin: str = "cw") -> dict | None:
    """A session's de-skew settings (``controller.session_deskew``) or None for a static rig; InputError naming
    the option for anything but one finite speed, a positive sweep rate and cw / ccw."""
    if ego_speed is None:
        return None
    if isinstance(ego_speed, str) and ego_speed.strip().lower() == "auto":
        raise InputError(None, "--ego-speed: the app de-skews for one known speed (m/s); 'auto' is calibrate's")
    try:
        (speed,) = parse_speeds(ego_speed)
    except ValueError as e:
        raise InputError(None, f"--ego-speed: {e}") from None
    sweep_hz = check_sweep_hz(sweep_hz)
    if spin not in ("cw", "ccw"):
        raise InputError(None, f"--spin must be cw or ccw, got {spin!r}")
    return None if speed == 0.0 else {"ego_speed_mps": speed, "sweep_hz": sweep_hz, "clockwise": spin == "cw"}


def start_app(session: Session, *, host: str = "127.0.0.1", port: int = 8080, root: str | Path | None = None,
              allow_origins: tuple[str, ...] = ()) -> Any:
    """Claim the session (refused if another server has it), load it and start serving; returns the CalibApp.
    InputError when the session folder is not writable (nothing could be saved) or the port is taken."""
    limit_blas_threads(1)
    if not os.access(session.path, os.W_OK | os.X_OK):
        raise InputError(session.path, "the session folder is not writable: nothing could be saved")
    session.claim()
    try:
        controller = SessionController.open(session)
        return CalibApp(controller, host=host, port=port, sessions_root=root, allow_origins=allow_origins)
    except BaseException:
        session.release()
        raise


def serve_forever(app: Any, what: str = "session") -> int:
    """Print the URL and serve until Ctrl-C or SIGTERM; then finish queued work and release the session."""
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"calib-app: serving {what} {app.ctl.session.name!r} at {app.url}  (Ctrl-C to stop)", flush=True)
    if app.access.token is not None:
        print(f"calib-app: listening on {app.host}: open the URL above, token included; anyone who has it can use "
              "the app", flush=True)
    try:
        while not stop.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        app.stop()
    print("calib-app: stopped; the session is saved", flush=True)
    return 0
