"""The calibration web app: one ``CalibApp`` owns the viser server, its GUI (``gui``), its drawing (``views``)
and its commands (``commands``).

Threads:
    viser's pool    runs the GUI callbacks; each only queues a command (or sets a flag) and returns.
    command thread  applies the queued commands in order, then redraws what they touched (``Redraw`` flags),
                    batched in ``server.atomic()``. Everything that changes handles runs here, so redraws never
                    interleave.
    run worker      the retrieval (``Run``), started only when none is running; it reports progress to the
                    progress bar and queues ``run finished`` for the command thread.
    score thread    the live score of the nudged pose, latest request wins.
Every browser message passes ``calib_app.app.guard`` first: the connection's Host / Origin / token, then each GUI
value against what its control offers. Errors go to the client whose action caused them, as a notification.
"""

from __future__ import annotations

import queue
import socket
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable

import numpy as np
import viser
from viser import _messages

from calib_app.app import engine, guard
from calib_app.app.commands import Commands
from calib_app.app.controller import SessionController
from calib_app.app.gui import NUDGE_KEYS, Gui, build_gui
from calib_app.app.redraw import Redraw
from calib_app.app.views import CHECKING_TEXT, Views
from calib_app.errors import InputError
from calib_app.geometry.se3 import invert, make_T, quat_to_matrix

SCORE_QUIET_S = 0.3             # s: the live score starts this long after the last nudge
PLAY_PERIOD_S = 0.8
NOTIFY_SECONDS = 8.0


class CalibApp:
    """The web app for one session at a time (another can be opened from the Session panel).

    ``CalibApp(controller, host="127.0.0.1", port=8080)`` starts serving at once; ``url`` says where (with the
    token when one is needed); ``stop()`` finishes the queued commands, stops the server and releases the session.
    ``allow_origins``: extra browser origins (``http://name:port``) allowed to connect, e.g. behind a tunnel.
    InputError when ``port`` is taken.
    """

    def __init__(self, controller: SessionController, *, host: str = "127.0.0.1", port: int = 8080,
                 sessions_root: str | Path | None = None, verbose: bool = False,
                 allow_origins: tuple[str, ...] = (), token: str | None = None):
        self.ctl = controller
        self.ctl.deferred = True
        self.sessions_root = sessions_root if sessions_root is not None else controller.session.path.parent
        self.host = host
        self.access = guard.Access.for_host(host, tuple(allow_origins), token)
        self.server = _start_server(self.access, host, port, verbose)
        self._cmds: queue.Queue[tuple[Callable[..., Redraw | None], tuple, Any]] = queue.Queue()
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
        self.gizmo_T: np.ndarray | None = None     # a gizmo drag in progress (its pose), else None
        self.timings: dict[str, float] = {}        # last measured server times (s): "nudge_to_overlay", ...
        self.nudge_t0: float | None = None
        self.rejected: list[str] = []              # the last refused browser values (reason), newest last
        self.canvas_size: tuple[int, int] | None = None  # the main area's size in the last tab that reported it
        self.pick_uv: tuple[float, float] | None = None  # Pick points: the image point waiting for its 3D point
        self.pick_3d = False                       # Pick points: the 3D view is shown for that 3D point
        self.server.scene.set_up_direction("+z")
        self.gui: Gui = build_gui(self.server, controller, self.sessions_root)
        self.views = Views(self, self.gui, self._on_gizmo, self._request_score)
        self.cmd = Commands(self)
        guard.install_message_filter(self.server, self.gui.controls, self._on_rejected)
        self._bind()
        with self.server.atomic():
            self.views.redraw(Redraw.CLOUD | Redraw.STATIC | Redraw.POSE | Redraw.ITERATION | Redraw.GUI)
        self._threads = [threading.Thread(target=self._command_loop, name="calib-app-commands", daemon=True),
                         threading.Thread(target=self._score_loop, name="calib-app-score", daemon=True)]
        for t in self._threads:
            t.start()
        self._request_score()
        for note in controller.notes:
            print(f"calib-app: note: {note}", flush=True)
        self.server.on_client_connect(self._on_connect)

    # -------------------------------------------------------------------------------------------------- public
    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        host = "localhost" if self.host in ("127.0.0.1", "localhost") else self.host
        host = socket.gethostname() if guard.is_wildcard(host) else host  # 0.0.0.0 is no address to open
        host = f"[{host}]" if ":" in host and not host.startswith("[") else host
        query = "" if self.access.token is None else f"/?token={self.access.token}"
        return f"http://{host}:{self.port}{query}"

    def submit(self, fn: Callable[..., Redraw | None], *args: Any, client: Any = None) -> None:
        """Queue ``fn(*args)`` for the command thread; it returns the ``Redraw`` flags of what it changed. An error
        is reported to ``client`` (a viser ClientHandle; None: every connected client)."""
        self._idle.clear()
        self._cmds.put((fn, args, client))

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

    def release_run(self) -> None:
        with self._run_lock:
            self._running = False

    def notify(self, client: Any, title: str, body: str, error: bool = True) -> None:
        """A notification in ``client``'s browser tab (None: every tab); never raises."""
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            try:
                c.add_notification(title, body, auto_close_seconds=NOTIFY_SECONDS, color="red" if error else "green")
            except Exception:  # a tab that just closed
                traceback.print_exc()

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

    # ------------------------------------------------------------------------------------ callbacks (tiny)
    def _bind(self) -> None:
        g, cmd, sub = self.gui, self.cmd, self.submit
        g.btn_run.on_click(lambda e: self._on_run(e.client))
        g.btn_open.on_click(lambda e: sub(cmd.open_session, g.dd_session.value, e.client, client=e.client))
        for h in (g.dd_method, g.dd_schedule):
            h.on_update(lambda e: sub(cmd.method, client=e.client))
        g.dd_trace.on_update(lambda e: e.client is not None and sub(cmd.trace, e.target.value, client=e.client))
        g.sl_iter.on_update(lambda e: e.client is not None and sub(cmd.iteration, e.target.value, client=e.client))
        g.btn_prev.on_click(lambda e: sub(cmd.step, -1, client=e.client))
        g.btn_next.on_click(lambda e: sub(cmd.step, +1, client=e.client))
        g.btn_play.on_click(lambda e: self._on_play())
        g.dd_pair.on_update(lambda e: sub(lambda: Redraw.HEATMAPS, client=e.client))
        for h in (g.dd_ov_colour, g.dd_ov_pose, g.sl_blend, g.sl_psize, g.cb_edges):
            h.on_update(lambda e: sub(lambda: Redraw.OVERLAY, client=e.client))
        for h in (g.dd_rstep, g.dd_tstep):
            h.on_update(lambda e: sub(cmd.steps, client=e.client))
        for axis, group in g.nudge_buttons.items():
            group.on_click(lambda e, axis=axis: self._on_nudge(axis, e.target.value, e.client))
        for btn, what in ((g.btn_undo, "undo"), (g.btn_redo, "redo"), (g.btn_reset, "reset")):
            btn.on_click(lambda e, what=what: sub(cmd.edit, what, client=e.client))
        g.btn_check.on_click(lambda e: self._on_check(e.client))
        g.btn_accept.on_click(lambda e: sub(cmd.accept, client=e.client))
        g.btn_save.on_click(lambda e: sub(cmd.save, e.client, client=e.client))
        g.dd_cloud_colour.on_update(lambda e: sub(lambda: Redraw.CLOUD, client=e.client))
        g.sl_cloud_size.on_update(lambda e: sub(lambda: Redraw.CLOUD_SIZE, client=e.client))
        g.cb_grid.on_update(lambda e: sub(lambda: Redraw.ITERATION, client=e.client))
        g.dd_frame.on_update(lambda e: e.client is not None and sub(cmd.show_view, e.client, client=e.client))
        g.dd_camera.on_update(lambda e: e.client is not None and sub(cmd.show_view, e.client, client=e.client))
        g.cb_overlay_view.on_update(lambda e: sub(cmd.overlay_view, client=e.client))
        for h in (g.sl_zoom, g.sl_pan_x, g.sl_pan_y):
            h.on_update(lambda e: sub(lambda: Redraw.OVERLAY, client=e.client))
        g.cb_pick.on_update(lambda e: sub(cmd.pick_mode, client=e.client))
        g.btn_unpick.on_click(lambda e: sub(cmd.unpick, client=e.client))
        g.btn_solve.on_click(lambda e: sub(cmd.solve, e.client, client=e.client))
        g.btn_report.on_click(lambda e: sub(cmd.report, e.client, client=e.client))
        for key, (axis, sign) in NUDGE_KEYS.items():
            g.key_commands[key].on_trigger(lambda e, axis=axis, sign=sign: self._on_key(axis, sign, e.client))
        self.server.scene.on_click()(self._on_scene_click)
        g.cb_gt.on_update(lambda e: sub(lambda: Redraw.STATIC, client=e.client))

    def _on_key(self, axis: str, sign: int, client: Any = None) -> None:
        """A nudge hotkey: only while the Overlay view is shown (the commands are disabled otherwise)."""
        if self.gui.cb_overlay_view.value:
            self.nudge_t0 = time.perf_counter()
            self.submit(self.cmd.nudge, axis, sign, client=client)

    def _on_scene_click(self, event: Any) -> None:
        self.submit(self.cmd.scene_click, tuple(event.screen_pos), tuple(event.ray_origin), tuple(event.ray_direction),
                    event.client, client=event.client)

    def _on_camera(self, client: Any) -> None:
        """A tab's main area changed size: the Overlay view is drawn at the new size. A smaller size of the same
        shape is not taken: viser renders a slow 3D scene at a lower resolution and reports that (0.75 and 0.875
        of the canvas seen in headless Chromium), which is not the size the Overlay view is seen at."""
        try:
            size = (int(client.camera.image_width), int(client.camera.image_height))
        except Exception:
            return
        if size[0] <= 0 or size[1] <= 0 or size == self.canvas_size:
            return
        old = self.canvas_size
        if (old is not None and size[0] < old[0]
                and abs(size[0] / size[1] - old[0] / old[1]) < 0.01 * old[0] / old[1]):
            return
        self.canvas_size = size
        if self.gui.cb_overlay_view.value:
            self.submit(lambda: Redraw.OVERLAY)

    def _on_connect(self, client: Any) -> None:
        """A new tab is told what opening the session had to repair or leave out."""
        client.camera.on_update(lambda cam: self._on_camera(client))
        for note in self.ctl.notes:
            self.notify(client, "Session", note, error=False)

    def _on_rejected(self, client_id: Any, uuid: str, reason: str) -> None:
        """A browser sent a value its control does not offer: nothing changes; that tab is told (viser's loop)."""
        self.rejected = [*self.rejected[-49:], reason]
        client = self.server.get_clients().get(client_id)
        if client is None:
            return
        self.notify(client, "Refused", reason)
        handle = self.server.gui._gui_input_handle_from_uuid.get(uuid)
        if handle is not None:  # put the tab's control back to the value everyone else sees
            try:
                client._websock_connection.queue_message(_messages.GuiUpdateMessage(uuid, {"value": handle.value}))
            except Exception:
                traceback.print_exc()

    def _on_nudge(self, axis: str, label: str, client: Any = None) -> None:
        self.nudge_t0 = time.perf_counter()
        self.submit(self.cmd.nudge, axis, -1 if label.endswith("-") else +1, client=client)

    def _on_run(self, client: Any = None) -> None:
        with self._run_lock:
            if self._running:
                self.ignored_run_presses += 1
                if client is not None:
                    client.add_notification("Run", "already running: this press is ignored", auto_close_seconds=3.0)
                return
            self._running = True
        g = self.gui
        try:
            method, schedule = g.controls.value(g.dd_method), g.controls.value(g.dd_schedule)
        except ValueError as e:
            self.release_run()
            self.notify(client, "Run refused", str(e))
            return
        threading.Thread(target=self._run_worker, args=(method, schedule, client), name="calib-app-run",
                         daemon=True).start()

    def _on_check(self, client: Any = None) -> None:
        with self._run_lock:
            if self._checking:
                return
            self._checking = True
        threading.Thread(target=self._check_worker, args=(client,), name="calib-app-check", daemon=True).start()

    def _on_play(self) -> None:
        if self._playing.is_set():
            self._playing.clear()
            return
        self._playing.set()
        threading.Thread(target=self._play_worker, name="calib-app-play", daemon=True).start()

    def _on_gizmo(self, event: Any) -> None:
        g = event.target
        q = np.array([g.wxyz[1], g.wxyz[2], g.wxyz[3], g.wxyz[0]], dtype=np.float64)
        if not np.all(np.isfinite(q)) or not np.all(np.isfinite(g.position)) or np.linalg.norm(q) < 1e-3:
            self.notify(event.client, "Refused", "the gizmo's pose is not a finite rotation and position")
            return
        T = invert(make_T(quat_to_matrix(q / np.linalg.norm(q)), np.asarray(g.position, dtype=np.float64)))
        self.submit(self.cmd.gizmo, T, getattr(event, "phase", "end") == "end", client=event.client)

    # ------------------------------------------------------------------------------------------- workers
    def _command_loop(self) -> None:
        while not self._stop.is_set():
            try:
                first = self._cmds.get(timeout=0.1)
            except queue.Empty:
                self._idle.set()
                continue
            batch = [first]
            while True:  # apply everything queued, then draw once
                try:
                    batch.append(self._cmds.get_nowait())
                except queue.Empty:
                    break
            self._apply(batch)
            if self._cmds.empty():
                self._idle.set()

    def _apply(self, batch: list[tuple[Callable[..., Redraw | None], tuple, Any]]) -> None:
        dirty = Redraw.NONE
        for fn, args, client in batch:
            try:
                dirty |= fn(*args) or Redraw.NONE
            except Exception as e:  # a bad command must not kill the app; say what went wrong, to whom
                traceback.print_exc()
                self.notify(client, "Error", _error_text(e))
        try:
            with self.server.atomic():
                self.views.redraw(dirty)
        except Exception as e:
            traceback.print_exc()
            self.notify(None, "Error", f"redraw failed: {_error_text(e)}")
        try:
            self.ctl.flush()  # the edits' history lines and state, right after they were drawn
        except Exception as e:
            traceback.print_exc()
            self.notify(None, "Error", f"could not save the session: {_error_text(e)}")

    def _run_worker(self, method: str, schedule: str, client: Any = None) -> None:
        g = self.gui
        try:
            g.progress.value = 0.0
            g.progress.animated = True
            g.md_run.content = f"running {method} / {schedule} …"

            def progress(i: int, n: int) -> None:
                g.progress.value = float(min(100.0, 100.0 * i / max(n, 1)))
                g.md_run.content = f"running {method} / {schedule}: iteration {i} / {n}"

            trace, seconds = self.ctl.run_retrieval(method, schedule, progress)
            self.submit(self.cmd.run_done, trace, method, schedule, seconds, client=client)
        except Exception as e:
            traceback.print_exc()
            self.submit(self.cmd.run_failed, client, _error_text(e), client=client)
        finally:
            g.progress.animated = False
            self.submit(self.cmd.release_run)

    def _check_worker(self, client: Any = None) -> None:
        try:
            self.gui.md_check.content = CHECKING_TEXT
            T, rep = self.ctl.check_repeatability()
            self.submit(self.cmd.check_done, T, rep, client=client)
        except Exception as e:
            traceback.print_exc()
            self.submit(self.cmd.check_failed, client, _error_text(e), client=client)
        finally:
            with self._run_lock:
                self._checking = False

    def _play_worker(self) -> None:
        if self.ctl.iteration >= self.ctl.n_iterations:
            self.submit(self.cmd.iteration, 0)
            self.submit(lambda: Redraw.SLIDER)
        while self._playing.is_set() and not self._stop.is_set():
            time.sleep(PLAY_PERIOD_S)
            if self.ctl.iteration >= self.ctl.n_iterations:
                break
            self.submit(self.cmd.step, +1)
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
                # wait until the nudging pauses: a live score (~2 s for the edge method on a real frame) started
                # while keys are pressed would take the CPU from the redraws; only the last pose is scored
                while self._score_cv.wait_for(lambda: self._score_req is not None or self._stop.is_set(),
                                              SCORE_QUIET_S) and not self._stop.is_set():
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
                    self.gui.md_score.content = f"live score ({method}): **{s:.5g}**  \n_{1000 * dt:.0f} ms_"
            except Exception as e:
                self.gui.md_score.content = f"live score unavailable: {type(e).__name__}: {e}"




def _error_text(e: BaseException) -> str:
    if isinstance(e, InputError):
        return str(e)
    if isinstance(e, OSError) and e.filename:
        return f"{e.filename}: {(e.strerror or type(e).__name__).lower()}"
    return f"{type(e).__name__}: {e}"


def _start_server(access: guard.Access, host: str, port: int, verbose: bool) -> viser.ViserServer:
    """A ViserServer on (host, port) behind ``access``; InputError when that port is taken (viser would move on
    to the next one silently)."""
    with guard.serving(access) as installed:
        server = viser.ViserServer(host=host, port=port, label="calib_app", verbose=verbose)
    try:
        guard.check_installed(installed)
    except guard.GuardNotInstalled:
        server.stop()
        raise
    bound = int(server.get_port())
    if port != 0 and bound != port:
        server.stop()
        raise InputError(None, f"port {port} on {host} is in use (another calib-app server?); pick another with "
                               "--port, or --port 0 for a free one")
    access.port = bound
    return server
