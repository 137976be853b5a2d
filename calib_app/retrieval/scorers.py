"""Scorers: one interface for every way of rating candidate extrinsics of one frame (higher = better).

    scorer.prepare(frame) -> prepared             once per frame (features, precomputations)
    scorer.score(prepared, T_cand, level=None)    T_cand (M, 4, 4) candidate T_cam_lidar's -> scores (M,) float64

``level`` (a ``SearchLevel``, or None) tells scale-aware scorers (e.g. an edge scorer whose blur follows the search
step) which iteration is being scored. Scorers may set ``last_timings`` (a dict of seconds: project_s, scatter_s,
score_s) after each ``score`` call; the solver copies it into the trace.

The registry finds scorers by name: ``build_scorer(name, **kwargs)``. The methods register themselves when their
module is imported (``register_scorer(name, factory)``); ``build_scorer`` imports the module that provides a
built-in name on first use (``PROVIDERS``: ``learned`` and ``distance`` in ``calib_app.mafree.scorers``, ``edge`` in
``calib_app.edges.scorer``), so the engine never imports a method.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

from calib_app.retrieval.frames import Frame


@dataclass(frozen=True)
class SearchLevel:
    """What the solver tells a scorer about the iteration being scored."""

    iteration: int
    n_iterations: int
    rot_range_deg: tuple[float, float, float]
    rot_step_deg: tuple[float, float, float]
    trans_range_m: tuple[float, float, float]
    trans_step_m: tuple[float, float, float]
    T_center: np.ndarray | None = None  # (4, 4) T_cam_lidar the candidates were sampled around (None: unknown)


@runtime_checkable
class Scorer(Protocol):
    def prepare(self, frame: Frame) -> Any: ...

    def score(self, prepared: Any, T_cand: np.ndarray, level: SearchLevel | None = None) -> np.ndarray: ...


def check_candidates(T_cand: np.ndarray) -> np.ndarray:
    T_cand = np.asarray(T_cand, dtype=np.float64)
    if T_cand.ndim != 3 or T_cand.shape[1:] != (4, 4):
        raise ValueError(f"T_cand must be (M, 4, 4), got {T_cand.shape}")
    return T_cand


# ------------------------------------------------------------------------------------------------------- registry
ScorerFactory = Callable[..., Scorer]
_REGISTRY: dict[str, ScorerFactory] = {}


def register_scorer(name: str, factory: ScorerFactory, overwrite: bool = False) -> None:
    """Make ``build_scorer(name, **kwargs)`` call ``factory(**kwargs)``."""
    if not name or not name.isidentifier():
        raise ValueError(f"scorer names must be identifiers, got {name!r}")
    if name in _REGISTRY and not overwrite and _REGISTRY[name] is not factory:
        raise ValueError(f"a scorer named {name!r} is already registered")
    _REGISTRY[name] = factory


def available_scorers() -> list[str]:
    """Registered names and the built-in ones not imported yet."""
    return sorted(set(_REGISTRY) | set(PROVIDERS))


PROVIDERS = {"learned": "calib_app.mafree.scorers", "distance": "calib_app.mafree.scorers",
             "edge": "calib_app.edges.scorer"}  # built-in name -> the module that registers it


def build_scorer(method: str, **kwargs: Any) -> Scorer:
    """Build a registered scorer; a built-in name's module (``PROVIDERS``) is imported on first use."""
    if method not in _REGISTRY and method in PROVIDERS:
        importlib.import_module(PROVIDERS[method])
    if method not in _REGISTRY:
        raise ValueError(f"unknown scoring method {method!r}; available: {', '.join(available_scorers())}")
    return _REGISTRY[method](**kwargs)
