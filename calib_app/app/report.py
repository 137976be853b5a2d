"""The QA report of a session: one self-contained HTML file (images embedded) in the session folder that opens in a
browser without a server. For every frame and camera: the overlay at the start (the initial guess) and at the result
(the accepted extrinsic, else the shown one), the edge view at the result, the edge score before / after; per
camera: the extrinsic, the method and provenance (runs, picks, saves), the per-axis uncertainty of the last
repeatability check with what it means, and the errors against the reference when one is known. No viser.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from calib_app import session_rig
from calib_app.app import engine, render
from calib_app.app.controller import camera_frame_error, load_scene
from calib_app.calibrate import T_CAM_LIDAR_AXES
from calib_app.io.atomic import atomic_write_text
from calib_app.sessions import Session

REPORT_FILE = "report.html"
REPORT_WIDTH = 960
_CSS = ("body{font-family:sans-serif;margin:24px;max-width:1400px} img{max-width:100%;border:1px solid #ccc}"
        " table{border-collapse:collapse} td,th{border:1px solid #ccc;padding:2px 6px;font-size:13px}"
        " .row{display:flex;gap:8px;flex-wrap:wrap} .row figure{margin:0;flex:1 1 400px}"
        " figcaption{font-size:13px;color:#444}")


def _jpeg(rgb: np.ndarray) -> str:
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, 85])
    if not ok:
        raise ValueError("could not encode a report image")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def _views(session: Session) -> list[tuple[int, str]]:
    st = session.state
    if not session_rig.is_rig(st):
        return [(0, "camera")]
    return [(i, c) for c in st["rig"]["cameras"] for i in session_rig.frames_of(st, c)]


def _as_T(m: Any) -> np.ndarray | None:
    return None if m is None else np.asarray(m, dtype=np.float64)


def _camera_T(session: Session, camera: str) -> tuple[np.ndarray | None, np.ndarray | None, dict[str, Any]]:
    """(start, result, the camera's fields) of one camera: the initial guess and the accepted (else current)."""
    st = session.state
    fields = session_rig.camera_state(st, camera) if session_rig.is_rig(st) else st
    acc = fields.get("accepted")
    result = _as_T(acc["T_cam_lidar"]) if acc else _as_T(fields.get("T_current"))
    return _as_T(fields.get("T_init")), result, fields


def _fmt_T(T: np.ndarray) -> str:
    return "<table>" + "".join("<tr>" + "".join(f"<td>{v: .6f}</td>" for v in row) + "</tr>" for row in T) + "</table>"


def _edge_score(scene: Any, T: np.ndarray, T_ref: np.ndarray) -> float:
    return float(engine.score_pose("edge", scene, T, T_ref))


def _view_section(session: Session, frame: int, camera: str, T0: np.ndarray, T1: np.ndarray) -> str:
    scene = load_scene(session, frame, camera) if session_rig.is_rig(session.state) else load_scene(session)
    cam, _ = render.display_camera(scene.camera, REPORT_WIDTH)
    img = render.resize_for_display(scene.image, scene.camera, cam)
    start = render.overlay_dots(img, scene.points, cam, T0, radius=1, alpha=0.85)
    result = render.overlay_dots(img, scene.points, cam, T1, radius=1, alpha=0.85)
    edges, lidar_edges = engine.edge_maps(scene, img)
    edge = render.edge_view(edges, img, lidar_edges, cam, T1, radius=1)
    s0, s1 = _edge_score(scene, T0, T1), _edge_score(scene, T1, T1)
    name = (session.state["rig"]["frames"][frame]["name"] if session_rig.is_rig(session.state)
            else Path(session.state["inputs"]["image"]).name)
    err = ""
    if scene.T_gt is not None:
        e0, e1 = camera_frame_error(T0, scene.T_gt), camera_frame_error(T1, scene.T_gt)
        err = (f"<p>error against the reference: start RRE {e0['rre_deg']:.3f}° RTE {100 * e0['rte_m']:.2f} cm → "
               f"result <b>RRE {e1['rre_deg']:.3f}° RTE {100 * e1['rte_m']:.2f} cm</b></p>")
    return (f'<section class="view" data-frame="{html.escape(name)}" data-camera="{html.escape(camera)}">'
            f"<h3>frame {html.escape(name)} · camera {html.escape(camera)}</h3>"
            f"<p>edge score (anchored at the result; higher is better): start {s0:.5g} → result {s1:.5g}</p>{err}"
            '<div class="row">'
            f'<figure><img class="overlay-start" src="{_jpeg(start)}"><figcaption>start (initial guess)</figcaption>'
            f'</figure><figure><img class="overlay-result" src="{_jpeg(result)}"><figcaption>result</figcaption>'
            f'</figure><figure><img class="edge-view" src="{_jpeg(edge)}"><figcaption>edge view at the result: '
            "image edges cyan, LiDAR depth edges magenta</figcaption></figure></div></section>")


def _uncertainty(fields: dict[str, Any], T1: np.ndarray) -> str:
    rep = fields.get("repeatability")
    if not rep or not np.allclose(np.asarray(rep["T_cam_lidar"]), T1, atol=1e-9):
        return ("<p>per-axis uncertainty: no repeatability check at this extrinsic (press <i>Check "
                "repeatability</i> in the app)</p>")
    rows = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>"
                   for k, v in rep.items() if k not in ("T_cam_lidar", "time"))
    return ("<p>per-axis uncertainty (the repeatability check: the edge method restarted near the result; how far "
            "the restarts scatter per axis is what the data leaves loose — a large spread on an axis means the "
            f"frames do not pin it):</p><table>{rows}</table>")


def report_html(session: Session) -> str:
    """The report's HTML text (module docstring)."""
    st = session.state
    cameras = st["rig"]["cameras"] if session_rig.is_rig(st) else ["camera"]
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>calib-app report: {html.escape(session.name)}"
             f"</title><style>{_CSS}</style></head><body><h1>Calibration report: {html.escape(session.name)}</h1>"
             f"<p>written {_dt.datetime.now().isoformat(timespec='seconds')} by calib-app; "
             f"{len(_views(session))} view(s), {len(cameras)} camera(s)</p>"]
    for camera in cameras:
        T0, T1, fields = _camera_T(session, camera)
        start_note = "initial guess" if T0 is not None else "no initial guess: the LiDAR-axes start"
        if T0 is None:
            T0 = np.asarray(T_CAM_LIDAR_AXES, dtype=np.float64)
        T1 = T0 if T1 is None else T1
        runs = fields.get("runs") or []
        method = (", ".join(f"{r['id']} {html.escape(r['method'])}/{html.escape(str(r['schedule']))} "
                            f"({r.get('seconds', 0):.1f} s)" for r in runs) or "no run")
        pnp = fields.get("pnp")
        provenance = [f"start: {start_note}", f"runs: {method}",
                      f"picked pairs: {len(fields.get('picks') or [])}"
                      + ("" if not pnp else f" (PnP RMS of the last Solve over {pnp['n']} pairs)"),
                      f"accepted: {'yes, ' + fields['accepted']['time'] if fields.get('accepted') else 'no'}",
                      f"saved: {fields['saved']['path'] if fields.get('saved') else 'no'}"]
        parts.append(f"<h2>camera {html.escape(camera)}</h2><p>result T_cam_lidar:</p>{_fmt_T(T1)}<ul>"
                     + "".join(f"<li>{html.escape(p)}</li>" for p in provenance) + "</ul>" + _uncertainty(fields, T1))
        for frame, cam in _views(session):
            if cam == camera:
                parts.append(_view_section(session, frame, camera, T0, T1))
    parts.append("</body></html>\n")
    return "".join(parts)


def write_report(session: Session) -> Path:
    """Write sessions/NAME/report.html (atomic) and record it in the history; returns its path."""
    path = atomic_write_text(session.path / REPORT_FILE, report_html(session))
    session.log("report", path=str(path))
    return path
