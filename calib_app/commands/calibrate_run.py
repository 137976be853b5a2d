"""Running one ``calib-app calibrate`` job from its parsed arguments, and reporting it (stderr notes, stdout lines).

Shared by the plain command (commands/calibrate.py, which imports this module in its ``run``) and its rig-folder loop
(commands/calibrate_rig.py). The calibration modules (torch) are imported inside the functions.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

from calib_app.errors import InputError


def evidence_config(steps: int):
    """The EvidenceConfig of --guard-steps (None for 0); InputError for a negative count."""
    from calib_app.edges.evidence import EvidenceConfig

    if steps < 0:
        raise InputError(None, f"--guard-steps must be >= 0, got {steps}")
    return None if steps == 0 else EvidenceConfig(steps=steps)


def calibrate_inputs(args: argparse.Namespace, inputs: tuple, files, out: str, trace: str | None):
    """run_calibrate on ``inputs`` = (cloud(s), image(s), intrinsics, init, YAML to write) with the job of ``args``
    (its trace at ``trace``), a progress bar on a terminal; with a recording's ``files``, the final YAML and snippets
    at ``out`` (recordings.to_calibrate.finish) and the temporary frames removed. Returns (result, paths)."""
    from calib_app.calibrate import run_calibrate
    from calib_app.recordings import to_calibrate

    cloud, image, intrinsics, init, calib_out = inputs
    bar = None
    if sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=0, desc='retrieve', unit='it', file=sys.stderr, leave=False)

    def progress(done: int, total: int) -> None:
        if bar is not None:
            bar.total = total
            bar.n = done
            bar.refresh()

    try:
        job = job_for(args, init, trace)
        result, paths = run_calibrate(cloud, image, intrinsics, calib_out, job, progress=progress)
        if files is not None:
            paths = to_calibrate.finish(files, out, paths, args.init_from_tf)
    finally:
        if bar is not None:
            bar.close()
        if files is not None:
            files.cleanup()
    return result, paths


def job_for(args: argparse.Namespace, init: str | None, trace: str | None):
    """The CalibrateJob of ``args`` with this start file and trace path."""

    return dataclasses.replace(job_from_args(args), init=init, trace=trace)


def print_notes(result, files, who: str = '') -> None:
    """The run's notes and warnings on stderr, each line prefixed 'calib-app calibrate: ' and ``who`` ('CAM: ')."""
    def say(kind: str, text: str) -> None:
        print(f'calib-app calibrate: {who}{kind}: {text}', file=sys.stderr)

    if files is not None and files.note:
        say('note', files.note)
    if result.found_start:
        f = result.found_start
        say('note', f'without --init, the start was found on the first frame ({f["method"]}, {f["seconds"]:.0f} s; '
                    f'kept its {f["kept"].replace("_", " ")} by the edge self-score over all frames) and refined '
                    f'over all frames from there')
    if result.reverted and result.guard_note:
        say('warning', result.guard_note)
    elif result.reverted:
        ref = "the global stage's result" if result.T_guard is not None else "the start"
        kept = ref if result.T_guard is not None else "the starting T_cam_lidar"
        say('warning', f'the result scored below {ref} ({result.found_score:.6g} vs {result.start_score:.6g} by its '
                       f'own scorer); kept {kept}')
    if result.start_choice:
        c = result.start_choice
        kept = "the global stage's" if c["kept"] == "global" else "the default start's (camera along LiDAR +x)"
        say('note', f'without --init, kept {kept} path ({_votes(c, "global", "start")})')
    if result.heading_choice and result.heading_choice["kept"] == "turned":
        say('note', f'the global stage ended with the camera looking the wrong way; kept the camera turned round '
                    f'({_votes(result.heading_choice, "turned", "found")})')
    if result.note:
        say('note', result.note)
    spread = uncertainty_text((result.evidence or {}).get('uncertainty'))
    if spread:
        say('note', spread)


def print_summary(result, paths: dict, files, who: str = '') -> None:
    """The 'wrote ...' lines on stdout (``who``: 'CAM: ' before each)."""
    from calib_app.geometry.se3 import invert, rotation_angle

    D = invert(result.T_start) @ result.T_cam_lidar
    moved_deg = float(np.degrees(rotation_angle(D[:3, :3])))
    moved_m = float(np.linalg.norm(D[:3, 3]))
    stages = ', '.join(f"{s['scorer']} {s['schedule']} ({s['iterations'][1] - s['iterations'][0]} it)"
                       for s in result.stage_summary())
    print(f'{who}wrote {paths["out"]}: {result.method}, score {result.score:.6g} (start {result.start_score:.6g}), '
          f'{stages}, {result.timings["total_s"]:.1f} s; moved {moved_deg:.3f} deg, {moved_m:.4f} m from the start'
          + (' (reverted to the start)' if result.reverted else '')
          + deskew_text(result.ego_speed_mps))
    if paths['trace']:
        print(f'{who}wrote {paths["trace"]} and {paths["trace_json"]}')
    if files is not None:
        print(f'{who}wrote {paths["urdf"]} and {paths["launch"]} ({files.recording.lidar_frame} -> '
              f'{files.recording.camera_frame})')


def uncertainty_text(unc: dict | None) -> str:
    """One line of the evidence's per-axis standard deviations ('' when there is none)."""
    if not unc or unc.get("rot_deg") is None:
        return ""

    def fmt(v, scale, unit):
        return "not pinned" if v is None else f"{scale * v:.2f} {unit}"

    r = ", ".join(f"r{a} {fmt(v, 1.0, 'deg')}" for a, v in zip("xyz", unc["rot_deg"]))
    t = ", ".join(f"t{a} {fmt(v, 100.0, 'cm')}" for a, v in zip("xyz", unc["trans_m"]))
    return (f"per-axis standard deviation over {unc['units']} image regions/frames (camera axes; the spread of "
            f"the data, not a bound on the objective's bias): {r}; {t}")


def deskew_text(speed) -> str:
    """'; cloud de-skewed for 9 m/s' (per frame: 'clouds de-skewed for 9, 0 m/s'); '' for a static rig."""
    if isinstance(speed, (list, tuple)):
        return f"; clouds de-skewed for {', '.join(f'{v:g}' for v in speed)} m/s" if any(speed) else ""
    return f"; cloud de-skewed for {speed:g} m/s" if speed else ""


def job_from_args(args: argparse.Namespace):
    """The CalibrateJob of calibrate's parsed arguments."""
    from calib_app.calibrate import GLOBAL_TAIL_VIEWS, CalibrateConfig, CalibrateJob, TailSettings

    tail = TailSettings(restarts=args.tail_restarts, from_level=args.tail_from_level,
                        views=GLOBAL_TAIL_VIEWS if args.tail_views is None else args.tail_views)
    config = CalibrateConfig(method=args.method, schedule=args.schedule, search=args.search,
                             hypotheses=args.hypotheses, tail=tail)
    return CalibrateJob(init=args.init, checkpoint=args.checkpoint, trace=args.trace, ego_speed=args.ego_speed,
                        sweep_hz=args.sweep_hz, clockwise=args.spin == 'cw', restarts=args.restarts, config=config,
                        evidence=evidence_config(args.guard_steps))


def _votes(choice: dict, a: str, b: str) -> str:
    """What decided a path choice, for a note: 'edge self-scores A x, B y', preceded by both 1 - NID scores when the
    intensity decided."""
    edge = choice["edge_self_scores"]
    text = f'edge self-scores {a} {edge[a]:.3f}, {b} {edge[b]:.3f}'
    if choice.get("decided_by") == "intensity":
        nid = choice["intensity_scores"]
        return f'decided by the LiDAR intensity against the image, 1 - NID {a} {nid[a]:.4f}, {b} {nid[b]:.4f}; {text}'
    return text
