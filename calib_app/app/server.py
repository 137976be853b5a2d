"""The calibration web app: one ``CalibApp`` owns the viser server and every handle.

Threads:
    viser's pool    runs the GUI callbacks; each only queues a command (or sets a flag) and returns.
    command thread  applies the queued commands to the ``SessionController`` in order, then redraws what they
                    touched, batched in ``server.atomic()``. Everything that changes handles runs here, so redraws
                    never interleave.
    run worker      the retrieval (``Run``), started only when none is running; it reports progress to the
                    progress bar and queues ``run finished`` for the command thread.
    score thread    the live score of the nudged pose, latest request wins.
GUI handles are the server's (not per client), so every tab shows the same state and any tab may drive it.
"""

from __future__ import annotations

import queue
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable

import numpy as np
import viser

from calib_app.app import engine, render
from calib_app.app.controller import SessionController, session_deskew
from calib_app.app.state import NUDGE_AXES, ROTATION_STEPS_DEG, TRANSLATION_STEPS_M, delta_between
from calib_app.geometry.se3 import invert, make_T, quat_to_matrix
from calib_app.sessions import Session, list_sessions

OVERLAY_MAX_WIDTH = 960            # px sent to the browser for the overlay / edge views
FRUSTUM_IMAGE_MAX_WIDTH = 480
PLAY_PERIOD_S = 0.8
CHECKING_TEXT = "checking: the edge method restarted 8 times near the shown extrinsic …"
_NUDGE_LABEL = {"roll": "Roll", "pitch": "Pitch", "yaw": "Yaw", "x": "X", "y": "Y", "z": "Z"}
_NUDGE_HINT = {"roll": "about the camera z axis (optical axis)", "pitch": "about the camera x axis (right): tilt",
               "yaw": "about the camera y axis (down): pan", "x": "along the camera x axis (right)",
               "y": "along the camera y axis (down)", "z": "along the camera z axis (forward)"}


def _fmt_T(T: np.ndarray) -> str:
    rows = ["| " + " | ".join(f"{v: .6f}" for v in row) + " |" for row in np.asarray(T)]
    return "|   |   |   |   |\n|---|---|---|---|\n" + "\n".join(rows)


def _fmt_err(err: dict[str, float] | None) -> str:
    if err is None:
        return "ground truth unknown"
    return (f"RRE {err['rre_deg']:.3f}° · RTE {100 * err['rte_m']:.2f} cm  \n"
            f"to fix (camera frame): roll {err['roll_deg']:+.3f}° pitch {err['pitch_deg']:+.3f}° "
            f"yaw {err['yaw_deg']:+.3f}°, x {100 * err['x_m']:+.2f} y {100 * err['y_m']:+.2f} "
            f"z {100 * err['z_m']:+.2f} cm")


class CalibApp:
    """The web app for one session at a time (another can be opened from the Session panel).

    ``CalibApp(controller, host="127.0.0.1", port=8080)`` starts serving at once; ``url`` says where; ``stop()``
    finishes the queued commands, stops the server and releases the session.
    """

    def __init__(self, controller: SessionController, *, host: str = "127.0.0.1", port: int = 8080,
                 sessions_root: str | Path | None = None, verbose: bool = False):
        self.ctl = controller
        self.ctl.deferred = True
        self.sessions_root = sessions_root if sessions_root is not None else controller.session.path.parent
        self.host = host
        self.server = viser.ViserServer(host=host, port=port, label="calib_app", verbose=verbose)
        self._cmds: queue.Queue[tuple[Callable[..., set[str] | None], tuple]] = queue.Queue()
        self._stop = threading.Event()
        self._idle = threading.Event()
        self._run_lock = threading.Lock()
        self._running = False
        self._checking = False  # a repeatability check is in its worker
        self.ignored_run_presses = 0               # Run presses that came while a run was going
        self._playing = threading.Event()
        self._score_req: tuple[int, np.ndarray] | None = None
        self._score_cv = threading.Condition()
        self._score_seq = 0
        self._gizmo_T: np.ndarray | None = None
        self._nodes: dict[str, Any] = {}
        self.timings: dict[str, float] = {}        # last measured server times (s): "nudge_to_overlay", ...
        self._nudge_t0: float | None = None
        self._edge_cache: tuple[np.ndarray, np.ndarray] | None = None
        self._display_cache: tuple[Any, Any, np.ndarray] | None = None
        self.server.scene.set_up_direction("+z")
        self._build_gui()
        with self.server.atomic():
            self._redraw({"cloud", "static", "pose", "iteration", "gui"})
        self._threads = [threading.Thread(target=self._command_loop, name="calib-app-commands", daemon=True),
                         threading.Thread(target=self._score_loop, name="calib-app-score", daemon=True)]
        for t in self._threads:
            t.start()
        self._request_score()

    # -------------------------------------------------------------------------------------------------- public
    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        host = "localhost" if self.host in ("127.0.0.1", "localhost") else self.host
        return f"http://{host}:{self.port}"

    def submit(self, fn: Callable[..., set[str] | None], *args: Any) -> None:
        """Queue ``fn(*args)`` for the command thread; it returns the names of the parts to redraw."""
        self._idle.clear()
        self._cmds.put((fn, args))

    def wait_idle(self, timeout: float = 30.0) -> bool:
        """Block until every queued command has been applied and drawn (tests and benchmarks)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self._cmds.empty() and self._idle.wait(0.05):
                return True
        return False

    @property
    def running(self) -> bool:
        return self._running

    @property
    def checking(self) -> bool:
        return self._checking

    def stop(self) -> None:
        self._playing.clear()
        self.wait_idle(10.0)
        self._stop.set()
        for t in self._threads:
            t.join(5.0)
        self.ctl.flush()
        with self._score_cv:
            self._score_cv.notify_all()
        self.server.stop()
        self.ctl.session.release()

    # ---------------------------------------------------------------------------------------------------- GUI
    def _build_gui(self) -> None:
        gui = self.server.gui
        ctl = self.ctl
        gui.configure_theme(control_width="medium", dark_mode=False, show_share_button=False)
        self.views = gui.add_panel()
        with self.views.add_tab("Views", viser.Icon.PHOTO):
            with gui.add_folder("Overlay"):
                self.img_overlay = gui.add_image(render.placeholder("loading"), label="Overlay image", format="jpeg",
                                                 jpeg_quality=85)
                self.dd_ov_colour = gui.add_dropdown("Overlay colour", render.OVERLAY_COLOURINGS,
                                                     initial_value="depth")
                self.dd_ov_pose = gui.add_dropdown("Overlay pose", ("nudged", "iteration"), initial_value="nudged",
                                                   hint="nudged: the extrinsic being edited; iteration: the pose of "
                                                        "the selected iteration")
                self.sl_blend = gui.add_slider("Blend", min=0.0, max=1.0, step=0.05, initial_value=0.8)
                self.sl_psize = gui.add_slider("Point size", min=0, max=6, step=1, initial_value=2)
                self.cb_edges = gui.add_checkbox("Edge view", initial_value=False,
                                                 hint="image edges (cyan) against LiDAR depth edges (magenta)")
            with gui.add_folder("Heatmaps"):
                self.img_trans = gui.add_image(render.placeholder("no run yet"), label="Translation heatmap",
                                               format="png")
                self.img_rot = gui.add_image(render.placeholder("no run yet"), label="Rotation scores",
                                             format="png")
                self.dd_pair = gui.add_dropdown("Axis pair", engine.AXIS_PAIRS, initial_value=engine.AXIS_PAIRS[0])
                self.img_pair = gui.add_image(render.placeholder("no run yet"), label="Axis-pair heatmap",
                                              format="png")
        self.views.dock_left()
        self.views.set_width(460)
        with gui.add_folder("Session"):
            self.md_session = gui.add_markdown("")
            names = list_sessions(self.sessions_root) or [ctl.session.name]
            self.dd_session = gui.add_dropdown("Session", names, initial_value=ctl.session.name
                                               if ctl.session.name in names else names[0])
            self.btn_open = gui.add_button("Open session")
        with gui.add_folder("Run"):
            methods = engine.available_methods()
            if ctl.method not in methods:
                methods = [ctl.method, *methods]
            self.dd_method = gui.add_dropdown("Method", methods, initial_value=ctl.method)
            schedules = engine.available_schedules()
            if ctl.schedule not in schedules:
                schedules = [ctl.schedule, *schedules]
            self.dd_schedule = gui.add_dropdown("Schedule", schedules, initial_value=ctl.schedule)
            self.btn_run = gui.add_button("Run", icon=viser.Icon.PLAYER_PLAY)
            self.progress = gui.add_progress_bar(0.0, animated=False)
            self.md_run = gui.add_markdown("")
        with gui.add_folder("Iterations"):
            self.dd_trace = gui.add_dropdown("Run trace", ctl.runs() or ["(none)"],
                                             initial_value=ctl.run_id or (ctl.runs() or ["(none)"])[-1])
            self.sl_iter = gui.add_slider("Iteration", min=0, max=max(ctl.n_iterations, 0), step=1,
                                          initial_value=ctl.iteration)
            self.btn_prev = gui.add_button("Previous")
            self.btn_next = gui.add_button("Next")
            self.btn_play = gui.add_button("Play", hint="step through the iterations; press again to stop")
            self.md_iter = gui.add_markdown("")
        with gui.add_folder("Nudge"):
            gui.add_markdown("Camera frame, T_new = T_delta @ T_cam_lidar: yaw about y (down), pitch about x "
                             "(right), roll about z (forward).")
            self.dd_rstep = gui.add_dropdown("Rotation step (deg)", [f"{s:g}" for s in ROTATION_STEPS_DEG],
                                             initial_value=f"{ctl.rotation_step_deg:g}"
                                             if ctl.rotation_step_deg in ROTATION_STEPS_DEG else "0.1")
            self.dd_tstep = gui.add_dropdown("Translation step (m)", [f"{s:g}" for s in TRANSLATION_STEPS_M],
                                             initial_value=f"{ctl.translation_step_m:g}"
                                             if ctl.translation_step_m in TRANSLATION_STEPS_M else "0.01")
            self.nudge_buttons: dict[str, viser.GuiButtonGroupHandle] = {}
            for axis in NUDGE_AXES:
                name = _NUDGE_LABEL[axis]
                self.nudge_buttons[axis] = gui.add_button_group(name, (f"{name} -", f"{name} +"),
                                                                hint=_NUDGE_HINT[axis])
            self.btn_undo = gui.add_button("Undo")
            self.btn_redo = gui.add_button("Redo")
            self.btn_reset = gui.add_button("Reset to estimate")
            self.md_score = gui.add_markdown("live score: …")
        with gui.add_folder("Result"):
            self.md_result = gui.add_markdown("")
            self.btn_check = gui.add_button("Check repeatability",
                                            hint="restart the edge method 8 times near the shown extrinsic: "
                                                 "how far the restarts scatter per axis shows what the data "
                                                 "leaves loose (a few seconds)")
            self.md_check = gui.add_markdown("")
            self.btn_accept = gui.add_button("Accept", color="green")
            self.btn_save = gui.add_button("Save", icon=viser.Icon.DEVICE_FLOPPY)
            self.md_saved = gui.add_markdown("")
        with gui.add_folder("Scene", expand_by_default=False):
            self.dd_cloud_colour = gui.add_dropdown("Cloud colour", render.CLOUD_COLOURINGS,
                                                    initial_value="intensity"
                                                    if ctl.scene.intensity is not None else "height")
            self.sl_cloud_size = gui.add_slider("Cloud point size", min=0.01, max=0.3, step=0.01, initial_value=0.02)
            self.cb_grid = gui.add_checkbox("Show sample grid", initial_value=True)
            self.cb_gt = gui.add_checkbox("Show ground truth", initial_value=True)

        # Callbacks: queue a command (or set a flag) and return.
        self.btn_run.on_click(lambda e: self._on_run(e.client))
        self.btn_open.on_click(lambda e: self.submit(self._cmd_open_session, self.dd_session.value))
        self.dd_method.on_update(lambda e: self.submit(self._cmd_method))
        self.dd_schedule.on_update(lambda e: self.submit(self._cmd_method))
        self.dd_trace.on_update(lambda e: e.client is not None and self.submit(self._cmd_trace, e.target.value))
        self.sl_iter.on_update(lambda e: e.client is not None and self.submit(self._cmd_iteration, e.target.value))
        self.btn_prev.on_click(lambda e: self.submit(self._cmd_step, -1))
        self.btn_next.on_click(lambda e: self.submit(self._cmd_step, +1))
        self.btn_play.on_click(lambda e: self._on_play())
        for handle in (self.dd_pair,):
            handle.on_update(lambda e: self.submit(lambda: {"heatmaps"}))
        for handle in (self.dd_ov_colour, self.dd_ov_pose, self.sl_blend, self.sl_psize, self.cb_edges):
            handle.on_update(lambda e: self.submit(lambda: {"overlay"}))
        self.dd_rstep.on_update(lambda e: self.submit(self._cmd_steps))
        self.dd_tstep.on_update(lambda e: self.submit(self._cmd_steps))
        for axis, group in self.nudge_buttons.items():
            group.on_click(lambda e, axis=axis: self._on_nudge(axis, e.target.value))
        self.btn_undo.on_click(lambda e: self.submit(self._cmd_edit, "undo"))
        self.btn_redo.on_click(lambda e: self.submit(self._cmd_edit, "redo"))
        self.btn_reset.on_click(lambda e: self.submit(self._cmd_edit, "reset"))
        self.btn_check.on_click(lambda e: self._on_check())
        self.btn_accept.on_click(lambda e: self.submit(self._cmd_accept))
        self.btn_save.on_click(lambda e: self.submit(self._cmd_save, e.client))
        self.dd_cloud_colour.on_update(lambda e: self.submit(lambda: {"cloud"}))
        self.sl_cloud_size.on_update(lambda e: self.submit(lambda: {"cloud_size"}))
        self.cb_grid.on_update(lambda e: self.submit(lambda: {"iteration"}))
        self.cb_gt.on_update(lambda e: self.submit(lambda: {"static"}))

    # ----------------------------------------------------------------------------------- callbacks (tiny)
    def _on_nudge(self, axis: str, label: str) -> None:
        self._nudge_t0 = time.perf_counter()
        self.submit(self._cmd_nudge, axis, -1 if label.endswith("-") else +1)

    def _on_run(self, client: Any = None) -> None:
        with self._run_lock:
            if self._running:
                self.ignored_run_presses += 1
                if client is not None:
                    client.add_notification("Run", "already running: this press is ignored", auto_close_seconds=3.0)
                return
            self._running = True
        threading.Thread(target=self._run_worker, args=(self.dd_method.value, self.dd_schedule.value),
                         name="calib-app-run", daemon=True).start()

    def _on_check(self) -> None:
        with self._run_lock:
            if self._checking:
                return
            self._checking = True
        threading.Thread(target=self._check_worker, name="calib-app-check", daemon=True).start()

    def _on_play(self) -> None:
        if self._playing.is_set():
            self._playing.clear()
            return
        self._playing.set()
        threading.Thread(target=self._play_worker, name="calib-app-play", daemon=True).start()

    def _on_gizmo(self, event: Any) -> None:
        g = event.target
        T_lidar_cam = make_T(quat_to_matrix(np.array([g.wxyz[1], g.wxyz[2], g.wxyz[3], g.wxyz[0]])), g.position)
        T = invert(T_lidar_cam)
        self.submit(self._cmd_gizmo, T, getattr(event, "phase", "end") == "end")

    # --------------------------------------------------------------------------------------------- commands
    # Each runs on the command thread and returns the parts to redraw.
    def _cmd_nudge(self, axis: str, sign: int) -> set[str]:
        self.ctl.nudge(axis, sign)
        return {"pose"}

    def _cmd_edit(self, what: str) -> set[str]:
        changed = {"undo": self.ctl.undo, "redo": self.ctl.redo, "reset": self.ctl.reset_to_estimate}[what]()
        return {"pose"} if changed else {"result"}

    def _cmd_gizmo(self, T: np.ndarray, final: bool) -> set[str]:
        if final:
            self._gizmo_T = None
            self.ctl.set_pose(T, "gizmo")
            return {"pose_no_gizmo"}
        self._gizmo_T = T
        return {"overlay"}

    def _cmd_steps(self) -> set[str]:
        self.ctl.set_steps(float(self.dd_rstep.value), float(self.dd_tstep.value))
        return set()

    def _cmd_method(self) -> set[str]:
        self.ctl.set_method(self.dd_method.value, self.dd_schedule.value)
        return {"score"}

    def _cmd_iteration(self, k: int) -> set[str]:
        self.ctl.select_iteration(int(k))
        return {"iteration"}

    def _cmd_step(self, d: int) -> set[str]:
        self.ctl.select_iteration(self.ctl.iteration + d)
        return {"iteration", "slider"}

    def _cmd_trace(self, run_id: str) -> set[str]:
        if run_id in self.ctl.runs() and run_id != self.ctl.run_id:
            self.ctl.select_run(run_id)
        return {"iteration", "slider"}

    def _cmd_accept(self) -> set[str]:
        self.ctl.accept()
        return {"result"}

    def _cmd_save(self, client: Any) -> set[str]:
        path = self.ctl.save_calibration()
        data = path.read_bytes()
        (client or self.server).send_file_download(path.name, data, save_immediately=True)
        return {"result"}

    def _cmd_run_done(self, trace: Any, method: str, schedule: str, seconds: float) -> set[str]:
        run_id = self.ctl.finish_run(trace, method, schedule, seconds)
        self.progress.value = 100.0
        self.md_run.content = (f"**done**: {run_id}, {engine.n_iterations(trace)} iterations in {seconds:.1f} s "
                               f"({method}, {schedule})")
        return {"pose", "iteration", "slider", "traces"}

    def _cmd_check_done(self, T: np.ndarray, rep: Any) -> set[str]:
        self.ctl.finish_check(T, rep)
        return {"result"}

    def _cmd_check_failed(self, message: str) -> set[str]:
        self.md_check.content = f"**check failed**: {message}"
        return set()

    def _cmd_run_failed(self, message: str) -> set[str]:
        self.md_run.content = f"**run failed**: {message}"
        return set()

    def _cmd_open_session(self, name: str) -> set[str]:
        if name == self.ctl.session.name:
            return set()
        if self._running:
            self.md_session.content += "\n\n_cannot switch while a run is going_"
            return set()
        session = Session.open(name, self.sessions_root)
        session.claim()
        try:
            ctl = SessionController.open(session)
        except Exception:
            session.release()
            raise
        old, self.ctl = self.ctl, ctl
        ctl.deferred = True
        old.flush()
        old.session.release()
        self._edge_cache = self._display_cache = None
        self._sync_gui_values()
        return {"cloud", "static", "pose", "iteration", "slider", "traces", "gui"}

    def _sync_gui_values(self) -> None:
        ctl = self.ctl
        if ctl.method in self.dd_method.options:
            self.dd_method.value = ctl.method
        if ctl.schedule in self.dd_schedule.options:
            self.dd_schedule.value = ctl.schedule

    # ------------------------------------------------------------------------------------------- workers
    def _command_loop(self) -> None:
        while not self._stop.is_set():
            try:
                fn, args = self._cmds.get(timeout=0.1)
            except queue.Empty:
                self._idle.set()
                continue
            batch = [(fn, args)]
            while True:  # apply everything queued, then draw once
                try:
                    batch.append(self._cmds.get_nowait())
                except queue.Empty:
                    break
            dirty: set[str] = set()
            for fn, args in batch:
                try:
                    dirty |= fn(*args) or set()
                except Exception as e:  # a bad command must not kill the app; say what went wrong
                    traceback.print_exc()
                    self._notify("Error", f"{type(e).__name__}: {e}")
            try:
                with self.server.atomic():
                    self._redraw(dirty)
            except Exception as e:
                traceback.print_exc()
                self._notify("Error", f"redraw failed: {type(e).__name__}: {e}")
            try:
                self.ctl.flush()  # the edits' history lines and state, right after they were drawn
            except Exception as e:
                traceback.print_exc()
                self._notify("Error", f"could not save the session: {type(e).__name__}: {e}")
            if self._cmds.empty():
                self._idle.set()

    def _run_worker(self, method: str, schedule: str) -> None:
        try:
            self.progress.value = 0.0
            self.progress.animated = True
            self.md_run.content = f"running {method} / {schedule} …"

            def progress(i: int, n: int) -> None:
                self.progress.value = float(min(100.0, 100.0 * i / max(n, 1)))
                self.md_run.content = f"running {method} / {schedule}: iteration {i} / {n}"

            trace, seconds = self.ctl.run_retrieval(method, schedule, progress)
            self.submit(self._cmd_run_done, trace, method, schedule, seconds)
        except Exception as e:
            traceback.print_exc()
            self.submit(self._cmd_run_failed, f"{type(e).__name__}: {e}")
        finally:
            self.progress.animated = False
            self.submit(self._cmd_release_run)

    def _check_worker(self) -> None:
        try:
            self.md_check.content = CHECKING_TEXT
            T, rep = self.ctl.check_repeatability()
            self.submit(self._cmd_check_done, T, rep)
        except Exception as e:
            traceback.print_exc()
            self.submit(self._cmd_check_failed, f"{type(e).__name__}: {e}")
        finally:
            with self._run_lock:
                self._checking = False

    def _cmd_release_run(self) -> set[str]:
        with self._run_lock:
            self._running = False
        return set()

    def _play_worker(self) -> None:
        if self.ctl.iteration >= self.ctl.n_iterations:
            self.submit(self._cmd_iteration, 0)
            self.submit(lambda: {"slider"})
        while self._playing.is_set() and not self._stop.is_set():
            time.sleep(PLAY_PERIOD_S)
            if self.ctl.iteration >= self.ctl.n_iterations:
                break
            self.submit(self._cmd_step, +1)
            self.wait_idle(5.0)  # drawn before the next step: on a busy machine the command loop would batch steps
        self._playing.clear()

    def _request_score(self) -> None:
        with self._score_cv:
            self._score_seq += 1
            self._score_req = (self._score_seq, self.ctl.T_current.copy())
            self._score_cv.notify()

    def _score_loop(self) -> None:
        while not self._stop.is_set():
            with self._score_cv:
                while self._score_req is None and not self._stop.is_set():
                    self._score_cv.wait(0.5)
                if self._stop.is_set():
                    return
                seq, T = self._score_req
                self._score_req = None
            try:
                t0 = time.perf_counter()
                method = self.ctl.method
                T_ref = self.ctl.T_estimate if self.ctl.T_estimate is not None else self.ctl.scene.T_init
                s = engine.score_pose(method, self.ctl.scene, T, T_ref)
                dt = time.perf_counter() - t0
                self.timings["live_score"] = dt
                if seq == self._score_seq:
                    self.md_score.content = f"live score ({method}): **{s:.5g}**  \n_{1000 * dt:.0f} ms_"
            except Exception as e:
                self.md_score.content = f"live score unavailable: {type(e).__name__}: {e}"

    def _notify(self, title: str, body: str) -> None:
        try:
            self.server.add_notification(title, body, auto_close_seconds=8.0, color="red")
        except Exception:
            pass

    # ------------------------------------------------------------------------------------------------ drawing
    def _redraw(self, dirty: set[str]) -> None:
        if "pose_no_gizmo" in dirty:
            dirty = (dirty - {"pose_no_gizmo"}) | {"pose"}
            skip_gizmo = True
        else:
            skip_gizmo = False
        if "cloud" in dirty:
            self._draw_cloud()
        if "cloud_size" in dirty and "cloud" not in dirty:
            self.cloud_handle.point_size = float(self.sl_cloud_size.value)
        if "static" in dirty:
            self._draw_static_frusta()
        if "gui" in dirty:
            self._draw_session_panel()
        if "traces" in dirty or "gui" in dirty:
            runs = self.ctl.runs() or ["(none)"]
            self.dd_trace.options = runs
            self.dd_trace.value = self.ctl.run_id or runs[-1]
        if "slider" in dirty or "gui" in dirty:
            n = max(self.ctl.n_iterations, 0)
            self.sl_iter.max = n
            self.sl_iter.value = self.ctl.iteration
        if "pose" in dirty:
            self._draw_estimate(move_gizmo=not skip_gizmo)
        if "pose" in dirty or "overlay" in dirty or ("iteration" in dirty and self.dd_ov_pose.value == "iteration"):
            self._draw_overlay()
        if "iteration" in dirty:
            self._draw_iteration()
        if "pose" in dirty or "result" in dirty:
            self._draw_result()
        if "pose" in dirty or "score" in dirty:
            self._request_score()

    def _draw_session_panel(self) -> None:
        ctl = self.ctl
        inputs = ctl.session.state["inputs"]
        lines = [f"**{ctl.session.name}** — `{ctl.session.path}`"]
        for kind in ("cloud", "image", "intrinsics"):
            if kind in inputs:
                lines.append(f"- {kind}: `{Path(inputs[kind]).name}`")
        cam = ctl.scene.camera
        lines.append(f"- {len(ctl.scene.points)} points, image {cam.width}×{cam.height}, fx {cam.fx:.1f}")
        lines.append(f"- ground truth: {'known' if ctl.scene.T_gt is not None else 'unknown'}")
        motion = session_deskew(ctl.session)
        lines.append("- rig standing still (no de-skew)" if motion is None else
                     f"- cloud de-skewed for {motion['ego_speed_mps']:g} m/s ({motion['sweep_hz']:g} Hz sweep, "
                     f"{'cw' if motion['clockwise'] else 'ccw'})")
        self.md_session.content = "\n".join(lines)
        names = list_sessions(self.sessions_root) or [ctl.session.name]
        self.dd_session.options = names
        if ctl.session.name in names:
            self.dd_session.value = ctl.session.name
        n_runs = len(ctl.runs())
        self.md_run.content = (f"{n_runs} run(s) in this session" if n_runs else "no run yet: press **Run**")

    def _draw_cloud(self) -> None:
        sc = self.ctl.scene
        idx = render.subsample_for_display(len(sc.points))
        pts = sc.points[idx]
        inten = None if sc.intensity is None else sc.intensity[idx]
        colours = render.cloud_colors(pts, inten, self.dd_cloud_colour.value)
        self.cloud_handle = self.server.scene.add_point_cloud(
            "/cloud", pts, colours, point_size=float(self.sl_cloud_size.value), precision="float32",
            point_shape="square", point_shading="flat")

    def _frustum(self, name: str, T_cam_lidar: np.ndarray, color: tuple[int, int, int],
                 image: np.ndarray | None = None, scale: float = 1.0, visible: bool = True) -> Any:
        fov, aspect = render.frustum_fov_aspect(self.ctl.scene.camera)
        wxyz, pos = render.camera_pose_in_lidar(T_cam_lidar)
        return self._node(self.server.scene.add_camera_frustum(
            name, fov=fov, aspect=aspect, scale=scale, color=color, image=image, wxyz=wxyz, position=pos,
            visible=visible, thickness=0.03))

    def _draw_static_frusta(self) -> None:
        sc = self.ctl.scene
        self._remove("/initial_guess", "/ground_truth", "/iteration", "/samples", "/samples_best",
                     "/sampling_region")
        if sc.T_init is not None:
            self._frustum("/initial_guess", sc.T_init, (150, 150, 150), scale=0.8)
        if sc.T_gt is not None:
            self._frustum("/ground_truth", sc.T_gt, (30, 190, 60), scale=0.9, visible=bool(self.cb_gt.value))
        # the estimate: a gizmo with the frustum (and the image) as its child, so a drag moves both at once
        wxyz, pos = render.camera_pose_in_lidar(self.ctl.T_current)
        self.gizmo = self.server.scene.add_transform_controls("/estimate", scale=1.5, wxyz=wxyz, position=pos,
                                                              depth_test=False, line_width=2.0)
        self.gizmo.on_update(self._on_gizmo)
        fov, aspect = render.frustum_fov_aspect(self.ctl.scene.camera)
        cam_small, _ = render.display_camera(self.ctl.scene.camera, FRUSTUM_IMAGE_MAX_WIDTH)
        img_small = render.resize_for_display(sc.image, sc.camera, cam_small)
        self.frustum = self.server.scene.add_camera_frustum("/estimate/frustum", fov=fov, aspect=aspect, scale=1.0,
                                                            color=(230, 60, 40), image=img_small,
                                                            format="jpeg", jpeg_quality=80, thickness=0.04)
        cam_pos = pos
        fwd = np.asarray(self.ctl.T_current)[2, :3]
        self.server.initial_camera.position = tuple(cam_pos - 4.0 * fwd + np.array([0.0, 0.0, 1.6]))
        self.server.initial_camera.look_at = tuple(cam_pos + 3.0 * fwd)

    def _draw_estimate(self, move_gizmo: bool = True) -> None:
        if move_gizmo:
            wxyz, pos = render.camera_pose_in_lidar(self.ctl.T_current)
            self.gizmo.wxyz = wxyz
            self.gizmo.position = pos

    def _display(self) -> tuple[Any, np.ndarray]:
        """The camera and image scaled for the browser (cached per session)."""
        sc = self.ctl.scene
        if self._display_cache is None or self._display_cache[0] is not sc:
            cam, _ = render.display_camera(sc.camera, OVERLAY_MAX_WIDTH)
            self._display_cache = (sc, cam, render.resize_for_display(sc.image, sc.camera, cam))
        return self._display_cache[1], self._display_cache[2]

    def _overlay_T(self) -> np.ndarray:
        if self._gizmo_T is not None:
            return self._gizmo_T
        if self.dd_ov_pose.value == "iteration" and self.ctl.trace is not None:
            return self.ctl.pose_at(self.ctl.iteration)
        return self.ctl.T_current

    def _draw_overlay(self) -> None:
        t0 = time.perf_counter()
        sc = self.ctl.scene
        cam, img = self._display()
        T = self._overlay_T()
        if self.cb_edges.value:
            if self._edge_cache is None or self._edge_cache[0] is not sc:
                self._edge_cache = (sc, *engine.edge_maps(sc, img))
            _, img_edges, lidar_edge_pts = self._edge_cache
            out = render.edge_view(img_edges, img, lidar_edge_pts, cam, T, radius=max(int(self.sl_psize.value) - 1, 0))
        else:
            colour = self.dd_ov_colour.value
            if colour == "intensity" and sc.intensity is None:
                colour = "depth"
            out = render.overlay_dots(img, sc.points, cam, T, color=colour, intensity=sc.intensity,
                                      radius=int(self.sl_psize.value), alpha=float(self.sl_blend.value))
        self.img_overlay.image = out
        now = time.perf_counter()
        self.timings["overlay_draw"] = now - t0
        if self._nudge_t0 is not None:
            self.timings["nudge_to_overlay"] = now - self._nudge_t0
            self._nudge_t0 = None

    def _draw_iteration(self) -> None:
        ctl = self.ctl
        k = ctl.iteration
        n = ctl.n_iterations
        scene = self.server.scene
        if ctl.trace is None:
            self.md_iter.content = "no run yet"
            return
        T_k = ctl.pose_at(k)
        self._frustum("/iteration", T_k, (250, 160, 20), scale=0.7)
        info = ctl.iteration_info(k)
        if info is None:  # k = 0: the start
            self.md_iter.content = (f"**iteration 0 / {n}** (the start)  \n"
                                    f"error vs GT: {_fmt_err(ctl.error(T_k)) if ctl.scene.T_gt is not None else '—'}")
            self._hide("/samples", "/samples_best", "/sampling_region", "/consensus", "/consensus_mean")
            for h in (self.img_trans, self.img_rot, self.img_pair):
                h.image = render.placeholder(f"iteration 0: the start ({n} iterations)")
            return
        i = k - 1
        it = engine.iteration_arrays(ctl.trace, i)
        show = bool(self.cb_grid.value)
        pos = render.candidate_positions(it["T_candidates"])                       # (M, 3)
        colours = render.colormap(it["scores"])                                   # (M, 3)
        extent = float(np.ptp(pos, axis=0).max()) if len(pos) > 1 else 0.1
        size = float(np.clip(extent / 40.0, 0.004, 0.25))
        self._node(scene.add_point_cloud("/samples", pos.astype(np.float32), colours, point_size=size,
                                         precision="float32", point_shape="circle", point_shading="flat",
                                         visible=show))
        self._node(scene.add_icosphere("/samples_best", radius=1.6 * size, color=(255, 255, 255),
                                       position=tuple(pos[it["chosen"]]), visible=show))
        seg = render.sampling_region_segments(it["T_center"], it["T_candidates"], fan_length=max(extent, 0.5))
        self._node(scene.add_line_segments("/sampling_region", seg, (250, 160, 20),
                                           thickness=max(size / 3, 0.003), visible=show))
        imgs = engine.heatmap_images(ctl.trace, i, self.dd_pair.value)
        self.img_trans.image = imgs["translation"]
        self.img_rot.image = imgs["rotation"]
        self.img_pair.image = imgs["pair"]
        delta = info["delta"]
        lines = [f"**iteration {k} / {n}**", f"ranges: {info['ranges_text']}",
                 f"candidates: {info['n_candidates']}, chosen score {info['best_score']:.5g}",
                 f"pose change: {delta['angle_deg']:.3f}°, {100 * delta['dist_m']:.2f} cm"]
        if "hypotheses_text" in info:
            lines.append(info["hypotheses_text"])
        if "error" in info:
            lines.append(f"error vs GT: {_fmt_err(info['error'])}")
        cons = self._draw_consensus(k, size, show)
        if cons is not None:
            move = delta_between(T_k, cons["mean"])
            lines.append(f"then tail consensus: levels {cons['from_level'] + 1}.. rerun {cons['restarts']}× near this "
                         f"choice: {len(cons['ends'])} ends, {100 * cons['spread_m']:.1f} cm RMS about their mean, "
                         f"which lies {move['angle_deg']:.3f}°, {100 * move['dist_m']:.2f} cm from it"
                         + (f"; error vs GT: {_fmt_err(ctl.error(cons['mean']))}"
                            if ctl.scene.T_gt is not None else ""))
        T_refined = engine.refined_result(ctl.trace) if k == n else None
        if T_refined is not None and not (cons is not None and np.allclose(T_refined, cons["mean"])):
            move = delta_between(T_k, T_refined)  # the edge method's point-to-line refinement, or a later stage's
            lines.append(f"then refinement → the run's result: {move['angle_deg']:.3f}°, "
                         f"{100 * move['dist_m']:.2f} cm"
                         + (f"; error vs GT: {_fmt_err(ctl.error(T_refined))}" if ctl.scene.T_gt is not None else ""))
        self.md_iter.content = "  \n".join(lines)

    def _draw_consensus(self, k: int, size: float, show: bool) -> dict | None:
        """The tail consensus after iteration k, if any: its ends' camera centres (cyan dots), their mean (sphere)."""
        cons = engine.consensus_at(self.ctl.trace, k)
        if cons is None:
            self._hide("/consensus", "/consensus_mean")
            return None
        pos = render.candidate_positions(cons["ends"]).astype(np.float32)  # (K, 3)
        self._node(self.server.scene.add_point_cloud("/consensus", pos, np.tile([[40, 220, 230]], (len(pos), 1)),
                                                     point_size=2.0 * size, point_shape="circle", visible=show))
        self._node(self.server.scene.add_icosphere("/consensus_mean", radius=1.2 * size, color=(40, 220, 230),
                                                   position=tuple(render.candidate_positions(cons["mean"])[0]),
                                                   visible=show))
        return cons

    def _hide(self, *names: str) -> None:
        for name in names:
            if name in self._nodes:
                self._nodes[name].visible = False

    def _remove(self, *names: str) -> None:
        for name in names:
            handle = self._nodes.pop(name, None)
            if handle is not None:
                handle.remove()

    def _node(self, handle: Any) -> Any:
        """Remember a scene handle by its name (to hide or remove it later) and return it."""
        self._nodes[handle.name] = handle
        return handle

    def _check_text(self, T: np.ndarray) -> str:
        if self._checking:
            return CHECKING_TEXT
        check = self.ctl.check_for(T)
        if check is None:
            return ("not checked at this extrinsic yet" if self.ctl.session.state.get("repeatability") is None
                    else "the last check was made at another extrinsic: press Check repeatability again")
        t = " ".join(f"{100 * v:.1f}" for v in check["trans_m"])
        r = " ".join(f"{v:.2f}" for v in check["rot_deg"])
        verdict = (f"**loose: {', '.join(check['loose_axes'])}** (over 1 cm / 0.1°): the data does not decide "
                   "these; more frames of the rig pin them better" if check["loose_axes"]
                   else "every axis within 1 cm / 0.1° (a spread, not an error bound)")
        return (f"repeatability ({check['restarts']} restarts, camera axes): spread tx ty tz {t} cm, rx ry rz {r} deg"
                f"\n\n{verdict}")

    def _draw_result(self) -> None:
        ctl = self.ctl
        T = ctl.T_current
        acc = ctl.session.state.get("accepted")
        if acc is None:
            acc_line = "not accepted yet"
        else:
            same = np.allclose(np.asarray(acc["T_cam_lidar"]), T, atol=1e-12)
            acc_line = f"accepted {acc['time'][:19]}" + ("" if same else
                                                         " (nudged since: Save writes the accepted one)")
        paragraphs = ["**T_cam_lidar** (shown; p_cam = T_cam_lidar p_lidar)", _fmt_T(T),
                      f"error vs GT: {_fmt_err(ctl.error())}", acc_line,
                      f"undo {len(ctl.editor.undo_stack)} · redo {len(ctl.editor.redo_stack)}"]
        self.md_result.content = "\n\n".join(paragraphs)
        self.md_check.content = self._check_text(T)
        saved = ctl.session.state.get("saved")
        self.md_saved.content = ("not saved yet" if saved is None
                                 else f"saved to `{saved['path']}` ({saved['time'][:19]})")
