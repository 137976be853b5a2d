"""The record of one retrieval run: every iteration's centre, grid, candidates, scores, choice and timings.

Saved as ``.npz`` (arrays, exact) plus a JSON summary beside it (``path.with_suffix(".json")``, for people and the
app's status lines). Candidate offsets ``params`` are (rx, ry, rz rad, tx, ty, tz m) as in
``calib_app.retrieval.sampling``; heatmaps report rotation axes in degrees and translation axes in metres.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calib_app.errors import InputError
from calib_app.geometry.metrics import rre_euler_sum_deg, rre_geodesic_deg, rte_m
from calib_app.io.atomic import atomic_path, atomic_write_text
from calib_app.retrieval.schedule import AXES, Level, Schedule

FORMAT_VERSION = 1


@dataclass
class IterationRecord:
    """One iteration. T_cand (M, 4, 4), params (M, 6), scores (M,); shape: the 6 grid counts."""

    index: int
    T_center: np.ndarray
    level: Level
    T_cand: np.ndarray
    params: np.ndarray
    shape: tuple[int, ...]
    scores: np.ndarray
    chosen: int
    center_index: int
    t_project_scatter_s: float = 0.0
    t_score_s: float = 0.0
    t_total_s: float = 0.0
    hits: int = 0
    points_considered: int = 0

    @property
    def T_chosen(self) -> np.ndarray:
        return self.T_cand[self.chosen]

    @property
    def chosen_score(self) -> float:
        return float(self.scores[self.chosen])

    @property
    def center_score(self) -> float:
        return float(self.scores[self.center_index])

    def summary(self) -> dict:
        p = self.params[self.chosen]
        return {"iteration": self.index, "n_candidates": int(len(self.scores)),
                "rot_range_deg": list(self.level.rot_range_deg), "rot_step_deg": list(self.level.rot_step_deg),
                "trans_range_m": list(self.level.trans_range_m), "trans_step_m": list(self.level.trans_step_m),
                "grid_counts": list(self.shape), "chosen_index": int(self.chosen),
                "chosen_offset": {"rx_deg": float(np.degrees(p[0])), "ry_deg": float(np.degrees(p[1])),
                                  "rz_deg": float(np.degrees(p[2])), "tx_m": float(p[3]), "ty_m": float(p[4]),
                                  "tz_m": float(p[5])},
                "chosen_score": self.chosen_score, "center_score": self.center_score,
                "T_center": self.T_center.tolist(),
                "t_project_scatter_s": self.t_project_scatter_s, "t_score_s": self.t_score_s,
                "t_total_s": self.t_total_s, "hits": int(self.hits), "points_considered": int(self.points_considered)}


@dataclass
class Heatmap:
    """Scores over a 1-D or 2-D slice of a candidate grid.

    axes: axis names (from rx, ry, rz, tx, ty, tz); values: per axis, its offsets in display units (deg, m);
    units: "deg" or "m" per axis; scores: array of shape (len(values[0]), [len(values[1])]); chosen: the chosen
    candidate's position along each axis.
    """

    axes: tuple[str, ...]
    values: tuple[np.ndarray, ...]
    units: tuple[str, ...]
    scores: np.ndarray
    chosen: tuple[int, ...]


def _display(axis: int, v: np.ndarray) -> np.ndarray:
    return np.degrees(v) if axis < 3 else np.asarray(v, dtype=np.float64)


def _axis_id(axis: str | int) -> int:
    if isinstance(axis, (int, np.integer)):
        if not 0 <= int(axis) < 6:
            raise ValueError(f"axis index must be 0..5, got {axis}")
        return int(axis)
    if axis not in AXES:
        raise ValueError(f"axis must be one of {AXES}, got {axis!r}")
    return AXES.index(axis)


@dataclass
class Trace:
    """A retrieval run. T_init, T_final: (4, 4) T_cam_lidar; T_gt optional; ``guard`` records the final check that
    the result scores at least as well as T_init at the last level (``reverted`` True if T_init was kept);
    ``hypotheses`` (only for a search with several first-iteration seeds): per path its seed (a candidate index of
    iteration 0), its last-iteration score, its T_final (4, 4) and whether it won (the iterations are the winner's);
    ``consensus`` (only with a tail consensus): the reruns' ends and scores (retrieval.tail_consensus) and
    ``after_iteration``, the number of iterations whose last choice they started around: T_final (or, in a merged
    trace, the next stage's start) is their mean with the winner's end, so it need not be a chosen pose."""

    method: str
    schedule: Schedule
    T_init: np.ndarray
    T_final: np.ndarray
    iterations: list[IterationRecord] = field(default_factory=list)
    T_gt: np.ndarray | None = None
    guard: dict = field(default_factory=lambda: {"init_score": float("nan"), "final_score": float("nan"),
                                                 "reverted": False})
    t_prepare_s: float = 0.0
    hypotheses: list[dict] = field(default_factory=list)
    consensus: dict = field(default_factory=dict)

    # ------------------------------------------------------------------------------------------------- queries
    @property
    def n_iterations(self) -> int:
        return len(self.iterations)

    @property
    def centers(self) -> np.ndarray:
        """(K + 1, 4, 4): the centre of every iteration, then T_final."""
        return np.stack([it.T_center for it in self.iterations] + [self.T_final])

    @property
    def total_time_s(self) -> float:
        return float(sum(it.t_total_s for it in self.iterations))

    def errors_vs(self, T_gt: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Errors of T_init, then each iteration's choice, vs T_gt (given or stored): arrays (K + 1,) of rte_m,
        rre_geodesic_deg and rre_euler_sum_deg; index 0 is T_init, index k the result after iteration k."""
        T_gt = self.T_gt if T_gt is None else np.asarray(T_gt, dtype=np.float64)
        if T_gt is None:
            raise ValueError("no T_gt given and none stored in the trace")
        Ts = np.stack([self.T_init] + [it.T_chosen for it in self.iterations])
        return {"rte_m": rte_m(Ts, T_gt), "rre_geodesic_deg": rre_geodesic_deg(Ts, T_gt),
                "rre_euler_sum_deg": rre_euler_sum_deg(Ts, T_gt)}

    def _grid(self, iteration: int) -> tuple[IterationRecord, np.ndarray, np.ndarray]:
        if not -self.n_iterations <= iteration < self.n_iterations:
            raise ValueError(f"iteration {iteration} out of range (trace has {self.n_iterations})")
        it = self.iterations[iteration]
        return it, it.scores.reshape(it.shape), np.array(np.unravel_index(it.chosen, it.shape))

    def _axis_values(self, it: IterationRecord, axis: int) -> np.ndarray:
        grid = it.params.reshape(tuple(it.shape) + (6,))
        sl = [0] * 6
        sl[axis] = slice(None)
        return _display(axis, grid[tuple(sl) + (axis,)])

    def heatmap_slice(self, iteration: int, axes: tuple[str | int, ...]) -> Heatmap:
        """Scores along ``axes`` (1 or 2), the other axes held at the chosen candidate's values."""
        it, scores, pos = self._grid(iteration)
        ids = [_axis_id(a) for a in axes]
        index = [int(p) for p in pos]
        for a in ids:
            index[a] = slice(None)
        sub = scores[tuple(index)]
        if len(ids) == 2 and ids[0] > ids[1]:
            sub = sub.T
        return Heatmap(tuple(AXES[a] for a in ids), tuple(self._axis_values(it, a) for a in ids),
                       tuple("deg" if a < 3 else "m" for a in ids), np.asarray(sub), tuple(int(pos[a]) for a in ids))

    def _varying(self, iteration: int, preference: tuple[int, ...]) -> list[int]:
        """Axes of ``preference`` with more than one value, most values first, ties in preference order."""
        shape = self._grid(iteration)[0].shape
        return sorted((a for a in preference if shape[a] > 1), key=lambda a: (-shape[a], preference.index(a)))

    def heatmap_translation(self, iteration: int) -> Heatmap:
        """The 2-D translation grid at the chosen rotation (the two translation axes with most values; paper: tx, tz),
        any third translation axis held at its chosen value."""
        var = self._varying(iteration, (3, 5, 4))
        pick = sorted((var + [a for a in (3, 5, 4) if a not in var])[:2])
        return self.heatmap_slice(iteration, tuple(pick))

    def heatmap_rotation(self, iteration: int, axis: str | int | None = None) -> Heatmap:
        """Scores over the angles of one rotation axis (default: the one with most values; paper: ry) at the chosen
        translation (and the other rotation axes at their chosen values)."""
        if axis is None:
            var = self._varying(iteration, (1, 0, 2))
            axis = var[0] if var else 1
        return self.heatmap_slice(iteration, (axis,))

    def heatmap_pair(self, iteration: int, axis_a: str | int, axis_b: str | int) -> Heatmap:
        """(n_a, n_b) scores over two axes, maximised over all other axes (for 6-DoF grids)."""
        it, scores, pos = self._grid(iteration)
        a, b = _axis_id(axis_a), _axis_id(axis_b)
        if a == b:
            raise ValueError(f"heatmap_pair needs two different axes, got {axis_a!r} twice")
        others = tuple(x for x in range(6) if x not in (a, b))
        sub = scores.max(axis=others)  # (n_min(a,b), n_max(a,b))
        if a > b:
            sub = sub.T
        return Heatmap((AXES[a], AXES[b]), (self._axis_values(it, a), self._axis_values(it, b)),
                       tuple("deg" if x < 3 else "m" for x in (a, b)), np.asarray(sub), (int(pos[a]), int(pos[b])))

    # ----------------------------------------------------------------------------------------------------- I/O
    def hypotheses_json(self) -> list[dict]:
        """``hypotheses`` with each T_final as nested lists (for JSON)."""
        return [{**h, "T_final": np.asarray(h["T_final"]).tolist()} for h in self.hypotheses]

    def summary(self) -> dict:
        out = {"format_version": FORMAT_VERSION, "method": self.method, "schedule": self.schedule.name,
               "n_iterations": self.n_iterations, "T_init": self.T_init.tolist(), "T_final": self.T_final.tolist(),
               "T_gt": None if self.T_gt is None else self.T_gt.tolist(), "guard": dict(self.guard),
               "t_prepare_s": self.t_prepare_s, "t_total_s": self.total_time_s,
               "iterations": [it.summary() for it in self.iterations]}
        if self.hypotheses:
            out["hypotheses"] = self.hypotheses_json()
        if self.consensus:
            out["consensus"] = dict(self.consensus)
        if self.T_gt is not None:
            err = self.errors_vs()
            out["errors"] = {k: v.tolist() for k, v in err.items()}
            last = {"rte_m": float(rte_m(self.T_final, self.T_gt)),
                    "rre_geodesic_deg": float(rre_geodesic_deg(self.T_final, self.T_gt))}
            out["final_error"] = last
        return out

    def save(self, path: str | Path) -> Path:
        """Write ``path`` (.npz) and its JSON summary beside it, both atomically. Returns ``path``."""
        path = Path(path)
        K = self.n_iterations
        sizes = [len(it.scores) for it in self.iterations]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        cat = (lambda xs, shape: np.concatenate(xs) if xs else np.zeros(shape))
        arrays = {
            "format_version": np.array(FORMAT_VERSION),
            "method": np.array(self.method), "schedule_yaml": np.array(self.schedule.to_yaml()),
            "T_init": self.T_init, "T_final": self.T_final,
            "has_T_gt": np.array(self.T_gt is not None),
            "T_gt": self.T_gt if self.T_gt is not None else np.eye(4),
            "guard": np.array([self.guard.get("init_score", np.nan), self.guard.get("final_score", np.nan),
                               float(bool(self.guard.get("reverted", False)))]),
            "t_prepare_s": np.array(self.t_prepare_s),
            "offsets": offsets,
            "centers": np.stack([it.T_center for it in self.iterations]) if K else np.zeros((0, 4, 4)),
            "chosen": np.array([it.chosen for it in self.iterations], dtype=np.int64),
            "center_index": np.array([it.center_index for it in self.iterations], dtype=np.int64),
            "shapes": np.array([it.shape for it in self.iterations], dtype=np.int64).reshape(K, 6),
            "T_cand": cat([it.T_cand for it in self.iterations], (0, 4, 4)),
            "params": cat([it.params for it in self.iterations], (0, 6)),
            "scores": cat([it.scores for it in self.iterations], (0,)),
            "timings": np.array([[it.t_project_scatter_s, it.t_score_s, it.t_total_s] for it in self.iterations]
                                ).reshape(K, 3),
            "counters": np.array([[it.hits, it.points_considered] for it in self.iterations],
                                 dtype=np.int64).reshape(K, 2),
        }
        if self.hypotheses:
            arrays.update(hyp_seed=np.array([h["seed"] for h in self.hypotheses], dtype=np.int64),
                          hyp_score=np.array([h["final_score"] for h in self.hypotheses], dtype=np.float64),
                          hyp_T=np.stack([np.asarray(h["T_final"], dtype=np.float64) for h in self.hypotheses]),
                          hyp_chosen=np.array([bool(h["chosen"]) for h in self.hypotheses]))
        if self.consensus:
            c = self.consensus
            arrays.update(cons_T=np.asarray(c["ends"], dtype=np.float64).reshape(-1, 4, 4),
                          cons_scores=np.array([np.nan if x is None else x for x in c["scores"]], dtype=np.float64),
                          cons_meta=np.array([c["restarts"], c["from_level"],
                                              c.get("after_iteration", self.n_iterations)], dtype=np.int64))
            if "views" in c:  # an array of its own: traces written before it load as before
                arrays["cons_views"] = np.array(int(c["views"]), dtype=np.int64)
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        with atomic_path(path) as tmp:
            tmp.write_bytes(buf.getvalue())
        atomic_write_text(path.with_suffix(".json"), json.dumps(self.summary(), indent=1, allow_nan=True) + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path) -> "Trace":
        """Read a trace written by ``save``; InputError if the file is missing or not a trace."""
        path = Path(path)
        if not path.is_file():
            raise InputError(path, "no such trace file")
        try:
            with np.load(path, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
        except Exception as e:  # zipfile / numpy raise many types for a bad file
            raise InputError(path, f"not a trace .npz ({type(e).__name__}: {e})") from None
        missing = {"schedule_yaml", "offsets", "T_cand", "scores"} - set(d)
        if missing:
            raise InputError(path, f"not a trace .npz (missing {', '.join(sorted(missing))})")
        if int(d["format_version"]) != FORMAT_VERSION:
            raise InputError(path, f"trace format {int(d['format_version'])} is not {FORMAT_VERSION}")
        schedule = Schedule.from_yaml(str(d["schedule_yaml"]), f"{path}:schedule")
        off = d["offsets"]
        iterations = []
        for k in range(len(off) - 1):
            sl = slice(int(off[k]), int(off[k + 1]))
            t = d["timings"][k]
            iterations.append(IterationRecord(
                index=k, T_center=d["centers"][k], level=schedule.levels[k], T_cand=d["T_cand"][sl],
                params=d["params"][sl], shape=tuple(int(x) for x in d["shapes"][k]), scores=d["scores"][sl],
                chosen=int(d["chosen"][k]), center_index=int(d["center_index"][k]),
                t_project_scatter_s=float(t[0]), t_score_s=float(t[1]), t_total_s=float(t[2]),
                hits=int(d["counters"][k][0]), points_considered=int(d["counters"][k][1])))
        g = d["guard"]
        hyps = [{"seed": int(sd), "final_score": float(sc), "T_final": T, "chosen": bool(c)}
                for sd, sc, T, c in zip(d["hyp_seed"], d["hyp_score"], d["hyp_T"], d["hyp_chosen"])
                ] if "hyp_seed" in d else []
        cons = {}
        if "cons_T" in d:
            restarts, from_level, after = (int(x) for x in d["cons_meta"])
            cons = {"restarts": restarts, "from_level": from_level, "after_iteration": after,
                    "ends": d["cons_T"].tolist(),
                    "scores": [None if not np.isfinite(x) else float(x) for x in d["cons_scores"]]}
            if "cons_views" in d:
                cons["views"] = int(d["cons_views"])
        return cls(method=str(d["method"]), schedule=schedule, T_init=d["T_init"], T_final=d["T_final"],
                   iterations=iterations, T_gt=d["T_gt"] if bool(d["has_T_gt"]) else None,
                   guard={"init_score": float(g[0]), "final_score": float(g[1]), "reverted": bool(g[2])},
                   t_prepare_s=float(d["t_prepare_s"]), hypotheses=hyps, consensus=cons)
