"""Two pair datasets mixed at a stated ratio: synthetic pairs and real ones, as one torch Dataset.

Slot j of the mix (0 <= j < len) is a ``second`` pair when floor((j + 1) f) > floor(j f), f = ``fraction``, else a
``first`` pair; each side's slots take its pairs in order, wrapping round. ``len`` is the smallest count that shows
every pair of both sides at least once, so any permutation of the slots (the trainer's epoch sampler) draws the
second side with probability f per item and a whole pass sees everything.
"""

from __future__ import annotations

import math

import torch


def mix_length(n_first: int, n_second: int, fraction: float) -> int:
    """Slots needed for every pair of both sides to appear at least once at ``fraction`` second-side slots."""
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"fraction must be in (0, 1), got {fraction}")
    if n_first <= 0 or n_second <= 0:
        raise ValueError("both datasets must be non-empty")
    return max(math.ceil(n_first / (1.0 - fraction)), math.ceil(n_second / fraction))


def second_slots_before(j: int, fraction: float) -> int:
    """How many of the slots 0..j-1 are second-side slots (floor(j f))."""
    return math.floor(j * fraction + 1e-9)


class MixedPairs(torch.utils.data.Dataset):
    """``first`` and ``second`` (e.g. synthetic and real PairDatasets) mixed, ``fraction`` of the slots second.

    Items are the sides' own items with ``source`` added ("first" / "second" replaced by the given names)."""

    def __init__(self, first, second, fraction: float, names: tuple[str, str] = ("synthetic", "real")):
        self.first, self.second, self.fraction, self.names = first, second, float(fraction), names
        self.n = mix_length(len(first), len(second), self.fraction)

    def __len__(self) -> int:
        return self.n

    def locate(self, j: int) -> tuple[int, int]:
        """Slot j -> (side 0 or 1, index into that side)."""
        if not 0 <= j < self.n:
            raise IndexError(j)
        before = second_slots_before(j, self.fraction)
        if second_slots_before(j + 1, self.fraction) > before:
            return 1, before % len(self.second)
        return 0, (j - before) % len(self.first)

    def __getitem__(self, j: int) -> dict:
        side, i = self.locate(j)
        item = (self.first, self.second)[side][i]
        item["source"] = self.names[side]
        return item
