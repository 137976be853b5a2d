"""Search schedules: for each retrieval iteration, the candidate grid's ranges and counts.

A ``Level`` describes one iteration's grid around the current centre (see ``calib_app.retrieval.sampling`` for how a
grid offset is applied). Ranges are HALF-widths: an axis with range r and count n takes the n values
``linspace(-r, r, n)``, so its step is ``2 r / (n - 1)``; counts must be odd so that the offset 0 (the current centre)
is always a candidate, which makes the retrieval monotone in score. Rotation axes are the camera's x, y, z
(OpenCV: right, down, forward); "yaw" in the paper's sense (about the vertical axis) is the camera **y** axis.

Two built-in schedules (``load_schedule("paper")`` / ``load_schedule("fine")``), both YAML-configurable:

``paper``  the seed's global search: 9 iterations, 9 angles about camera y times a 9 x 9 grid in camera x and z
           (the ground plane) = 729 candidates. Iteration 1 spans +-160 deg in 40 deg steps (the full circle) and
           +-10 m in 2.5 m steps; ranges shrink geometrically to +-0.4 deg (0.1 deg steps, span 0.8 deg < 1 deg) and
           +-0.2 m (0.05 m steps, span 0.4 m < 0.5 m). Each range stays >= ~1.9 previous steps, so the neighbourhood
           of the chosen cell (its true optimum lies within half a step) is always covered.
``fine``   6-DoF refinement around an initial extrinsic: 3 values per axis (3^6 = 729 candidates), +-5 deg -> +-0.05 deg
           and +-0.3 m -> +-5 mm over 9 iterations (shrink factors 0.56 and 0.60 per iteration; a 3-value grid needs
           >= 0.5 to cover the half-step neighbourhood of the chosen cell).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from calib_app.config import Config
from calib_app.errors import InputError

AXES = ("rx", "ry", "rz", "tx", "ty", "tz")


@dataclasses.dataclass(frozen=True)
class Level(Config):
    """One iteration's candidate grid: half-ranges and odd counts per axis (rotation about camera x, y, z; translation
    along camera x, y, z)."""

    rot_range_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rot_counts: tuple[int, int, int] = (1, 1, 1)
    trans_range_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    trans_counts: tuple[int, int, int] = (1, 1, 1)

    def __post_init__(self) -> None:
        for name in ("rot_range_deg", "rot_counts", "trans_range_m", "trans_counts"):
            v = getattr(self, name)
            if not isinstance(v, tuple) or len(v) != 3:
                raise ValueError(f"{name} must be 3 values (camera x, y, z), got {v!r}")
        for name, ranges, counts in (("rot", self.rot_range_deg, self.rot_counts),
                                     ("trans", self.trans_range_m, self.trans_counts)):
            for axis, r, n in zip("xyz", ranges, counts):
                if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1 or n % 2 == 0:
                    raise ValueError(f"{name}_counts[{axis}] must be an odd integer >= 1 (the centre is a "
                                     f"candidate), got {n!r}")
                if not np.isfinite(r) or r < 0:
                    raise ValueError(f"{name} range [{axis}] must be finite and >= 0, got {r!r}")
                if n > 1 and r == 0:
                    raise ValueError(f"{name} axis {axis} has {n} values but range 0")
        if any(r >= 180.0 for r, n in zip(self.rot_range_deg, self.rot_counts) if n > 1):
            raise ValueError(f"rotation half-ranges must be < 180 deg (use e.g. +-160 deg with 9 values for the full "
                             f"circle), got {self.rot_range_deg}")

    @property
    def counts(self) -> tuple[int, ...]:
        """Counts of the 6 axes (rx, ry, rz, tx, ty, tz)."""
        return tuple(int(n) for n in self.rot_counts + self.trans_counts)

    @property
    def n_candidates(self) -> int:
        return int(np.prod(self.counts))

    @property
    def rot_step_deg(self) -> tuple[float, float, float]:
        """Grid step per rotation axis in degrees (0 for a fixed axis)."""
        return tuple(2.0 * r / (n - 1) if n > 1 else 0.0 for r, n in zip(self.rot_range_deg, self.rot_counts))

    @property
    def trans_step_m(self) -> tuple[float, float, float]:
        """Grid step per translation axis in metres (0 for a fixed axis)."""
        return tuple(2.0 * r / (n - 1) if n > 1 else 0.0 for r, n in zip(self.trans_range_m, self.trans_counts))

    def axis_values(self) -> list[np.ndarray]:
        """The 6 per-axis offset lists (rx, ry, rz in radians; tx, ty, tz in metres), each (n_axis,) float64."""
        ranges = [np.radians(r) for r in self.rot_range_deg] + list(self.trans_range_m)
        return [np.linspace(-r, r, n) if n > 1 else np.zeros(1) for r, n in zip(ranges, self.counts)]


@dataclasses.dataclass(frozen=True)
class Schedule(Config):
    """A named list of levels, one per retrieval iteration."""

    name: str = "custom"
    levels: tuple[Level, ...] = ()

    def __post_init__(self) -> None:
        if not self.levels:
            raise ValueError("a schedule needs at least one level")
        if not all(isinstance(lv, Level) for lv in self.levels):
            raise ValueError("levels must be Level configs")

    @property
    def n_iterations(self) -> int:
        return len(self.levels)

    @classmethod
    def geometric(cls, name: str, n_iterations: int,
                  rot_start_deg: tuple[float, float, float], rot_end_deg: tuple[float, float, float],
                  rot_counts: tuple[int, int, int],
                  trans_start_m: tuple[float, float, float], trans_end_m: tuple[float, float, float],
                  trans_counts: tuple[int, int, int]) -> "Schedule":
        """Ranges shrinking geometrically from start to end (half-widths) over ``n_iterations`` levels."""
        if n_iterations < 1:
            raise ValueError(f"n_iterations must be >= 1, got {n_iterations}")
        u = np.linspace(0.0, 1.0, n_iterations) if n_iterations > 1 else np.zeros(1)

        def interp(a: tuple, b: tuple, k: int) -> tuple[float, float, float]:
            return tuple(float(x0 * (x1 / x0) ** u[k]) if x0 > 0 else 0.0 for x0, x1 in zip(a, b))

        levels = tuple(Level(rot_range_deg=interp(rot_start_deg, rot_end_deg, k), rot_counts=tuple(rot_counts),
                             trans_range_m=interp(trans_start_m, trans_end_m, k), trans_counts=tuple(trans_counts))
                       for k in range(n_iterations))
        return cls(name=name, levels=levels)


def paper_schedule() -> Schedule:
    """The seed's global schedule: 9 yaw angles (camera y) x 9 x 9 ground positions (camera x, z), 9 iterations."""
    return Schedule.geometric("paper", 9, (0.0, 160.0, 0.0), (0.0, 0.4, 0.0), (1, 9, 1),
                              (10.0, 0.0, 10.0), (0.2, 0.0, 0.2), (9, 1, 9))


def fine_schedule() -> Schedule:
    """6-DoF refinement: 3 values per axis (729 candidates), +-5 deg -> +-0.05 deg, +-0.3 m -> +-5 mm, 9 iterations."""
    return Schedule.geometric("fine", 9, (5.0, 5.0, 5.0), (0.05, 0.05, 0.05), (3, 3, 3),
                              (0.3, 0.3, 0.3), (0.005, 0.005, 0.005), (3, 3, 3))


BUILTIN_SCHEDULES = {"paper": paper_schedule, "fine": fine_schedule}


def load_schedule(name_or_path: str | Path | Schedule) -> Schedule:
    """A built-in schedule by name (``paper``, ``fine``) or a schedule YAML file; raises InputError otherwise."""
    if isinstance(name_or_path, Schedule):
        return name_or_path
    key = str(name_or_path)
    if key in BUILTIN_SCHEDULES:
        return BUILTIN_SCHEDULES[key]()
    path = Path(key)
    if not path.is_file():
        raise InputError(path, f"no such schedule file (built-in schedules: {', '.join(BUILTIN_SCHEDULES)})")
    return Schedule.load(path)
