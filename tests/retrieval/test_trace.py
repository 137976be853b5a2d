import json

import numpy as np
import pytest

from calib_app.errors import InputError
from calib_app.geometry.se3 import T_from_xyz_rpy, apply, make_T, rot_y
from calib_app.retrieval.schedule import Schedule, fine_schedule, paper_schedule
from calib_app.retrieval.solver import retrieve
from calib_app.retrieval.trace import Trace

T_GT = T_from_xyz_rpy([0.0, -0.1, -0.3], [-1.57, 0.0, -1.57])
PTS = np.random.default_rng(1).uniform(-20, 20, (100, 3))


class Toy:
    name = "toy"
    last_timings = {"project_s": 0.01, "scatter_s": 0.02, "score_s": 0.03, "hits": 5, "points_considered": 7}

    def prepare(self, frame):
        return apply(T_GT, PTS)

    def score(self, prepared, T_cand, level=None):
        return -np.linalg.norm(apply(T_cand, PTS) - prepared[None], axis=-1).mean(axis=1)


@pytest.fixture(scope="module")
def paper_trace():
    T_init = np.linalg.inv(make_T(rot_y(np.radians(100.0)), [4.0, 0.0, -3.0])) @ T_GT
    s = Toy()
    return retrieve(s, None, T_init, paper_schedule(), prepared=s.prepare(None), T_gt=T_GT)


def test_contents(paper_trace):
    tr = paper_trace
    assert tr.n_iterations == 9 and tr.method == "toy" and tr.schedule.name == "paper"
    for k, it in enumerate(tr.iterations):
        assert it.T_cand.shape == (729, 4, 4) and it.params.shape == (729, 6) and it.scores.shape == (729,)
        assert it.chosen == int(np.argmax(it.scores))
        np.testing.assert_array_equal(it.T_cand[it.center_index], it.T_center)
        if k:
            np.testing.assert_array_equal(it.T_center, tr.iterations[k - 1].T_chosen)
        assert it.t_project_scatter_s == pytest.approx(0.03) and it.t_score_s == pytest.approx(0.03)
        assert it.hits == 5
    np.testing.assert_array_equal(tr.T_final, tr.iterations[-1].T_chosen)
    assert tr.centers.shape == (10, 4, 4)
    err = tr.errors_vs()
    assert err["rte_m"].shape == (10,) and err["rre_geodesic_deg"][0] > 90 and err["rre_geodesic_deg"][-1] < 0.5


def test_save_load_round_trip(paper_trace, tmp_path):
    path = paper_trace.save(tmp_path / "run" / "trace.npz")
    back = Trace.load(path)
    assert back.method == "toy" and back.schedule == paper_trace.schedule and back.n_iterations == 9
    np.testing.assert_array_equal(back.T_final, paper_trace.T_final)
    np.testing.assert_array_equal(back.T_gt, T_GT)
    for a, b in zip(back.iterations, paper_trace.iterations):
        np.testing.assert_array_equal(a.T_cand, b.T_cand)
        np.testing.assert_array_equal(a.scores, b.scores)
        np.testing.assert_array_equal(a.params, b.params)
        assert (a.chosen, a.center_index, a.shape, a.t_total_s) == (b.chosen, b.center_index, b.shape, b.t_total_s)
    assert back.guard == paper_trace.guard
    summary = json.loads(path.with_suffix(".json").read_text())
    assert summary["method"] == "toy" and summary["n_iterations"] == 9
    assert summary["iterations"][0]["n_candidates"] == 729
    assert summary["iterations"][0]["rot_step_deg"][1] == pytest.approx(40.0)
    assert summary["final_error"]["rre_geodesic_deg"] < 0.5
    assert not list(path.parent.glob(".*"))  # no temp files left behind


def test_load_errors(tmp_path):
    with pytest.raises(InputError, match="no such trace"):
        Trace.load(tmp_path / "none.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not a trace"):
        Trace.load(bad)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(InputError, match="missing"):
        Trace.load(other)


def test_heatmaps_paper(paper_trace):
    it = paper_trace.iterations[2]
    ht = paper_trace.heatmap_translation(2)
    assert ht.axes == ("tx", "tz") and ht.scores.shape == (9, 9) and ht.units == ("m", "m")
    grid = it.scores.reshape(it.shape)
    pos = np.unravel_index(it.chosen, it.shape)
    np.testing.assert_array_equal(ht.scores, grid[0, pos[1], 0, :, 0, :])
    assert ht.scores[ht.chosen] == it.chosen_score
    np.testing.assert_allclose(ht.values[0], np.linspace(-1, 1, 9) * it.level.trans_range_m[0])
    hr = paper_trace.heatmap_rotation(2)
    assert hr.axes == ("ry",) and hr.units == ("deg",) and hr.scores.shape == (9,)
    np.testing.assert_allclose(hr.values[0], np.linspace(-1, 1, 9) * it.level.rot_range_deg[1])
    assert hr.scores[hr.chosen[0]] == it.chosen_score


def test_heatmap_pair_maximises_over_other_axes():
    s = Toy()
    T_init = T_from_xyz_rpy([0.1, 0.0, -0.1], np.radians([2, -2, 1])) @ T_GT
    tr = retrieve(s, None, T_init, Schedule(name="f2", levels=fine_schedule().levels[:2]), prepared=s.prepare(None))
    it = tr.iterations[1]
    hp = tr.heatmap_pair(1, "rz", "tx")
    grid = it.scores.reshape(it.shape)
    assert hp.scores.shape == (3, 3)
    np.testing.assert_array_equal(hp.scores, grid.max(axis=(0, 1, 4, 5)))
    np.testing.assert_array_equal(tr.heatmap_pair(1, "tx", "rz").scores, hp.scores.T)
    assert hp.scores.max() == it.chosen_score
    with pytest.raises(ValueError, match="axis"):
        tr.heatmap_pair(1, "yaw", "tx")
    with pytest.raises(ValueError, match="out of range"):
        tr.heatmap_rotation(5)
