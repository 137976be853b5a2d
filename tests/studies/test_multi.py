"""calib_app.studies.multi: the mean over frames on a toy rig folder whose second scan was taken before the image
(with the motion, the optimum is near the static extrinsic), the no-motion item, the positions and the
selection."""

from __future__ import annotations

import pytest

from calib_app.errors import InputError
from calib_app.studies.multi import (
    MULTI_LEVELS,
    MULTI_SETS,
    FrameSet,
    MultiStudyConfig,
    run_multi,
    select_multi,
    set_positions,
)
from calib_app.studies.objectives import OBJECTIVES

TOY = MultiStudyConfig(sets=(FrameSet("toy", "toyrig", "cam"),), frames=10, levels=MULTI_LEVELS[2:])


def test_the_frame_mean_with_the_motion_has_its_optimum_at_the_static_extrinsic(toy_rigs):
    records = []
    assert run_multi(toy_rigs, TOY, {"edge4px": OBJECTIVES["edge4px"]}, set(), records.append) == 1
    (r,) = records
    assert r["mode"] == "multi" and r["item"] == "toy/cam/N2" and r["obj"] == "edge4px"
    assert r["opt_from_ref"][0] < 0.3 and r["opt_from_ref"][1] < 6.0  # the toy pins translation loosely
    assert len(r["axes"]) == 6
    assert run_multi(toy_rigs, TOY, {"edge4px": OBJECTIVES["edge4px"]}, {("toy/cam/N2", "edge4px")},
                     records.append) == 0


def test_without_the_motion_the_item_says_so(toy_rigs):
    records = []
    config = MultiStudyConfig(sets=TOY.sets, frames=10, levels=MULTI_LEVELS[-1:], motion=False)
    run_multi(toy_rigs, config, {"edge4px": OBJECTIVES["edge4px"]}, set(), records.append)
    assert [r["item"] for r in records] == ["toy/cam/N2/no-motion"]


def test_positions_spread_over_the_frames_or_are_fixed():
    assert set_positions(MULTI_SETS[0], 30, 10) == (0, 3, 6, 10, 13, 16, 19, 23, 26, 29)
    assert set_positions(MULTI_SETS[0], 3, 10) == (0, 1, 2)
    assert set_positions(MULTI_SETS[-1], 4, 10) == (1, 2)  # OpenCalib's two frames of one calibration


def test_the_selection_keeps_the_named_rigs_and_cameras():
    config = MultiStudyConfig()
    assert [s.camera for s in select_multi(config, ("nuscenes",), None).sets] == ["CAM_FRONT", "CAM_BACK_LEFT"]
    assert [s.label for s in select_multi(config, ("ocalib", "tri"), None).sets] == ["tri", "ocalib"]
    assert [s.camera for s in select_multi(config, ("nusc",), ("CAM_BACK_LEFT",)).sets] == ["CAM_BACK_LEFT"]
    with pytest.raises(InputError, match="select none"):
        select_multi(config, ("kitti",), ("CAM_FRONT",))
