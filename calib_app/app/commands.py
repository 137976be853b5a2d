"""The app's commands: each changes the open session through its ``SessionController`` and says what to redraw.

They run one at a time on the app's command thread (``CalibApp.submit`` queues them), so they never race each
other or the drawing. A command that fails raises; the command thread reports the error to the client whose action
queued it. Save, Run and Open report their own outcome (success or failure) to that client.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from calib_app.app import engine
from calib_app.app.controller import SessionController
from calib_app.app.redraw import Redraw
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
        g.md_run.content = (f"**done**: {run_id}, {engine.n_iterations(trace)} iterations in {seconds:.1f} s "
                            f"({method}, {schedule})")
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

    def _sync_gui_values(self) -> None:
        ctl, g = self.ctl, self.app.gui
        if ctl.method in g.dd_method.options:
            g.dd_method.value = ctl.method
        if ctl.schedule in g.dd_schedule.options:
            g.dd_schedule.value = ctl.schedule


def _os_text(e: OSError) -> str:
    """An OSError as one line naming the file: ``calibration.yaml: permission denied``."""
    what = (e.strerror or type(e).__name__).lower()
    return f"{e.filename}: {what}" if e.filename else what
