"""calib_app.calibrate.evidence: the intensity check that a move the held-out edge test kept must also pass, on real
frames of ../shared/data/real (KITTI raw, and OpenCalib's distorted 1920x1200 images)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calib_app.calibrate import evidence
from calib_app.calibrate.evidence import _second_opinion, frames_of, intensity_check
from calib_app.calibrate.result import CalibrationResult
from calib_app.edges.evidence import EvidenceConfig
from calib_app.io.rig import load_view, read_rig
from calib_app.retrieval.frames import Frame, MultiFrame
from calib_app.retrieval.sampling import offsets_to_T


def _frame(real_rigs, rig: str, camera: str, k: int = 0) -> tuple[Frame, np.ndarray]:
    r = read_rig(real_rigs / rig)
    f = [f for f, _ in r.views(camera)][k]
    lv = load_view(f, camera)
    frame = Frame(points=lv.points_at_image_time(), image=lv.image, camera=lv.view.camera,
                  intensity=lv.cloud.intensity, ring=lv.cloud.ring)
    return frame, np.asarray(f.views[camera].static_T_cam_lidar)


def _off(T: np.ndarray, deg: float, cm: float) -> np.ndarray:
    d = np.array([np.radians(deg), -np.radians(deg), np.radians(deg), cm / 100, -cm / 100, cm / 100])
    return offsets_to_T(d[None])[0] @ T


@pytest.mark.parametrize("rig, camera", [("kitti_raw_2011_09_26", "image_02"), ("opencalib_64beam", "center_camera")])
def test_the_intensity_rates_a_move_to_the_truth_above_its_start_and_away_below(real_rigs, rig, camera) -> None:
    frame, T_true = _frame(real_rigs, rig, camera)
    T_off = _off(T_true, 1.5, 5.0)
    toward, away = intensity_check([frame], T_off, T_true), intensity_check([frame], T_true, T_off)
    assert toward["passed"] is True and toward["kept"] > toward["start"], toward
    assert away["passed"] is False and away["kept"] < away["start"], away
    assert toward["frames"] == 1


def test_without_a_usable_intensity_the_check_has_no_say(real_rigs) -> None:
    frame, T_true = _frame(real_rigs, "kitti_raw_2011_09_26", "image_02")
    T_off = _off(T_true, 1.5, 5.0)
    for f in (dataclasses.replace(frame, intensity=None),
              dataclasses.replace(frame, intensity=np.full(len(frame.points), 7.0, np.float32))):
        check = intensity_check([f], T_true, T_off)
        assert check["passed"] is None and check["frames"] == 0


def test_a_move_the_intensity_rates_below_the_start_is_not_kept(real_rigs) -> None:
    frame, T_true = _frame(real_rigs, "kitti_raw_2011_09_26", "image_02")
    T_off = _off(T_true, 1.5, 5.0)
    record = {"kept": "rotation", "reason": "held-out check passed"}
    T = _second_opinion(record, [frame], T_true, T_off)
    assert np.array_equal(T, T_true) and record["kept"] == "start"
    assert "rates it below the start" in record["reason"] and record["intensity"]["passed"] is False
    record = {"kept": "result", "reason": "held-out check passed"}
    assert np.array_equal(_second_opinion(record, [frame], T_off, T_true), T_true) and record["kept"] == "result"


def test_apply_evidence_reverts_to_the_start_when_the_intensity_disagrees(real_rigs, monkeypatch) -> None:
    frame, T_true = _frame(real_rigs, "kitti_raw_2011_09_26", "image_02")
    T_off = _off(T_true, 1.5, 5.0)
    stage = type("S", (), {"stage": type("St", (), {"schedule": None})()})()
    monkeypatch.setattr(evidence, "guarded_walk", lambda *a, **k: (T_off, {"kept": "result", "reason": "passed"}))

    def result() -> CalibrationResult:
        return CalibrationResult(T_cam_lidar=T_off, T_start=T_true, T_init=T_true, score=1.0, start_score=0.5,
                                 reverted=False, stages=[stage], edge_state=(None, None))

    r = result()
    evidence.apply_evidence(r, EvidenceConfig(), frames_of(MultiFrame((frame,))))
    assert r.reverted and np.array_equal(r.T_cam_lidar, T_true) and r.evidence["kept"] == "start"
    assert "1 - NID" in r.guard_note and r.score == 0.5
    r = result()
    evidence.apply_evidence(r, EvidenceConfig(intensity_check=False), [frame])  # the check turned off
    assert not r.reverted and np.array_equal(r.T_cam_lidar, T_off)


def _result(T: np.ndarray) -> CalibrationResult:
    return CalibrationResult(T_cam_lidar=np.asarray(T, dtype=np.float64), T_start=np.eye(4), T_init=None, score=0.0,
                             start_score=0.0, reverted=False, stages=[], timings={})


def test_intensity_self_scores_rate_the_truth_above_the_camera_turned_round_or_aside(real_rigs) -> None:
    from calib_app.calibrate.strategies import turned_round

    frame, T_true = _frame(real_rigs, "kitti_raw_2011_09_26", "image_02", k=20)
    aside = offsets_to_T(np.array([[0.0, np.pi / 2, 0.0, 0.0, 0.0, 0.0]]))[0] @ T_true  # looking 90 deg to one side
    s = evidence.intensity_self_scores([frame], [T_true, turned_round(T_true), aside])
    assert s is not None and len(s) == 3 and s[0] > max(s[1:]), s
    assert evidence.intensity_self_scores([dataclasses.replace(frame, intensity=None)], [T_true]) is None


def test_pick_path_lets_the_intensity_decide_where_asked_and_usable(real_rigs, monkeypatch) -> None:
    """Between the truth and the camera turned round the intensity decides when asked (even where the edge rating
    prefers the wrong one); not asked, or without an intensity, the edge rating does."""
    from calib_app.calibrate import strategies
    from calib_app.calibrate.strategies import pick_path, turned_round

    frame, T_true = _frame(real_rigs, "kitti_raw_2011_09_26", "image_02", k=20)
    pair = (_result(turned_round(T_true)), _result(T_true))
    monkeypatch.setattr(strategies, "_pick_by_edge", lambda f, r: (0, [0.9, 0.1]))  # an edge rating that is wrong
    best, why = pick_path(frame, pair, intensity=True)
    assert best == 1 and why["decided_by"] == "intensity" and why["intensity_scores"][1] > why["intensity_scores"][0]
    assert why["edge_self_scores"] == [0.9, 0.1]
    assert pick_path(frame, pair, intensity=False) == (0, {"edge_self_scores": [0.9, 0.1], "intensity_scores": None,
                                                         "decided_by": "edge"})
    assert pick_path(dataclasses.replace(frame, intensity=None), pair, intensity=True)[1]["decided_by"] == "edge"
