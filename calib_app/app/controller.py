"""The app's state and its operations, without viser: one object per open session.

``SessionController`` owns the loaded inputs, the runs' traces, the iteration being viewed and the editable
T_cam_lidar (``PoseEditor``). Every operation updates memory first, then persists to the session folder (history
line + session.json), so the viser layer only has to call one method and redraw. Methods are not thread-safe on
their own: the app calls them from its single command thread (``calib_app.app.server``); ``run_retrieval`` is the
exception, made to run in a worker thread and touching only its arguments and the scorer.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from calib_app import session_rig
from calib_app.app import engine
from calib_app.app.state import NUDGE_AXES, ROTATION_STEPS_DEG, TRANSLATION_STEPS_M, PoseEditor, delta_between
from calib_app.errors import InputError
from calib_app.geometry.camera import PinholeCamera
from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
from calib_app.geometry.pnp import solve_pnp
from calib_app.geometry.se3 import apply, invert, matrix_to_axis_angle
from calib_app.io.calibration import Calibration, make_provenance, write_calibration
from calib_app.io.clouds import read_cloud
from calib_app.io.deskew import deskew
from calib_app.io.images import read_image
from calib_app.io.intrinsics import check_image_matches, read_intrinsics
from calib_app.sessions import Session


@dataclass(frozen=True, eq=False)
class SceneData:
    """The inputs of one session: points (N, 3) float32 in the LiDAR frame, intensity (N,) or None, image
    (H, W, 3) uint8 RGB, its camera, and the initial guess / ground truth T_cam_lidar (4, 4) when known; ring
    (N,) int64 the laser ring of each point when the cloud file gives it (io.clouds.Cloud.ring)."""

    points: np.ndarray
    intensity: np.ndarray | None
    image: np.ndarray
    camera: PinholeCamera
    T_init: np.ndarray | None
    T_gt: np.ndarray | None
    ring: np.ndarray | None = None


def load_scene(session: Session, frame: int | None = None, camera: str | None = None) -> SceneData:
    """Read a session's inputs with the io readers (InputError naming the file when one is missing or bad). In a
    session of several frames and cameras: the shown view, or view (frame, camera) when given, its points moved to
    the image's time (session_rig)."""
    st, motion_T = session.state, None
    inputs, cam_dict, T_gt = st["inputs"], st.get("camera"), session.matrix("T_gt")
    if session_rig.is_rig(st):
        f0, c0 = session_rig.shown(st)
        frame, camera = (f0 if frame is None else frame), (c0 if camera is None else camera)
        f = st["rig"]["frames"][frame]
        v = f["views"][camera]
        inputs = {"cloud": f["cloud"], "image": v["image"], "intrinsics": v["intrinsics"]}
        cam_dict, motion_T = v["camera"], v.get("motion")
        T_gt = None if v.get("T_gt") is None else np.asarray(v["T_gt"], dtype=np.float64)
    for kind in ("cloud", "image"):
        if kind not in inputs:
            raise InputError(session.path / "session.json", f"session has no {kind} input")
    cloud = read_cloud(inputs["cloud"])
    image = read_image(inputs["image"])
    camera_model = None if cam_dict is None else _camera_from_dict(cam_dict)
    if camera_model is None:
        if "intrinsics" not in inputs:
            raise InputError(session.path / "session.json", "session has no intrinsics")
        camera_model = read_intrinsics(inputs["intrinsics"], image_size=(image.shape[1], image.shape[0]))
    check_image_matches(camera_model, image, inputs["image"], inputs.get("intrinsics", "session.json"))
    points, motion = cloud.points, session_deskew(session)
    if motion_T is not None:  # the scan moved to the image's time, where the rig's static extrinsic applies
        points = apply(np.asarray(motion_T, dtype=np.float64), points.astype(np.float64)).astype(np.float32)
    if motion is not None:  # every view of the cloud (drawing, runs, live score, checks) is the de-skewed one

        points = deskew(points, motion["ego_speed_mps"], motion["sweep_hz"], motion["clockwise"])
    return SceneData(points, cloud.intensity, image, camera_model, session.matrix("T_init"), T_gt, cloud.ring)


def _camera_from_dict(cam: dict[str, Any]) -> PinholeCamera:
    return PinholeCamera(cam["width"], cam["height"], np.asarray(cam["K"]), cam.get("distortion_model", "none"),
                         np.asarray(cam.get("dist", [])))


def session_deskew(session: Session) -> dict[str, Any] | None:
    """The session's sweep de-skew, ``{"ego_speed_mps", "sweep_hz", "clockwise"}`` (``serve --ego-speed``), or None
    for a static rig."""
    motion = session.state.get("extra", {}).get("deskew")
    return None if not motion or float(motion.get("ego_speed_mps", 0.0)) == 0.0 else {
        "ego_speed_mps": float(motion["ego_speed_mps"]), "sweep_hz": float(motion.get("sweep_hz", 10.0)),
        "clockwise": bool(motion.get("clockwise", True))}


def camera_frame_error(T_cam_lidar: np.ndarray, T_gt: np.ndarray) -> dict[str, float]:
    """How far T is from the ground truth, as the camera-frame correction D = T_gt @ inv(T) (the nudge that would
    fix it): pitch / yaw / roll = the rotation vector of D about camera x / y / z (deg), x / y / z its translation
    (m); plus RTE (m) and the geodesic RRE (deg)."""
    D = np.asarray(T_gt) @ invert(np.asarray(T_cam_lidar))
    rv = np.degrees(matrix_to_axis_angle(D[:3, :3]))
    return {"pitch_deg": float(rv[0]), "yaw_deg": float(rv[1]), "roll_deg": float(rv[2]),
            "x_m": float(D[0, 3]), "y_m": float(D[1, 3]), "z_m": float(D[2, 3]),
            "rte_m": float(rte_m(T_cam_lidar, T_gt)), "rre_deg": float(rre_geodesic_deg(T_cam_lidar, T_gt))}


def _deskew_provenance(motion: dict[str, Any] | None) -> dict[str, Any]:
    """The ego speed the cloud was de-skewed for (``ego_speed_mps``, as ``calib-app calibrate`` writes it) and the
    sweep model; nothing for a static rig."""
    return {} if motion is None else {"ego_speed_mps": motion["ego_speed_mps"], "sweep_hz": motion["sweep_hz"],
                                      "spin": "cw" if motion["clockwise"] else "ccw"}


class SessionController:
    """State and operations of one open session (see the module docstring)."""

    def __init__(self, session: Session, scene: SceneData):
        self.session = session
        self.scene = scene
        self.deferred = False                      # True: edits are written at flush() (see _persist)
        self._pending: list[tuple[str, np.ndarray, dict[str, Any]]] = []
        st = session.state
        T_start = session.matrix("T_current")
        if T_start is None:
            T_start = engine.start_pose(scene)
        self.editor = PoseEditor(T_start, [np.asarray(T) for T in st.get("undo", [])],
                                 [np.asarray(T) for T in st.get("redo", [])])
        self.notes: list[str] = list(session.notes)  # what opening had to repair or leave out, for the user
        self.rotation_step_deg = self._stored_step("rotation_step_deg", 0.1, ROTATION_STEPS_DEG)
        self.translation_step_m = self._stored_step("translation_step_m", 0.01, TRANSLATION_STEPS_M)
        self.method = st.get("method") or engine.default_method(scene.T_init is not None)
        self.schedule = st.get("schedule") or "fine"
        self._own = (self.method, self.schedule)    # the session's own method / schedule: always allowed
        self.unavailable: dict[str, str] = {}       # run id -> why its trace cannot be read
        self.run_id: str | None = None
        self.trace: Any = None
        self.iteration = int(st["view"].get("iteration", 0))
        self._open_view(st["view"].get("run"))
        self.iteration = min(max(self.iteration, 0), self.n_iterations)

    @classmethod
    def open(cls, session: Session) -> "SessionController":
        return cls(session, load_scene(session))

    # ---------------------------------------------------------------------------------------------- accessors
    @property
    def T_current(self) -> np.ndarray:
        return self.editor.current

    @property
    def T_estimate(self) -> np.ndarray | None:
        return self.session.matrix("T_estimate")

    @property
    def T_accepted(self) -> np.ndarray | None:
        acc = self.session.state.get("accepted")
        return None if acc is None else np.asarray(acc["T_cam_lidar"], dtype=np.float64)

    @property
    def n_iterations(self) -> int:
        return 0 if self.trace is None else engine.n_iterations(self.trace)

    def runs(self) -> list[str]:
        """The session's runs that can be viewed (a run whose trace is missing or damaged is left out)."""
        return [r["id"] for r in self.session.state["runs"] if r["id"] not in self.unavailable]

    def pose_at(self, k: int) -> np.ndarray:
        """T_cam_lidar after k iterations of the viewed run (k = 0: where it started)."""
        if self.trace is None:
            return engine.start_pose(self.scene)
        return engine.pose_after(self.trace, k)

    def iteration_info(self, k: int | None = None) -> dict[str, Any] | None:
        """What the Iterations panel shows for slider value k (None before any run or at k = 0)."""
        k = self.iteration if k is None else k
        if self.trace is None or k <= 0:
            return None
        info = engine.iteration_summary(self.trace, k - 1)
        info["delta"] = delta_between(self.pose_at(k - 1), self.pose_at(k))
        if self.scene.T_gt is not None:
            info["error"] = camera_frame_error(self.pose_at(k), self.scene.T_gt)
        return info

    def error(self, T: np.ndarray | None = None) -> dict[str, float] | None:
        if self.scene.T_gt is None:
            return None
        return camera_frame_error(self.T_current if T is None else T, self.scene.T_gt)

    # ------------------------------------------------------------------------------------ frames and cameras
    @property
    def is_rig(self) -> bool:
        return session_rig.is_rig(self.session.state)

    def frame_labels(self) -> list[str]:
        """The Frame selector's options: "k: NAME" for the frames that have an image of the shown camera."""
        if not self.is_rig:
            return ["0: " + Path(self.session.state["inputs"]["cloud"]).stem]
        st = self.session.state
        names = session_rig.frame_names(st)
        return [f"{i}: {names[i]}" for i in session_rig.frames_of(st, session_rig.shown(st)[1])]

    def frame_label(self) -> str:
        if not self.is_rig:
            return self.frame_labels()[0]
        i = session_rig.shown(self.session.state)[0]
        return f"{i}: {session_rig.frame_names(self.session.state)[i]}"

    def cameras(self) -> list[str]:
        return list(self.session.state["rig"]["cameras"]) if self.is_rig else ["camera"]

    def camera_name(self) -> str:
        return session_rig.shown(self.session.state)[1] if self.is_rig else "camera"

    def show_view(self, frame: int, camera: str) -> bool:
        """Make (frame, camera) the shown view in the session state (saved); the caller then opens a controller on
        it (``SessionController(session, load_scene(session))``). False when it is already shown."""
        self.flush()
        if not self.is_rig:
            raise ValueError("a single-image calibration has no other frames or cameras to show")
        if camera != self.camera_name() and frame not in session_rig.frames_of(self.session.state, camera):
            frame = session_rig.frames_of(self.session.state, camera)[0]  # the new camera's first frame
        changed = session_rig.show(self.session.state, frame, camera)
        if changed:
            self.session.save()
            self.session.log("show", frame=session_rig.frame_names(self.session.state)[frame])
        return changed

    def run_frames(self) -> list[SceneData]:
        """Every frame of the shown camera (the shown one first), for a run on all of them."""
        if not self.is_rig:
            return [self.scene]
        st = self.session.state
        f0, cam = session_rig.shown(st)
        return [self.scene] + [load_scene(self.session, i, cam) for i in session_rig.frames_of(st, cam) if i != f0]

    # -------------------------------------------------------------------------------------------------- picks
    @property
    def picks(self) -> list[dict[str, Any]]:
        """The shown camera's picked pairs: [{"frame", "uv", "xyz"}] (uv in the shown frame's full image)."""
        return self.session.state.setdefault("picks", [])

    def add_pick(self, uv: tuple[float, float], xyz: tuple[float, float, float]) -> dict[str, Any]:
        """Record a 2D-3D pair on the shown frame (history and session.json)."""
        uv_, xyz_ = [float(x) for x in uv], [float(x) for x in xyz]
        cam = self.scene.camera
        if not (len(uv_) == 2 and len(xyz_) == 3 and all(np.isfinite(uv_ + xyz_))
                and 0 <= uv_[0] < cam.width and 0 <= uv_[1] < cam.height):
            raise ValueError(f"a pick must be a pixel inside the {cam.width}x{cam.height} image and a finite point")
        pick = {"frame": self.frame_name(), "uv": uv_, "xyz": xyz_}
        self.picks.append(pick)
        self.session.log("pick", **pick)
        self.session.save()
        return pick

    def remove_pick(self, index: int) -> None:
        if not 0 <= int(index) < len(self.picks):
            raise ValueError(f"no pair {index + 1} (there are {len(self.picks)})")
        gone = self.picks.pop(int(index))
        self.session.log("unpick", **gone)
        self.session.save()

    def frame_name(self) -> str:
        return self.frame_label().split(": ", 1)[1]

    def solve_picks(self) -> Any:
        """PnP with RANSAC on the shown camera's pairs (of all its frames: they share one extrinsic and each pair's
        point is already moved to its image's time), with the shown frame's intrinsics; the result becomes
        the camera's initial guess and the current extrinsic (undoable). Returns the PnPResult."""
        picks = self.picks
        uv = np.array([p["uv"] for p in picks], dtype=np.float64).reshape(-1, 2)
        xyz = np.array([p["xyz"] for p in picks], dtype=np.float64).reshape(-1, 3)
        result = solve_pnp(uv, xyz, self.scene.camera)
        self.flush()
        T = result.T_cam_lidar
        self.session.state["T_init"] = T.tolist()
        self.scene = dataclasses.replace(self.scene, T_init=T.copy())
        self.editor.set(T)
        self._persist("set", source="pnp", rms_px=result.rms_px,
                      errors_px=[float(e) for e in result.errors_px])
        self.session.state["pnp"] = {"errors_px": [float(e) for e in result.errors_px],
                                     "inliers": [bool(b) for b in result.inliers], "n": len(picks)}
        self.flush()
        self.session.save()
        return result

    # ------------------------------------------------------------------------------------------------- edits
    def nudge(self, axis: str, sign: int) -> np.ndarray:
        """Move T_current by one step (the current step sizes) about / along a camera axis; sign is +1 or -1."""
        if axis not in NUDGE_AXES:
            raise ValueError(f"unknown nudge axis {axis!r}")
        if sign not in (1, -1):
            raise ValueError(f"sign must be +1 or -1, got {sign!r}")
        step = self.rotation_step_deg if axis in ("roll", "pitch", "yaw") else self.translation_step_m
        T = self.editor.nudge(axis, sign * step)
        self._persist("nudge", axis=axis, amount=sign * step, unit="deg" if axis in ("roll", "pitch", "yaw") else "m")
        return T

    def set_pose(self, T_cam_lidar: np.ndarray, source: str = "gizmo") -> np.ndarray:
        """Make T the current extrinsic (e.g. from the transform gizmo); undoable."""
        T = self.editor.set(T_cam_lidar)
        self._persist("set", source=source)
        return T

    def undo(self) -> bool:
        ok = self.editor.undo()
        if ok:
            self._persist("undo")
        return ok

    def redo(self) -> bool:
        ok = self.editor.redo()
        if ok:
            self._persist("redo")
        return ok

    def reset_to_estimate(self) -> bool:
        """Back to the latest run's estimate (or the initial guess before any run); False when already there."""
        target = self.T_estimate
        if target is None:
            target = engine.start_pose(self.scene)
        if np.array_equal(target, self.T_current):
            return False
        self.editor.set(target)
        self._persist("reset")
        return True

    def set_steps(self, rotation_step_deg: float | None = None, translation_step_m: float | None = None) -> None:
        """New nudge step sizes: each one of the offered ROTATION_STEPS_DEG / TRANSLATION_STEPS_M (ValueError
        otherwise, and nothing changes)."""
        for value, steps, what in ((rotation_step_deg, ROTATION_STEPS_DEG, "rotation step (deg)"),
                                   (translation_step_m, TRANSLATION_STEPS_M, "translation step (m)")):
            if value is not None and float(value) not in steps:
                raise ValueError(f"{what} must be one of {', '.join(f'{v:g}' for v in steps)}, got {value!r}")
        if rotation_step_deg is not None:
            self.rotation_step_deg = float(rotation_step_deg)
        if translation_step_m is not None:
            self.translation_step_m = float(translation_step_m)
        self.session.state["extra"].update(rotation_step_deg=self.rotation_step_deg,
                                           translation_step_m=self.translation_step_m)
        self.session.save()

    def allowed_methods(self) -> list[str]:
        return list(dict.fromkeys([*engine.available_methods(), self._own[0]]))

    def allowed_schedules(self) -> list[str]:
        """The schedule names a run may use: the built-in ones and the session's own (which may be a schedule file
        given on the command line when the session was made; never a path from the browser)."""
        return list(dict.fromkeys([*engine.available_schedules(), self._own[1]]))

    def set_method(self, method: str | None = None, schedule: str | None = None) -> None:
        """Make ``method`` / ``schedule`` the session's (each one of ``allowed_*``; ValueError otherwise and
        nothing changes)."""
        self.check_method(method, schedule)
        if method is not None:
            self.method = method
        if schedule is not None:
            self.schedule = schedule
        self.session.update(method=self.method, schedule=self.schedule)

    # --------------------------------------------------------------------------------------------- iterations
    def select_iteration(self, k: int) -> int:
        k = min(max(int(k), 0), self.n_iterations)
        if k != self.iteration:
            self.iteration = k
            self._save_view()
        return k

    def select_run(self, run_id: str) -> None:
        if run_id not in self.runs():
            why = self.unavailable.get(run_id, "no such run")
            raise ValueError(f"run {run_id!r} of session {self.session.name!r} cannot be viewed: {why}")
        self._load_trace(run_id)
        self.iteration = self.n_iterations
        self._save_view()

    def check_method(self, method: str | None, schedule: str | None) -> None:
        if method is not None and method not in self.allowed_methods():
            raise ValueError(f"unknown method {method!r}; use one of {', '.join(self.allowed_methods())}")
        if schedule is not None and schedule not in self.allowed_schedules():
            raise ValueError(f"unknown schedule {str(schedule)[:40]!r}; use one of "
                             f"{', '.join(engine.available_schedules())}")

    def _stored_step(self, key: str, default: float, steps: tuple[float, ...]) -> float:
        value = self.session.state["extra"].get(key, default)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and float(value) in steps:
            return float(value)
        self.notes.append(f"the stored {key.replace('_', ' ')} {value!r} is not one of the offered steps; "
                          f"using {default:g}")
        self.session.state["extra"][key] = default
        return default

    def _open_view(self, run_id: str | None) -> None:
        """Check every run's trace (a missing or damaged one is marked unavailable, with a note) and load the
        viewed one (else the latest that can be read)."""
        for run in self.session.state["runs"]:
            path = self.session.path / run["trace"]
            if not path.is_file():
                self.unavailable[run["id"]] = f"its trace {run['trace']} is missing"
        if run_id is not None and run_id not in self.runs():
            run_id = (self.runs() or [None])[-1]
        while run_id is not None:
            try:
                self._load_trace(run_id)
                break
            except Exception as e:  # a truncated or foreign .npz: the session still opens
                self.unavailable[run_id] = f"its trace cannot be read ({type(e).__name__}: {str(e)[:80]})"
                run_id = (self.runs() or [None])[-1]
        for rid, why in self.unavailable.items():
            self.notes.append(f"{rid} is unavailable: {why}")

    def _load_trace(self, run_id: str) -> None:
        run = self.session.run(run_id)
        path = self.session.path / run["trace"]
        self.trace = engine.load_trace(path)
        self.run_id = run_id

    def _save_view(self) -> None:
        self.flush()
        self.session.state["view"] = {"run": self.run_id, "iteration": self.iteration}
        self.session.save()

    # --------------------------------------------------------------------------------------------------- runs
    def run_retrieval(self, method: str, schedule: str, progress: Callable[[int, int], None] | None = None,
                      T_start: np.ndarray | None = None) -> tuple[Any, float]:
        """Run the retrieval (blocking; meant for a worker thread) from T_start (default: the initial guess, else
        the camera looking along the LiDAR's +x axis). Returns (trace, seconds). Touches no controller state."""
        self.check_method(method, schedule)
        T0 = engine.start_pose(self.scene) if T_start is None else T_start
        t0 = time.perf_counter()
        frames = self.run_frames() if self.is_rig else None  # a rig session: all frames of the shown camera
        trace = engine.run(method, schedule, self.scene, T0, progress=progress, frames=frames)
        return trace, time.perf_counter() - t0

    def finish_run(self, trace: Any, method: str, schedule: str, seconds: float) -> str:
        """Store a finished run's trace, make its result the estimate and the current extrinsic (undoable), and
        view its last iteration. Returns the run id."""
        self.flush()
        run_id = self.session.next_run_id()
        path = self.session.trace_path(run_id)
        engine.save_trace(trace, path)
        T_final = engine.final_pose(trace)
        self.session.add_run(run_id, method=method, schedule=schedule, T_cam_lidar=T_final, seconds=seconds,
                             n_iterations=engine.n_iterations(trace), score=engine.final_score(trace))
        self.trace, self.run_id = trace, run_id
        self.iteration = engine.n_iterations(trace)
        self.editor.set(T_final)
        self._persist("estimate", run=run_id)
        return run_id

    def check_repeatability(self, T_cam_lidar: np.ndarray | None = None) -> tuple[np.ndarray, Any]:
        """Restart the edge plan near T_cam_lidar (default T_current): does the data pin each axis? Blocking (a
        worker thread); touches no controller state. Returns (T, Repeatability) for ``finish_check``."""
        T = self.T_current.copy() if T_cam_lidar is None else np.asarray(T_cam_lidar, dtype=np.float64)
        return T, engine.check_repeatability(self.scene, T)

    def finish_check(self, T_cam_lidar: np.ndarray, rep: Any) -> dict[str, Any]:
        """Record a finished check (history and session.json, written before this returns) and return it."""
        data = {**rep.to_json(), "note": rep.note() or ""}
        rec = self.session.log("repeatability", T_cam_lidar=T_cam_lidar, **data)
        check = {"T_cam_lidar": np.asarray(T_cam_lidar).tolist(), "time": rec["time"], **data}
        self.session.state["repeatability"] = check
        self.session.save()
        return check

    def check_for(self, T_cam_lidar: np.ndarray) -> dict[str, Any] | None:
        """The last repeatability check if it was made at T_cam_lidar, else None."""
        check = self.session.state.get("repeatability")
        if check is None or not np.allclose(np.asarray(check["T_cam_lidar"]), T_cam_lidar, atol=1e-12):
            return None
        return check

    # ------------------------------------------------------------------------------------------ accept / save
    def accept(self) -> dict[str, Any]:
        """Mark T_current as accepted (history and session.json, written before this returns)."""
        self.flush()
        acc = {"T_cam_lidar": self.T_current.tolist(), "time": self.session.log("accept",
                                                                            T_cam_lidar=self.T_current)["time"]}
        self.session.state["accepted"] = acc
        self.session.save()
        return acc

    def save_calibration(self) -> Path:
        """Write sessions/NAME/calibration.yaml for the accepted extrinsic (T_current when none was accepted).

        The file is complete on disk (atomic write, fsync) before this returns; then the save is recorded.
        """
        self.flush()
        T = self.T_accepted if self.T_accepted is not None else self.T_current
        inputs = {k: v for k, v in self.session.state["inputs"].items() if k in ("cloud", "image", "intrinsics")}
        run = self.session.run(self.run_id) if self.run_id else None
        method = "manual" if run is None else f"mafreei2p-{run['method']}"
        if run is not None and not np.allclose(T, np.asarray(run["T_cam_lidar"]), atol=1e-12):
            method += "+manual"
        calib = Calibration(T, self.scene.camera, method=method, score=None if run is None else run.get("score"),
                            provenance=make_provenance(inputs, session=self.session.name,
                                                       run=self.run_id, accepted=self.T_accepted is not None,
                                                       repeatability=self.check_for(T),
                                                       **_deskew_provenance(session_deskew(self.session))))
        path = write_calibration(self.session.calibration_path, calib)
        rec = self.session.log("save", path=str(path), T_cam_lidar=T)
        self.session.state["saved"] = {"path": str(path), "time": rec["time"], "T_cam_lidar": T.tolist()}
        self.session.save()
        return path

    # ---------------------------------------------------------------------------------------------- persistence
    def _persist(self, event: str, **data: Any) -> None:
        """Record an edit: a history line (with the resulting T) and the state file, now or, when ``deferred``,
        at the next ``flush()`` (the app draws first and writes right after, so fsync is not in the nudge's
        latency; the order of events is kept)."""
        self._pending.append((event, self.T_current.copy(), data))
        if not self.deferred:
            self.flush()

    def flush(self) -> None:
        """Write the edits recorded since the last flush (history lines in order, then session.json once)."""
        if not self._pending:
            return
        pending, self._pending = self._pending, []
        for event, T, data in pending:
            self.session.log(event, T_cam_lidar=T, **data)
        st = self.session.state
        st.update(self.editor_state())
        st["view"] = {"run": self.run_id, "iteration": self.iteration}
        self.session.save()

    def editor_state(self) -> dict[str, Any]:
        return self.editor.to_lists()
