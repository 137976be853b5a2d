"""Building the app's GUI: every panel's handles, each input registered with what it may carry (``controls``).

``build_gui(server, ctl, sessions_root)`` returns a ``Gui``: the handles by name (``gui.dd_method``,
``gui.btn_run``, ...) and ``gui.controls``, the ``Controls`` registry the server's message filter checks every
browser value against. Handles are the server's (not per client): every tab shows the same state. No callbacks
here (``calib_app.app.server`` binds them) and no drawing (``calib_app.app.views``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import viser

from calib_app.app import engine, render
from calib_app.app.controls import Choice, Controls, Number, Press, ShowOnly, Toggle
from calib_app.app.state import NUDGE_AXES, ROTATION_STEPS_DEG, TRANSLATION_STEPS_M
from calib_app.sessions import list_sessions

NUDGE_LABEL = {"roll": "Roll", "pitch": "Pitch", "yaw": "Yaw", "x": "X", "y": "Y", "z": "Z"}
_NUDGE_HINT = {"roll": "about the camera z axis (optical axis)", "pitch": "about the camera x axis (right): tilt",
               "yaw": "about the camera y axis (down): pan", "x": "along the camera x axis (right)",
               "y": "along the camera y axis (down)", "z": "along the camera z axis (forward)"}
NO_RUN = "(none)"
# nudge hotkeys (viser commands: page-wide, ignored while typing in a field; enabled while the Overlay view is shown)
NUDGE_KEYS = {"Q": ("roll", -1), "A": ("roll", +1), "W": ("pitch", -1), "S": ("pitch", +1), "E": ("yaw", -1),
              "D": ("yaw", +1), "R": ("x", -1), "F": ("x", +1), "T": ("y", -1), "G": ("y", +1), "Y": ("z", -1),
              "H": ("z", +1)}
NO_PAIR = "(no pairs)"


class Gui:
    """The handles of one app (attributes set by ``build_gui``) and the registry of its inputs."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self.gui = server.gui
        self.controls = Controls()
        self.nudge_buttons: dict[str, Any] = {}
        self.key_commands: dict[str, Any] = {}    # hotkey letter -> viser CommandHandle

    # Each input is registered with a spec that reads its options or range from the handle itself: only the
    # server sets those (the message filter lets a browser set nothing but a value).
    def dropdown(self, label: str, options: Any, **kw: Any) -> Any:
        h = self.gui.add_dropdown(label, tuple(options), **kw)
        return self.controls.add(h, Choice(lambda: h.options))

    def slider(self, label: str, *, integer: bool = False, **kw: Any) -> Any:
        h = self.gui.add_slider(label, **kw)
        return self.controls.add(h, Number(lambda: h.min, lambda: h.max, integer=integer))

    def checkbox(self, label: str, **kw: Any) -> Any:
        return self.controls.add(self.gui.add_checkbox(label, **kw), Toggle())

    def button(self, label: str, **kw: Any) -> Any:
        return self.controls.add(self.gui.add_button(label, **kw), Press())

    def button_group(self, label: str, options: tuple[str, ...], **kw: Any) -> Any:
        h = self.gui.add_button_group(label, options, **kw)
        return self.controls.add(h, Choice(lambda: options))


def build_gui(server: viser.ViserServer, ctl: Any, sessions_root: str | Path) -> Gui:
    """Every panel of the app for the session of ``ctl`` (a SessionController)."""
    g = Gui(server)
    server.gui.configure_theme(control_width="medium", dark_mode=False, show_share_button=False)
    server.gui.main_panel.dock_right()  # beside the main area, not over it: the Overlay view is seen whole
    _views_panel(g)
    _session_panel(g, ctl, sessions_root)
    _run_panel(g, ctl)
    _iterations_panel(g, ctl)
    _nudge_panel(g, ctl)
    _pick_panel(g, ctl)
    _result_panel(g)
    _scene_panel(g, ctl)
    return g


def _views_panel(g: Gui) -> None:
    gui = g.gui
    g.views = gui.add_panel()
    with g.views.add_tab("Views", viser.Icon.PHOTO):
        with gui.add_folder("Overlay"):
            g.cb_overlay_view = g.checkbox("Overlay view", initial_value=False,
                                           hint="the overlay at full size in the main area, instead of the 3D view")
            g.sl_zoom = g.slider("Zoom", integer=True, min=1, max=32, step=1, initial_value=1,
                                 hint="Overlay view: 1 fits the window; 32 shows single pixels large")
            g.sl_pan_x = g.slider("Pan x", min=0.0, max=1.0, step=0.01, initial_value=0.5,
                                  hint="Overlay view: the image column at the view's centre (0 left, 1 right)")
            g.sl_pan_y = g.slider("Pan y", min=0.0, max=1.0, step=0.01, initial_value=0.5,
                                  hint="Overlay view: the image row at the view's centre (0 top, 1 bottom)")
            g.img_overlay = gui.add_image(render.placeholder("loading"), label="Overlay image", format="jpeg",
                                          jpeg_quality=85)
            g.dd_ov_colour = g.dropdown("Overlay colour", render.OVERLAY_COLOURINGS, initial_value="depth")
            g.dd_ov_pose = g.dropdown("Overlay pose", ("nudged", "iteration"), initial_value="nudged",
                                      hint="nudged: the extrinsic being edited; iteration: the pose of the selected "
                                           "iteration")
            g.sl_blend = g.slider("Blend", min=0.0, max=1.0, step=0.05, initial_value=0.8)
            g.sl_psize = g.slider("Point size", integer=True, min=0, max=6, step=1, initial_value=2)
            g.cb_edges = g.checkbox("Edge view", initial_value=False,
                                    hint="image edges (cyan) against LiDAR depth edges (magenta)")
        with gui.add_folder("Heatmaps"):
            g.img_trans = gui.add_image(render.placeholder("no run yet"), label="Translation heatmap", format="png")
            g.img_rot = gui.add_image(render.placeholder("no run yet"), label="Rotation scores", format="png")
            g.dd_pair = g.dropdown("Axis pair", engine.AXIS_PAIRS, initial_value=engine.AXIS_PAIRS[0])
            g.img_pair = gui.add_image(render.placeholder("no run yet"), label="Axis-pair heatmap", format="png")
    g.views.dock_left()
    g.views.set_width(460)


def _session_panel(g: Gui, ctl: Any, sessions_root: str | Path) -> None:
    with g.gui.add_folder("Session"):
        g.md_session = g.gui.add_markdown("")
        g.dd_frame = g.dropdown("Frame", ctl.frame_labels(), initial_value=ctl.frame_label())
        g.dd_camera = g.dropdown("Camera", ctl.cameras(), initial_value=ctl.camera_name())
        names = list_sessions(sessions_root) or [ctl.session.name]
        g.dd_session = g.dropdown("Session", names,
                                  initial_value=ctl.session.name if ctl.session.name in names else names[0])
        g.btn_open = g.button("Open session")


def _run_panel(g: Gui, ctl: Any) -> None:
    with g.gui.add_folder("Run"):
        methods = engine.available_methods()
        if ctl.method not in methods:  # the session's own (e.g. a registered scorer): offered too
            methods = [ctl.method, *methods]
        g.dd_method = g.dropdown("Method", methods, initial_value=ctl.method)
        schedules = engine.available_schedules()
        if ctl.schedule not in schedules:  # a schedule file given on the command line when the session was made
            schedules = [ctl.schedule, *schedules]
        g.dd_schedule = g.dropdown("Schedule", schedules, initial_value=ctl.schedule)
        g.btn_run = g.button("Run", icon=viser.Icon.PLAYER_PLAY)
        g.progress = g.controls.add(g.gui.add_progress_bar(0.0, animated=False), ShowOnly())
        g.md_run = g.gui.add_markdown("")


def _iterations_panel(g: Gui, ctl: Any) -> None:
    with g.gui.add_folder("Iterations"):
        runs = ctl.runs() or [NO_RUN]
        g.dd_trace = g.dropdown("Run trace", runs, initial_value=ctl.run_id if ctl.run_id in runs else runs[-1])
        g.sl_iter = g.slider("Iteration", integer=True, min=0, max=max(ctl.n_iterations, 0), step=1,
                             initial_value=ctl.iteration)
        g.btn_prev = g.button("Previous")
        g.btn_next = g.button("Next")
        g.btn_play = g.button("Play", hint="step through the iterations; press again to stop")
        g.md_iter = g.gui.add_markdown("")


def step_option(value: float, steps: tuple[float, ...], default: str) -> str:
    """The dropdown label of a stored step size, or ``default`` when it is not one of ``steps``."""
    return f"{value:g}" if value in steps else default


def _nudge_panel(g: Gui, ctl: Any) -> None:
    gui = g.gui
    with gui.add_folder("Nudge"):
        gui.add_markdown("Camera frame, T_new = T_delta @ T_cam_lidar: yaw about y (down), pitch about x (right), "
                         "roll about z (forward).")
        g.dd_rstep = g.dropdown("Rotation step (deg)", [f"{s:g}" for s in ROTATION_STEPS_DEG],
                                initial_value=step_option(ctl.rotation_step_deg, ROTATION_STEPS_DEG, "0.1"))
        g.dd_tstep = g.dropdown("Translation step (m)", [f"{s:g}" for s in TRANSLATION_STEPS_M],
                                initial_value=step_option(ctl.translation_step_m, TRANSLATION_STEPS_M, "0.01"))
        for axis in NUDGE_AXES:
            name = NUDGE_LABEL[axis]
            g.nudge_buttons[axis] = g.button_group(name, (f"{name} -", f"{name} +"), hint=_NUDGE_HINT[axis])
        g.btn_undo = g.button("Undo")
        g.btn_redo = g.button("Redo")
        g.btn_reset = g.button("Reset to estimate")
        g.md_score = gui.add_markdown("live score: …")
        keys = " · ".join(f"{a}/{b} {NUDGE_LABEL[NUDGE_KEYS[a][0]].lower()} -/+" for a, b in
                          zip(list(NUDGE_KEYS)[::2], list(NUDGE_KEYS)[1::2]))
        g.md_keys = gui.add_markdown(f"Keys (while the Overlay view is shown): {keys}")
    for key, (axis, sign) in NUDGE_KEYS.items():
        name = f"Nudge {NUDGE_LABEL[axis]} {'+' if sign > 0 else '-'}"
        g.key_commands[key] = g.controls.add_command(gui.add_command(name, hotkey=key, disabled=True))


def _pick_panel(g: Gui, ctl: Any) -> None:
    gui = g.gui
    with gui.add_folder("Pick points", expand_by_default=False):
        gui.add_markdown("In the Overlay view click an image point; the 3D view opens from the camera: click the "
                         "same point in the cloud. Four pairs or more, then **Solve** (PnP with RANSAC).")
        g.cb_pick = g.checkbox("Pick points", initial_value=False)
        g.md_picks = gui.add_markdown("")
        g.dd_pick = g.dropdown("Pair", pair_options(ctl.picks))
        g.btn_unpick = g.button("Remove pair")
        g.btn_solve = g.button("Solve", hint="PnP with RANSAC on the pairs: the result becomes the initial guess")


def pair_options(picks: list) -> list[str]:
    return [f"pair {i + 1}" for i in range(len(picks))] or [NO_PAIR]


def _result_panel(g: Gui) -> None:
    gui = g.gui
    with gui.add_folder("Result"):
        g.md_result = gui.add_markdown("")
        g.btn_check = g.button("Check repeatability",
                               hint="restart the edge method 8 times near the shown extrinsic: how far the restarts "
                                    "scatter per axis shows what the data leaves loose (a few seconds)")
        g.md_check = gui.add_markdown("")
        g.btn_accept = g.button("Accept", color="green")
        g.btn_save = g.button("Save", icon=viser.Icon.DEVICE_FLOPPY)
        g.md_saved = gui.add_markdown("")
        g.btn_report = g.button("Export report",
                                hint="report.html in the session folder: every frame and camera at the start and now")
        g.md_report = gui.add_markdown("")


def _scene_panel(g: Gui, ctl: Any) -> None:
    with g.gui.add_folder("Scene", expand_by_default=False):
        g.dd_cloud_colour = g.dropdown("Cloud colour", render.CLOUD_COLOURINGS,
                                       initial_value="intensity" if ctl.scene.intensity is not None else "height")
        g.sl_cloud_size = g.slider("Cloud point size", min=0.01, max=0.3, step=0.01, initial_value=0.02)
        g.cb_grid = g.checkbox("Show sample grid", initial_value=True)
        g.cb_gt = g.checkbox("Show ground truth", initial_value=True)
