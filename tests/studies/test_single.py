"""calib_app.studies.single: the single-frame measurements on a toy rig folder, resumed, and the selection."""

from __future__ import annotations

import pytest

from calib_app.errors import InputError
from calib_app.studies.objectives import OBJECTIVES
from calib_app.studies.records import completed
from calib_app.studies.single import (
    SINGLE_SELECTIONS,
    RigSelection,
    SingleStudyConfig,
    run_single,
    select_single,
)

TOY = SingleStudyConfig(selections=(RigSelection("toy", "toyrig", ("cam",), (0, 1)),), starts=1)
EDGE = {"edge4px": OBJECTIVES["edge4px"]}


def test_each_frame_is_measured_once_and_a_rerun_resumes(toy_rigs):
    records = []
    assert run_single(toy_rigs, TOY, EDGE, set(), records.append) == 2
    assert [r["item"] for r in records] == ["toyrig/000/cam", "toyrig/001/cam"]
    for r in records:
        assert r["mode"] == "single" and r["rig"] == "toy" and r["obj"] == "edge4px"
        deg, cm = r["opt_from_ref"]
        assert deg < 0.3 and cm < 10.0  # near the truth (the toy's 360 px focal length pins translation loosely)
        (end,) = r["ends"]
        assert 0.5 < end["start"][0] < 3.5 * 2 and 0 < end["start"][1] < 20  # the seeded +-2 deg / +-10 cm start
        assert isinstance(end["above_ref"], bool) and r["evals"] > 13
    again = []
    assert run_single(toy_rigs, TOY, EDGE, completed(records), again.append) == 0
    assert again == []


def test_the_selection_keeps_the_named_rigs_and_cameras():
    config = SingleStudyConfig()
    assert [s.label for s in select_single(config, ("nusc", "kitti"), None).selections] == ["kitti", "nuscenes"]
    (nusc,) = select_single(config, None, ("CAM_BACK_LEFT",)).selections
    assert nusc.cameras == ("CAM_BACK_LEFT",)
    assert select_single(config, None, None) == config and config.selections == SINGLE_SELECTIONS
    with pytest.raises(InputError, match="select none"):
        select_single(config, ("waymo",), None)


def test_a_missing_rig_folder_or_frame_is_an_input_error(tmp_path, toy_rigs):
    with pytest.raises(InputError, match="no such rig folder"):
        run_single(tmp_path, TOY, EDGE, set(), lambda r: None)
    beyond = SingleStudyConfig(selections=(RigSelection("toy", "toyrig", ("cam",), (5,)),))
    with pytest.raises(InputError, match="has 2 frames; the study asks for frame 5"):
        run_single(toy_rigs, beyond, EDGE, set(), lambda r: None)
    other = SingleStudyConfig(selections=(RigSelection("toy", "toyrig", ("rear",), (0,)),))
    with pytest.raises(InputError, match="no camera 'rear'"):
        run_single(toy_rigs, other, EDGE, set(), lambda r: None)


def test_every_rig_and_frame_is_checked_before_the_first_measurement(toy_rigs):
    made = []
    later = (TOY.selections[0], RigSelection("gone", "no_such_rig", ("cam",), (0,)))
    with pytest.raises(InputError, match="no_such_rig: no such rig folder"):
        run_single(toy_rigs, SingleStudyConfig(selections=later), EDGE, set(), made.append)
    beyond = (TOY.selections[0], RigSelection("toy", "toyrig", ("cam",), (7,)))
    with pytest.raises(InputError, match="asks for frame 7"):
        run_single(toy_rigs, SingleStudyConfig(selections=beyond), EDGE, set(), made.append)
    assert made == []
