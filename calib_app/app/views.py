"""Drawing the app's views from the state of its ``SessionController``: the scene (cloud, frusta, samples), the
overlay and heatmap images and the panels' text. ``Views.redraw(flags)`` draws the parts a batch of commands
touched (``calib_app.app.redraw.Redraw``); it runs on the app's command thread inside ``server.atomic()``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from calib_app.app import engine, render
from calib_app.app.controller import session_deskew
from calib_app.app.gui import NO_RUN, Gui, pair_options
from calib_app.app.redraw import Redraw
from calib_app.app.state import delta_between
from calib_app.sessions import list_sessions

OVERLAY_MAX_WIDTH = 960            # px sent to the browser for the panel's overlay / edge views
VIEW_SIZE = (1600, 1000)           # the Overlay view's size until a browser tells its canvas size
VIEW_MAX = (3840, 2400)
FRUSTUM_IMAGE_MAX_WIDTH = 480
CHECKING_TEXT = "checking: the edge method restarted 8 times near the shown extrinsic …"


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


class Views:
    """The drawn state of one app. ``app`` gives ``ctl`` (the open session's controller, which changes when
    another session is opened), ``sessions_root``, ``checking``, ``gizmo_T`` (a gizmo drag in progress),
    ``nudge_t0`` and ``timings``; ``on_gizmo`` is bound to the estimate's transform gizmo; ``request_score``
    asks for the live score of the shown pose."""

    def __init__(self, app: Any, gui: Gui, on_gizmo: Callable[[Any], None], request_score: Callable[[], None]):
        self.app = app
        self.g = gui
        self.server = gui.server
        self.on_gizmo = on_gizmo
        self.request_score = request_score
        self.save_error: str | None = None     # the last Save's failure, shown until a Save succeeds
        self._nodes: dict[str, Any] = {}
        self._edge_cache: tuple[Any, np.ndarray, np.ndarray] | None = None
        self._display_cache: tuple[Any, Any, np.ndarray] | None = None
        self._full_edge_cache: tuple[Any, np.ndarray, np.ndarray] | None = None
        self.view_map: render.ViewMap | None = None   # where the Overlay view's image lies (clicks)
        self.last_view: np.ndarray | None = None
        self.cloud_handle: Any = None
        self.gizmo: Any = None

    def forget_scene(self) -> None:
        """Drop what was cached for the previous session's scene (another session was opened)."""
        self._edge_cache = self._display_cache = self._full_edge_cache = None

    # ------------------------------------------------------------------------------------------ overlay view
    def _full_overlay(self, T: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
        """The overlay (or edge view) at the image's own resolution, with the picked points marked: only its part
        ``box`` = (u0, v0, u1, v1) (what the view shows; the whole image at zoom 1)."""
        sc = self.app.ctl.scene
        a, b, c, d = box
        if self.g.cb_edges.value:
            if self._full_edge_cache is None or self._full_edge_cache[0] is not sc:
                self._full_edge_cache = (sc, *engine.edge_maps(sc, sc.image))
            _, img_edges, lidar_edge_pts = self._full_edge_cache
            out = render.edge_view(img_edges, sc.image, lidar_edge_pts, sc.camera, T,
                                   radius=max(int(self.g.sl_psize.value) - 1, 0))[b:d, a:c]
        else:
            colour = self.g.dd_ov_colour.value
            if colour == "intensity" and sc.intensity is None:
                colour = "depth"
            out = render.overlay_dots(sc.image, sc.points, sc.camera, T, color=colour, intensity=sc.intensity,
                                      radius=int(self.g.sl_psize.value), alpha=float(self.g.sl_blend.value),
                                      window=box)
        ctl = self.app.ctl
        marks = [(p["uv"], f"{i + 1}") for i, p in enumerate(ctl.picks) if p["frame"] == ctl.frame_name()]
        if self.app.pick_uv is not None:
            marks.append((self.app.pick_uv, "?"))
        if marks:
            out = render.mark_points(out, np.array([m[0] for m in marks]) - np.array([a, b]), [m[1] for m in marks])
        return out

    def view_size(self) -> tuple[int, int]:
        """The Overlay view's pixel size: the canvas of the last browser tab that reported one."""
        w, h = self.app.canvas_size or VIEW_SIZE
        return int(np.clip(w, 16, VIEW_MAX[0])), int(np.clip(h, 16, VIEW_MAX[1]))

    def draw_overlay_view(self, T: np.ndarray) -> None:
        """The full-size overlay as the main area's picture (the 3D scene hidden), zoomed and panned."""
        cam = self.app.ctl.scene.camera
        zw = render.zoom_geometry(cam.width, cam.height, *self.view_size(), float(self.g.sl_zoom.value),
                                  float(self.g.sl_pan_x.value), float(self.g.sl_pan_y.value))
        view = render.zoom_compose(self._full_overlay(T, zw.box), zw)  # only the part shown is drawn
        self.view_map = zw.view_map
        self.server.scene.set_background_image(view, format="jpeg", jpeg_quality=90)
        self.last_view = view

    def show_main(self, overlay: bool) -> None:
        """The main area: the Overlay view (3D scene hidden, hotkeys on) or the 3D view."""
        self.server.scene.set_global_visibility(not overlay)
        self.g.img_overlay.visible = not overlay  # not drawn while the full-size view is: hidden, never stale
        if not overlay:
            self.server.scene.set_background_image(None)
            self.view_map = None
        for cmd in self.g.key_commands.values():
            cmd.disabled = not overlay
        picking = not overlay and self.app.pick_3d  # the cloud seen from the camera: nothing in front of it
        if self.gizmo is not None:
            self.gizmo.visible = not picking         # with its frustum and image
        for name, shown in (("/initial_guess", True), ("/ground_truth", bool(self.g.cb_gt.value))):
            if name in self._nodes:
                self._nodes[name].visible = shown and not picking

    def look_from_camera(self, T_cam_lidar: np.ndarray, client: Any = None) -> None:
        """Put the tab's 3D view where the camera is (its field of view, looking along its optical axis), so the
        point to pick lies near where it was clicked in the image."""
        T_lidar_cam = np.linalg.inv(np.asarray(T_cam_lidar, dtype=np.float64))
        centre, fwd, down = T_lidar_cam[:3, 3], T_lidar_cam[:3, 2], T_lidar_cam[:3, 1]
        fov, _ = render.frustum_fov_aspect(self.app.ctl.scene.camera)
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            with c.atomic():
                c.camera.fov = fov
                c.camera.position = tuple(centre)
                c.camera.look_at = tuple(centre + 10.0 * fwd)
                c.camera.up_direction = tuple(-down)

    def _draw_picks(self) -> None:
        ctl, g = self.app.ctl, self.g
        options = pair_options(ctl.picks)
        g.dd_pick.options = options
        if g.dd_pick.value not in options:
            g.dd_pick.value = options[0]
        pnp = ctl.session.state.get("pnp") or {}
        errors = pnp.get("errors_px") if pnp.get("n") == len(ctl.picks) else None
        lines = []
        for i, p in enumerate(ctl.picks):
            err = "" if errors is None else (f" — reprojection **{errors[i]:.2f} px**"
                                             + ("" if pnp["inliers"][i] else " (outlier)"))
            lines.append(f"{i + 1}. frame {p['frame']}: ({p['uv'][0]:.1f}, {p['uv'][1]:.1f}) px ↔ "
                         f"({p['xyz'][0]:.2f}, {p['xyz'][1]:.2f}, {p['xyz'][2]:.2f}) m{err}")
        notes = []  # paragraphs after the list
        if self.app.pick_uv is not None:
            notes.append(f"next: click the 3D point for ({self.app.pick_uv[0]:.1f}, {self.app.pick_uv[1]:.1f}) px")
        if errors is not None:
            rms = float(np.sqrt(np.mean(np.square([e for e, k in zip(errors, pnp["inliers"]) if k]))))
            notes.append(f"Solved: RMS reprojection error **{rms:.2f} px** over {sum(pnp['inliers'])} inliers; "
                         "the result is the initial guess")
        g.md_picks.content = "\n\n".join(["\n".join(lines)] * bool(lines) + notes) or "no pairs yet"

    def redraw(self, dirty: Redraw) -> None:
        skip_gizmo = bool(dirty & Redraw.POSE_NO_GIZMO)
        if skip_gizmo:
            dirty |= Redraw.POSE
        if dirty & Redraw.CLOUD:
            self._draw_cloud()
        elif dirty & Redraw.CLOUD_SIZE:
            self.cloud_handle.point_size = float(self.g.sl_cloud_size.value)
        if dirty & Redraw.STATIC:
            self._draw_static_frusta()
        if dirty & Redraw.GUI:
            self._draw_session_panel()
        if dirty & (Redraw.TRACES | Redraw.GUI):
            runs = self.app.ctl.runs() or [NO_RUN]
            self.g.dd_trace.options = runs
            self.g.dd_trace.value = self.app.ctl.run_id if self.app.ctl.run_id in runs else runs[-1]
        if dirty & (Redraw.SLIDER | Redraw.GUI):
            self.g.sl_iter.max = max(self.app.ctl.n_iterations, 0)
            self.g.sl_iter.value = self.app.ctl.iteration
        if dirty & Redraw.POSE and not skip_gizmo:
            self._draw_estimate()
        if dirty & (Redraw.POSE | Redraw.OVERLAY) or (dirty & Redraw.ITERATION
                                                      and self.g.dd_ov_pose.value == "iteration"):
            self._draw_overlay()
        if dirty & Redraw.ITERATION:
            self._draw_iteration()
        elif dirty & Redraw.HEATMAPS:
            self._draw_heatmaps()
        if dirty & (Redraw.POSE | Redraw.RESULT):
            self._draw_result()
        if dirty & (Redraw.POSE | Redraw.SCORE):
            self.request_score()
        if dirty & (Redraw.PICKS | Redraw.GUI):
            self._draw_picks()

    def _draw_heatmaps(self) -> None:
        ctl = self.app.ctl
        if ctl.trace is None or ctl.iteration <= 0:
            return
        imgs = engine.heatmap_images(ctl.trace, ctl.iteration - 1, self.g.dd_pair.value)
        self.g.img_trans.image = imgs["translation"]
        self.g.img_rot.image = imgs["rotation"]
        self.g.img_pair.image = imgs["pair"]

    def _draw_session_panel(self) -> None:
        ctl = self.app.ctl
        inputs = ctl.session.state["inputs"]
        lines = [f"**{ctl.session.name}** — `{ctl.session.path}`"]
        for kind in ("cloud", "image", "intrinsics"):
            if kind in inputs:
                lines.append(f"- {kind}: `{Path(inputs[kind]).name}`")
        cam = ctl.scene.camera
        lines.append(f"- {len(ctl.scene.points)} points, image {cam.width}×{cam.height}, fx {cam.fx:.1f}")
        lines.append(f"- ground truth: {'known' if ctl.scene.T_gt is not None else 'unknown'}")
        lines += [f"- **{rid} unavailable**: {why}" for rid, why in ctl.unavailable.items()]
        lines += [f"- note: {n}" for n in ctl.session.notes]  # what opening repaired (e.g. a rebuilt session.json)
        motion = session_deskew(ctl.session)
        lines.append("- rig standing still (no de-skew)" if motion is None else
                     f"- cloud de-skewed for {motion['ego_speed_mps']:g} m/s ({motion['sweep_hz']:g} Hz sweep, "
                     f"{'cw' if motion['clockwise'] else 'ccw'})")
        self.g.md_session.content = "\n".join(lines)
        names = list_sessions(self.app.sessions_root) or [ctl.session.name]
        self.g.dd_session.options = names
        if ctl.session.name in names:
            self.g.dd_session.value = ctl.session.name
        n_runs = len(ctl.runs())
        self.g.md_run.content = (f"{n_runs} run(s) so far" if n_runs else "no run yet: press **Run**")

    def _draw_cloud(self) -> None:
        sc = self.app.ctl.scene
        idx = render.subsample_for_display(len(sc.points))
        pts = sc.points[idx]
        inten = None if sc.intensity is None else sc.intensity[idx]
        colours = render.cloud_colors(pts, inten, self.g.dd_cloud_colour.value)
        self.cloud_handle = self.server.scene.add_point_cloud(
            "/cloud", pts, colours, point_size=float(self.g.sl_cloud_size.value), precision="float32",
            point_shape="square", point_shading="flat")

    def _frustum(self, name: str, T_cam_lidar: np.ndarray, color: tuple[int, int, int],
                 image: np.ndarray | None = None, scale: float = 1.0, visible: bool = True) -> Any:
        fov, aspect = render.frustum_fov_aspect(self.app.ctl.scene.camera)
        wxyz, pos = render.camera_pose_in_lidar(T_cam_lidar)
        return self._node(self.server.scene.add_camera_frustum(
            name, fov=fov, aspect=aspect, scale=scale, color=color, image=image, wxyz=wxyz, position=pos,
            visible=visible, thickness=0.03))

    def _draw_static_frusta(self) -> None:
        sc = self.app.ctl.scene
        self._remove("/initial_guess", "/ground_truth", "/iteration", "/samples", "/samples_best",
                     "/sampling_region")
        if sc.T_init is not None:
            self._frustum("/initial_guess", sc.T_init, (150, 150, 150), scale=0.8)
        if sc.T_gt is not None:
            self._frustum("/ground_truth", sc.T_gt, (30, 190, 60), scale=0.9, visible=bool(self.g.cb_gt.value))
        # the estimate: a gizmo with the frustum (and the image) as its child, so a drag moves both at once
        wxyz, pos = render.camera_pose_in_lidar(self.app.ctl.T_current)
        self.gizmo = self.server.scene.add_transform_controls("/estimate", scale=1.5, wxyz=wxyz, position=pos,
                                                              depth_test=False, line_width=2.0)
        self.gizmo.on_update(self.on_gizmo)
        fov, aspect = render.frustum_fov_aspect(self.app.ctl.scene.camera)
        cam_small, _ = render.display_camera(self.app.ctl.scene.camera, FRUSTUM_IMAGE_MAX_WIDTH)
        img_small = render.resize_for_display(sc.image, sc.camera, cam_small)
        self.frustum = self.server.scene.add_camera_frustum("/estimate/frustum", fov=fov, aspect=aspect, scale=1.0,
                                                            color=(230, 60, 40), image=img_small,
                                                            format="jpeg", jpeg_quality=80, thickness=0.04)
        cam_pos = pos
        fwd = np.asarray(self.app.ctl.T_current)[2, :3]
        self.server.initial_camera.position = tuple(cam_pos - 4.0 * fwd + np.array([0.0, 0.0, 1.6]))
        self.server.initial_camera.look_at = tuple(cam_pos + 3.0 * fwd)

    def _draw_estimate(self) -> None:
        wxyz, pos = render.camera_pose_in_lidar(self.app.ctl.T_current)
        self.gizmo.wxyz = wxyz
        self.gizmo.position = pos

    def _display(self) -> tuple[Any, np.ndarray]:
        """The camera and image scaled for the browser (cached per session)."""
        sc = self.app.ctl.scene
        if self._display_cache is None or self._display_cache[0] is not sc:
            cam, _ = render.display_camera(sc.camera, OVERLAY_MAX_WIDTH)
            self._display_cache = (sc, cam, render.resize_for_display(sc.image, sc.camera, cam))
        return self._display_cache[1], self._display_cache[2]

    def _overlay_T(self) -> np.ndarray:
        if self.app.gizmo_T is not None:
            return self.app.gizmo_T
        if self.g.dd_ov_pose.value == "iteration" and self.app.ctl.trace is not None:
            return self.app.ctl.pose_at(self.app.ctl.iteration)
        return self.app.ctl.T_current

    def _draw_overlay(self) -> None:
        t0 = time.perf_counter()
        T = self._overlay_T()
        if self.g.cb_overlay_view.value and not self.app.pick_3d:
            self.draw_overlay_view(T)  # the full-size view; the panel's small copy is hidden until it is closed
        else:
            self.g.img_overlay.image = self._panel_overlay(T)
        now = time.perf_counter()
        self.app.timings["overlay_draw"] = now - t0
        if self.app.nudge_t0 is not None:
            self.app.timings["nudge_to_overlay"] = now - self.app.nudge_t0
            self.app.nudge_t0 = None

    def _panel_overlay(self, T: np.ndarray) -> np.ndarray:
        """The overlay (or edge view) at the panel's size."""
        sc = self.app.ctl.scene
        cam, img = self._display()
        if self.g.cb_edges.value:
            if self._edge_cache is None or self._edge_cache[0] is not sc:
                self._edge_cache = (sc, *engine.edge_maps(sc, img))
            _, img_edges, lidar_edge_pts = self._edge_cache
            radius = max(int(self.g.sl_psize.value) - 1, 0)
            return render.edge_view(img_edges, img, lidar_edge_pts, cam, T, radius=radius)
        colour = self.g.dd_ov_colour.value
        if colour == "intensity" and sc.intensity is None:
            colour = "depth"
        return render.overlay_dots(img, sc.points, cam, T, color=colour, intensity=sc.intensity,
                                   radius=int(self.g.sl_psize.value), alpha=float(self.g.sl_blend.value))

    def _draw_iteration(self) -> None:
        ctl = self.app.ctl
        k = ctl.iteration
        n = ctl.n_iterations
        scene = self.server.scene
        if ctl.trace is None:
            self.g.md_iter.content = "no run yet"
            return
        T_k = ctl.pose_at(k)
        self._frustum("/iteration", T_k, (250, 160, 20), scale=0.7)
        info = ctl.iteration_info(k)
        if info is None:  # k = 0: the start
            self.g.md_iter.content = (f"**iteration 0 / {n}** (the start)  \n"
                                    f"error vs GT: {_fmt_err(ctl.error(T_k)) if ctl.scene.T_gt is not None else '—'}")
            self._hide("/samples", "/samples_best", "/sampling_region", "/consensus", "/consensus_mean")
            for h in (self.g.img_trans, self.g.img_rot, self.g.img_pair):
                h.image = render.placeholder(f"iteration 0: the start ({n} iterations)")
            return
        i = k - 1
        it = engine.iteration_arrays(ctl.trace, i)
        show = bool(self.g.cb_grid.value)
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
        imgs = engine.heatmap_images(ctl.trace, i, self.g.dd_pair.value)
        self.g.img_trans.image = imgs["translation"]
        self.g.img_rot.image = imgs["rotation"]
        self.g.img_pair.image = imgs["pair"]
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
        self.g.md_iter.content = "  \n".join(lines)

    def _draw_consensus(self, k: int, size: float, show: bool) -> dict | None:
        """The tail consensus after iteration k, if any: its ends' camera centres (cyan dots), their mean (sphere)."""
        cons = engine.consensus_at(self.app.ctl.trace, k)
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
        if self.app.checking:
            return CHECKING_TEXT
        check = self.app.ctl.check_for(T)
        if check is None:
            return ("not checked at this extrinsic yet" if self.app.ctl.session.state.get("repeatability") is None
                    else "the last check was made at another extrinsic: press Check repeatability again")
        t = " ".join(f"{100 * v:.1f}" for v in check["trans_m"])
        r = " ".join(f"{v:.2f}" for v in check["rot_deg"])
        verdict = (f"**loose: {', '.join(check['loose_axes'])}** (over 1 cm / 0.1°): the data does not decide "
                   "these; more frames of the rig pin them better" if check["loose_axes"]
                   else "every axis within 1 cm / 0.1° (a spread, not an error bound)")
        return (f"repeatability ({check['restarts']} restarts, camera axes): spread tx ty tz {t} cm, rx ry rz {r} deg"
                f"\n\n{verdict}")

    def _draw_result(self) -> None:
        ctl = self.app.ctl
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
        self.g.md_result.content = "\n\n".join(paragraphs)
        self.g.md_check.content = self._check_text(T)
        saved = ctl.session.state.get("saved")
        if self.save_error is not None:
            self.g.md_saved.content = f"**save failed**: {self.save_error}" + (
                "" if saved is None else f"  \nthe last good save: `{saved['path']}` ({saved['time'][:19]})")
        else:
            self.g.md_saved.content = ("not saved yet" if saved is None
                                       else f"saved to `{saved['path']}` ({saved['time'][:19]})")
