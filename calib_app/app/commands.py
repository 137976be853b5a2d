"""The app's commands: each changes the open session through its ``SessionController`` and says what to redraw.

They run one at a time on the app's command thread (``CalibApp.submit`` queues them), so they never race each
other or the drawing. A command that fails raises; the command thread reports the error to the client whose action
queued it. Save, Run and Open report their own outcome (success or failure) to that client.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from calib_app.app import engine, render
from calib_app.app.controller import SessionController, load_scene
from calib_app.app.redraw import Redraw
from calib_app.app.report import write_report
from calib_app.sessions import Session


class Commands:
    """The commands of one ``CalibApp`` (``app``: its controller ``ctl``, ``gui``, ``views`` and ``notify``)."""

    def __init__(self, app: Any) -> None:
        self.app = app

    @property
    def ctl(self) -> SessionController:
        return self.app.ctl

    # ------------------------------------------------------------------------------------------------- edits
    def nudge(self, axis: str, sign: int) -> Redraw:
        self.ctl.nudge(axis, sign)
        return Redraw.POSE

    def edit(self, what: str) -> Redraw:
        changed = {"undo": self.ctl.undo, "redo": self.ctl.redo, "reset": self.ctl.reset_to_estimate}[what]()
        return Redraw.POSE if changed else Redraw.RESULT

    def gizmo(self, T: np.ndarray, final: bool) -> Redraw:
        """A gizmo drag: preview the overlay while it moves; on release make T the current extrinsic (undoable)."""
        if final:
            self.app.gizmo_T = None
            self.ctl.set_pose(T, "gizmo")
            return Redraw.POSE_NO_GIZMO
        self.app.gizmo_T = T
        return Redraw.OVERLAY

    def steps(self) -> Redraw:
        g = self.app.gui
        self.ctl.set_steps(float(g.controls.value(g.dd_rstep)), float(g.controls.value(g.dd_tstep)))
        return Redraw.NONE

    def method(self) -> Redraw:
        g = self.app.gui
        self.ctl.set_method(g.controls.value(g.dd_method), g.controls.value(g.dd_schedule))
        return Redraw.SCORE

    # -------------------------------------------------------------------------------------------- iterations
    def iteration(self, k: int) -> Redraw:
        self.ctl.select_iteration(int(k))
        return Redraw.ITERATION

    def step(self, d: int) -> Redraw:
        self.ctl.select_iteration(self.ctl.iteration + d)
        return Redraw.ITERATION | Redraw.SLIDER

    def trace(self, run_id: str) -> Redraw:
        if run_id in self.ctl.runs() and run_id != self.ctl.run_id:
            self.ctl.select_run(run_id)
        return Redraw.ITERATION | Redraw.SLIDER | Redraw.GUI

    # ------------------------------------------------------------------------------------------ accept / save
    def accept(self) -> Redraw:
        self.ctl.accept()
        return Redraw.RESULT

    def save(self, client: Any) -> Redraw:
        """Write calibration.yaml; success is reported only once the file is on disk, a failure visibly."""
        views = self.app.views
        try:
            path = self.ctl.save_calibration()
            data = path.read_bytes()
        except Exception as e:  # every failure of Save is shown: panel text and a notification
            views.save_error = f"{type(e).__name__}: {e}" if not isinstance(e, OSError) else _os_text(e)
            self.app.notify(client, "Save failed", views.save_error)
            return Redraw.RESULT
        views.save_error = None
        self.app.notify(client, "Saved", f"{path} ({len(data)} bytes)", error=False)
        (client or self.app.server).send_file_download(path.name, data, save_immediately=True)
        return Redraw.RESULT

    # ---------------------------------------------------------------------------------------------------- runs
    def run_done(self, trace: Any, method: str, schedule: str, seconds: float) -> Redraw:
        run_id = self.ctl.finish_run(trace, method, schedule, seconds)
        g = self.app.gui
        g.progress.value = 100.0
        verdict = (trace.guard or {}).get("verdict")
        g.md_run.content = (f"**done**: {run_id}, {engine.n_iterations(trace)} iterations in {seconds:.1f} s "
                            f"({method}, {schedule})" + (f"; the guard {verdict}" if verdict else ""))
        return Redraw.POSE | Redraw.ITERATION | Redraw.SLIDER | Redraw.TRACES

    def run_failed(self, client: Any, message: str) -> Redraw:
        self.app.gui.md_run.content = f"**run failed**: {message}"
        self.app.notify(client, "Run failed", message)
        return Redraw.NONE

    def release_run(self) -> Redraw:
        self.app.release_run()
        return Redraw.NONE

    def check_done(self, T: np.ndarray, rep: Any) -> Redraw:
        self.ctl.finish_check(T, rep)
        return Redraw.RESULT

    def check_failed(self, client: Any, message: str) -> Redraw:
        self.app.gui.md_check.content = f"**check failed**: {message}"
        self.app.notify(client, "Check failed", message)
        return Redraw.NONE

    # ------------------------------------------------------------------------------------------------- session
    def open_session(self, name: str, client: Any = None) -> Redraw:
        """Switch to the session ``name`` (one the Session dropdown offers); the old one is saved and released."""
        app = self.app
        if name == self.ctl.session.name:
            return Redraw.NONE
        if app.running:
            app.notify(client, "Open session", "cannot switch while a run is going")
            return Redraw.NONE
        try:
            session = Session.open(name, app.sessions_root)
            session.claim()
            try:
                ctl = SessionController.open(session)
            except Exception:
                session.release()
                raise
        except Exception as e:
            app.notify(client, "Open session failed", str(e))
            return Redraw.NONE
        old, app.ctl = self.ctl, ctl
        ctl.deferred = True
        old.flush()
        old.session.release()
        app.views.forget_scene()
        self._sync_gui_values()
        for note in ctl.notes:
            app.notify(client, "Session", note, error=False)
        return Redraw.everything()

    # -------------------------------------------------------------------------------------- frames and cameras
    def show_view(self, client: Any = None) -> Redraw:
        """Show the frame and camera the Frame / Camera selectors name (each one of their options)."""
        app, g = self.app, self.app.gui
        if not self.ctl.is_rig:
            return Redraw.NONE
        camera = g.controls.value(g.dd_camera)
        frame = int(str(g.controls.value(g.dd_frame)).split(":", 1)[0])
        if app.running:
            app.notify(client, "Frame / camera", "cannot switch while a run is going")
            self._sync_gui_values()
            return Redraw.NONE
        if not self.ctl.show_view(frame, camera):
            return Redraw.NONE
        session = self.ctl.session
        ctl = SessionController(session, load_scene(session))
        ctl.deferred = True
        app.ctl = ctl
        app.pick_uv, app.pick_3d = None, False
        app.views.forget_scene()
        self._sync_gui_values()
        return Redraw.everything() | Redraw.PICKS

    def overlay_view(self) -> Redraw:
        """The Overlay view on or off (the main area shows it instead of the 3D view)."""
        app = self.app
        app.pick_3d = False
        app.views.show_main(bool(app.gui.cb_overlay_view.value))
        return Redraw.OVERLAY

    # ------------------------------------------------------------------------------------------------- picks
    def pick_mode(self) -> Redraw:
        app = self.app
        if app.gui.cb_pick.value and not app.gui.cb_overlay_view.value:
            app.gui.cb_overlay_view.value = True  # picking starts in the image
            app.views.show_main(True)
        if not app.gui.cb_pick.value:
            app.pick_uv = None
            if app.pick_3d:
                app.pick_3d = False
                app.views.show_main(bool(app.gui.cb_overlay_view.value))
        return Redraw.OVERLAY | Redraw.PICKS

    def scene_click(self, screen_pos: tuple, ray_origin: tuple, ray_direction: tuple, client: Any = None) -> Redraw:
        """A click in the main area at screen_pos (x, y), each 0..1 of the view, its ray (origin (3,), direction
        (3,)) in the LiDAR frame; in Pick points mode: first an image point (Overlay view), then its 3D point (the
        3D view, seen from the camera); the pair is stored."""
        app, views = self.app, self.app.views
        if not app.gui.cb_pick.value:
            return Redraw.NONE
        x01, y01 = (float(v) for v in screen_pos)
        if not app.pick_3d:
            if views.view_map is None:
                return Redraw.NONE
            uv = views.view_map.to_image(x01, y01)
            if uv is None:
                app.notify(client, "Pick points", "that click is outside the image", error=False)
                return Redraw.NONE
            w, h = self.ctl.scene.camera.size  # a click on an edge pixel's outer half: that pixel
            app.pick_uv, app.pick_3d = (min(max(uv[0], 0.0), w - 1.0), min(max(uv[1], 0.0), h - 1.0)), True
            views.show_main(False)
            views.look_from_camera(self.ctl.T_current, client)
            return Redraw.PICKS
        k = render.nearest_on_ray(self.ctl.scene.points, np.asarray(ray_origin), np.asarray(ray_direction))
        if k is None:
            app.notify(client, "Pick points", "no LiDAR point under that click: click on a point", error=False)
            return Redraw.NONE
        self.ctl.add_pick(app.pick_uv, tuple(float(v) for v in self.ctl.scene.points[k]))
        app.pick_uv, app.pick_3d = None, False
        views.show_main(True)
        return Redraw.OVERLAY | Redraw.PICKS

    def unpick(self) -> Redraw:
        g = self.app.gui
        label = g.controls.value(g.dd_pick)
        if label.startswith("pair "):
            self.ctl.remove_pick(int(label.split()[1]) - 1)
        return Redraw.OVERLAY | Redraw.PICKS

    def solve(self, client: Any = None) -> Redraw:
        """PnP on the pairs; the result becomes the initial guess and the shown extrinsic."""
        try:
            result = self.ctl.solve_picks()
        except ValueError as e:
            self.app.notify(client, "Solve", str(e))
            return Redraw.PICKS
        self.app.notify(client, "Solve", f"PnP on {len(result.errors_px)} pairs: RMS {result.rms_px:.2f} px",
                        error=False)
        return Redraw.POSE | Redraw.STATIC | Redraw.PICKS

    # ------------------------------------------------------------------------------------------------ report
    def report(self, client: Any = None) -> Redraw:
        self.ctl.flush()
        try:
            path = write_report(self.ctl.session)
        except Exception as e:
            self.app.gui.md_report.content = f"**report failed**: {e}"
            self.app.notify(client, "Export report", str(e))
            return Redraw.NONE
        self.app.gui.md_report.content = f"report written: `{path}`"
        self.app.notify(client, "Export report", f"{path}", error=False)
        return Redraw.NONE

    def _sync_gui_values(self) -> None:
        ctl, g = self.ctl, self.app.gui
        g.dd_camera.options = ctl.cameras()
        g.dd_camera.value = ctl.camera_name()
        g.dd_frame.options = ctl.frame_labels()
        g.dd_frame.value = ctl.frame_label()
        if ctl.method in g.dd_method.options:
            g.dd_method.value = ctl.method
        if ctl.schedule in g.dd_schedule.options:
            g.dd_schedule.value = ctl.schedule


def _os_text(e: OSError) -> str:
    """An OSError as one line naming the file: ``calibration.yaml: permission denied``."""
    what = (e.strerror or type(e).__name__).lower()
    return f"{e.filename}: {what}" if e.filename else what
