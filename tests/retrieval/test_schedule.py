import numpy as np
import pytest

from calib_app.errors import InputError
from calib_app.retrieval.schedule import Level, Schedule, fine_schedule, load_schedule, paper_schedule


def test_paper_schedule_shrinks_full_circle_and_10m_below_1deg_and_half_metre():
    s = paper_schedule()
    assert s.n_iterations == 9
    first, last = s.levels[0], s.levels[-1]
    assert first.counts == (1, 9, 1, 9, 1, 9) and first.n_candidates == 729
    # 9 angles 40 deg apart cover the circle; +-10 m on the ground plane (camera x, z)
    assert first.rot_step_deg[1] == pytest.approx(40.0)
    assert 9 * first.rot_step_deg[1] == pytest.approx(360.0)
    assert first.trans_range_m == (10.0, 0.0, 10.0)
    assert 2 * last.rot_range_deg[1] < 1.0 and 2 * last.trans_range_m[0] < 0.5
    for a, b in zip(s.levels, s.levels[1:]):
        # the next grid reaches at least one previous step around the chosen cell
        assert b.rot_range_deg[1] >= a.rot_step_deg[1]
        assert b.trans_range_m[0] >= a.trans_step_m[0] and b.trans_range_m[2] >= a.trans_step_m[2]
        assert b.rot_range_deg[1] < a.rot_range_deg[1] and b.trans_range_m[0] < a.trans_range_m[0]


def test_fine_schedule_is_6dof_3_values_and_covers_half_steps():
    s = fine_schedule()
    assert s.n_iterations == 9
    assert all(lv.counts == (3,) * 6 and lv.n_candidates == 729 for lv in s.levels)
    assert s.levels[0].rot_range_deg == (5.0, 5.0, 5.0) and s.levels[0].trans_range_m == (0.3, 0.3, 0.3)
    assert s.levels[-1].rot_range_deg[0] == pytest.approx(0.05)
    assert s.levels[-1].trans_range_m[0] == pytest.approx(0.005)
    for a, b in zip(s.levels, s.levels[1:]):
        assert b.rot_range_deg[0] >= 0.5 * a.rot_step_deg[0]
        assert b.trans_range_m[0] >= 0.5 * a.trans_step_m[0]


@pytest.mark.parametrize("make", [paper_schedule, fine_schedule])
def test_yaml_round_trip(make, tmp_path):
    s = make()
    assert Schedule.from_yaml(s.to_yaml()) == s
    path = s.save(tmp_path / "s.yaml")
    assert load_schedule(path) == s
    assert load_schedule(s.name) == s


def test_bad_schedules_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="no such schedule"):
        load_schedule(tmp_path / "missing.yaml")
    bad = tmp_path / "even.yaml"
    bad.write_text("name: x\nlevels:\n- rot_counts: [1, 8, 1]\n  rot_range_deg: [0, 10, 0]\n")
    with pytest.raises(InputError, match="odd"):
        load_schedule(bad)
    typo = tmp_path / "typo.yaml"
    typo.write_text("name: x\nlevels:\n- rot_count: [1, 9, 1]\n")
    with pytest.raises(InputError, match="unknown key"):
        load_schedule(typo)
    with pytest.raises(ValueError, match="range 0"):
        Level(rot_counts=(3, 1, 1))
    with pytest.raises(ValueError, match="at least one level"):
        Schedule(name="empty", levels=())


def test_axis_values_and_steps():
    lv = Level(rot_range_deg=(0.0, 20.0, 0.0), rot_counts=(1, 5, 1), trans_range_m=(1.0, 0.0, 0.0),
               trans_counts=(3, 1, 1))
    vals = lv.axis_values()
    np.testing.assert_allclose(np.degrees(vals[1]), [-20, -10, 0, 10, 20])
    np.testing.assert_allclose(vals[3], [-1, 0, 1])
    assert lv.rot_step_deg == (0.0, 10.0, 0.0) and lv.trans_step_m == (1.0, 0.0, 0.0)
