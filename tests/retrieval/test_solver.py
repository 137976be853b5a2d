import numpy as np
import pytest

from calib_app.geometry.metrics import rre_geodesic_deg, rte_m
from calib_app.geometry.se3 import T_from_xyz_rpy, apply, make_T, rot_y
from calib_app.retrieval.schedule import Level, Schedule, fine_schedule, paper_schedule
from calib_app.retrieval.solver import retrieve

T_GT = T_from_xyz_rpy([0.05, -0.08, -0.27], [-1.58, 0.01, -1.57])
PTS = np.random.default_rng(0).uniform([-30, -30, -2], [30, 30, 3], (200, 3))


class ToyScorer:
    """Minus the mean distance between the cloud mapped by the candidate and by the true extrinsic."""

    name = "toy"

    def __init__(self, T_gt):
        self.T_gt, self.calls, self.levels = T_gt, 0, []

    def prepare(self, frame):
        return apply(self.T_gt, PTS)

    def score(self, prepared, T_cand, level=None):
        self.calls += 1
        self.levels.append(level)
        return -np.linalg.norm(apply(T_cand, PTS) - prepared[None], axis=-1).mean(axis=1)


def test_fine_schedule_recovers_a_3deg_20cm_perturbation():
    T_init = T_from_xyz_rpy([0.2, -0.2, 0.2], np.radians([3.0, -3.0, 3.0])) @ T_GT
    scorer = ToyScorer(T_GT)
    done = []
    trace = retrieve(scorer, None, T_init, "fine", prepared=scorer.prepare(None), T_gt=T_GT,
                     progress=lambda k, n: done.append((k, n)))
    assert done == [(k, 9) for k in range(1, 10)]
    assert rre_geodesic_deg(trace.T_final, T_GT) < 0.05 and rte_m(trace.T_final, T_GT) < 0.005
    err = trace.errors_vs()
    assert err["rte_m"][0] > 0.3 and err["rte_m"][-1] < 0.005
    assert scorer.levels[0].iteration == 0 and scorer.levels[-1].iteration == 8
    assert scorer.levels[0].rot_step_deg == (5.0, 5.0, 5.0)


@pytest.mark.parametrize("yaw_deg,tx,tz", [(137.0, 6.3, -7.1), (-172.0, -9.0, 4.0), (12.0, 1.0, 9.5)])
def test_paper_schedule_recovers_large_yaw_and_ground_translation(yaw_deg, tx, tz):
    # the seed's protocol: the cloud is turned about camera y and shifted on the ground in camera coordinates
    T_rand = make_T(rot_y(np.radians(yaw_deg)), [tx, 0.0, tz])
    T_init = np.linalg.inv(T_rand) @ T_GT
    scorer = ToyScorer(T_GT)
    trace = retrieve(scorer, None, T_init, paper_schedule(), prepared=scorer.prepare(None))
    assert rre_geodesic_deg(trace.T_final, T_GT) < 0.5 and rte_m(trace.T_final, T_GT) < 0.25


def test_monotone_in_score_and_never_worse_than_the_start():
    rng = np.random.default_rng(3)

    class Noise:
        def prepare(self, frame):
            return None

        def score(self, prepared, T_cand, level=None):
            return rng.normal(size=len(T_cand))

    trace = retrieve(Noise(), None, T_GT, Schedule(name="s", levels=fine_schedule().levels[:3]), prepared=0)
    for it in trace.iterations:
        assert it.chosen_score >= it.center_score
    # the scores are noise: the final check compares T_final with T_init and keeps the better
    g = trace.guard
    assert (g["reverted"] and np.array_equal(trace.T_final, T_GT)) or g["final_score"] >= g["init_score"]


def test_ties_keep_the_centre_and_scale_aware_guard_reverts():
    class Flat:
        def prepare(self, frame):
            return None

        def score(self, prepared, T_cand, level=None):
            return np.zeros(len(T_cand))

    trace = retrieve(Flat(), None, T_GT, "fine", prepared=0)
    assert all(it.chosen == it.center_index for it in trace.iterations)
    np.testing.assert_array_equal(trace.T_final, T_GT)

    class PrefersStartAtFineScale(ToyScorer):
        """Pulls towards T_GT at coarse levels, but the last level rates T_init best."""

        def __init__(self, T_start):
            super().__init__(T_GT)
            self.T_start = T_start

        def score(self, prepared, T_cand, level=None):
            if level is not None and level.iteration == level.n_iterations - 1:
                return -np.abs(T_cand - self.T_start).sum(axis=(1, 2))
            return super().score(prepared, T_cand, level)

    T_init = T_from_xyz_rpy([0.1, 0, 0], [0, 0.02, 0]) @ T_GT
    s = PrefersStartAtFineScale(T_init)
    trace = retrieve(s, None, T_init, "fine", prepared=s.prepare(None))
    assert trace.guard["reverted"] and np.array_equal(trace.T_final, T_init)


def test_bad_inputs():
    s = ToyScorer(T_GT)
    with pytest.raises(ValueError, match="rigid"):
        retrieve(s, None, np.ones((4, 4)), "fine", prepared=1)
    with pytest.raises(ValueError, match="n_iterations"):
        retrieve(s, None, T_GT, "fine", prepared=1, n_iterations=10)

    class WrongShape:
        def prepare(self, frame):
            return None

        def score(self, prepared, T_cand, level=None):
            return np.zeros(3)

    with pytest.raises(ValueError, match="returned shape"):
        retrieve(WrongShape(), None, T_GT, Schedule(name="one", levels=(Level(),)), prepared=0)


class TwoBasins:
    """A broad bump around the truth turned 180 deg about camera y (the street seen the other way), and a narrow,
    higher peak at the truth that the first level's 40 deg / 2.5 m grid only grazes."""

    name = "two_basins"

    def __init__(self, T_gt):
        self.T_gt = T_gt
        self.T_flip = make_T(rot_y(np.pi), [0.0, 0.0, 0.0]) @ T_gt

    def prepare(self, frame):
        return {}

    def score(self, prepared, T_cand, level=None):
        def ang(T):  # geodesic angle (deg) of every candidate's rotation to T's
            cos = (np.einsum("kab,ab->k", T_cand[:, :3, :3], T[:3, :3]) - 1.0) / 2.0
            return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))

        dt = np.linalg.norm(T_cand[:, :3, 3] - self.T_gt[:3, 3], axis=1)
        return np.exp(-(ang(self.T_flip) / 40.0) ** 2) + 2.0 * np.exp(-(ang(self.T_gt) / 12.0) ** 2 - (dt / 2.0) ** 2)


def test_several_hypotheses_escape_the_wrong_heading(tmp_path):
    from calib_app.retrieval.solver import distinct_seeds
    from calib_app.retrieval.trace import Trace

    T_gt = make_T(rot_y(np.radians(20.0)), [1.2, 0.0, 1.3])  # between the first level's grid points
    scorer = TwoBasins(T_gt)
    one = retrieve(scorer, None, np.eye(4), paper_schedule(), prepared={}, T_gt=T_gt)
    assert rre_geodesic_deg(one.T_final, T_gt) > 150  # the seed's single path ends in the wrong basin
    assert one.hypotheses == []
    done = []
    three = retrieve(scorer, None, np.eye(4), paper_schedule(), prepared={}, T_gt=T_gt, hypotheses=3,
                     progress=lambda k, n: done.append((k, n)))
    assert rre_geodesic_deg(three.T_final, T_gt) < 0.5 and rte_m(three.T_final, T_gt) < 0.1
    assert done[-1] == (9 + 2 * 8, 9 + 2 * 8) and len(three.iterations) == 9
    # the first iteration is shared; its recorded choice is the winning path's seed, the rest is that path
    first = three.iterations[0]
    np.testing.assert_array_equal(first.T_cand, one.iterations[0].T_cand)
    assert first.chosen != one.iterations[0].chosen
    np.testing.assert_allclose(three.iterations[1].T_center, first.T_cand[first.chosen])
    hyp = three.hypotheses
    assert len(hyp) == 3 and sum(h["chosen"] for h in hyp) == 1
    win = next(h for h in hyp if h["chosen"])
    assert win["seed"] == first.chosen and win["final_score"] == max(h["final_score"] for h in hyp)
    assert hyp[0]["seed"] == one.iterations[0].chosen  # the single path's choice is always followed too
    # seeds lie outside each other's next rotation range (75.7 deg), so they are distinct headings
    seeds = distinct_seeds(one.iterations[0], paper_schedule().levels[1], 3)
    assert seeds == [h["seed"] for h in hyp]
    for a in seeds:
        for b in seeds:
            if a != b:
                assert rre_geodesic_deg(first.T_cand[a], first.T_cand[b]) > 75.7
    # the trace keeps them through save / load and in its JSON summary
    path = three.save(tmp_path / "t.npz")
    back = Trace.load(path)
    assert [(h["seed"], h["chosen"]) for h in back.hypotheses] == [(h["seed"], h["chosen"]) for h in hyp]
    np.testing.assert_allclose(back.hypotheses[1]["T_final"], hyp[1]["T_final"])
    assert len(three.summary()["hypotheses"]) == 3
    with pytest.raises(ValueError, match="hypotheses must be >= 1"):
        retrieve(scorer, None, np.eye(4), paper_schedule(), prepared={}, hypotheses=0)
