"""Pair each image with the scan nearest in time and pick N frames spread over the recording.

A camera and a spinning LiDAR are never triggered together; while the rig moves, every 10 ms between them is
centimetres. So: each image is paired with the nearest scan by header stamp, within ``tolerance_s`` (default 50 ms);
frames are skipped while the rig turns faster than ``max_turn_deg_s`` (from /tf odometry when the recording has
it); the recording is cut into N equal time slots and each slot takes its pair nearest the slot's middle whose image
is neither dark (mean grey below ``min_brightness``) nor blurred (variance of the Laplacian below ``blur_ratio`` times
the median of the slots' first candidates). A slot's first candidate is decoded to judge it, the next ones (up to
``per_slot``) only while the slot has no frame, so a long recording costs about N image decodes. ``pick_table``
prints what was picked and why the rest was skipped.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

from calib_app.errors import InputError


@dataclass(frozen=True)
class PickConfig:
    """frames: how many to pick; tolerance_s: largest |image - scan| time; max_turn_deg_s: skip faster turns;
    min_brightness: mean grey 0..255 below which an image is dark; blur_ratio: sharpness below this fraction of the
    median is blurred; per_slot: images judged per time slot."""

    frames: int = 10
    tolerance_s: float = 0.05
    max_turn_deg_s: float = 30.0
    min_brightness: float = 20.0
    blur_ratio: float = 0.35
    per_slot: int = 3

    def __post_init__(self) -> None:
        if self.frames < 1:
            raise ValueError(f"frames must be >= 1, got {self.frames}")
        if not self.tolerance_s > 0:
            raise ValueError(f"the pairing tolerance must be > 0 s, got {self.tolerance_s}")
        if self.per_slot < 1:
            raise ValueError(f"per_slot must be >= 1, got {self.per_slot}")


@dataclass(frozen=True)
class Pair:
    """Image ``image`` (index in the recording's image list) with scan ``scan``; their stamps in seconds."""

    image: int
    scan: int
    image_s: float
    scan_s: float

    @property
    def dt_s(self) -> float:
        return self.image_s - self.scan_s


def pair_images(where: str, image_s: np.ndarray, scan_s: np.ndarray, cfg: PickConfig,
                turn_rate: Callable[[float], float | None] | None = None) -> tuple[list[Pair], dict[int, str]]:
    """Pairs (image, nearest scan) within the tolerance, and {image index: why it was skipped}.

    image_s: (M,), scan_s: (S,) header stamps in seconds. InputError when no image has a scan within the tolerance.
    """
    image_s, scan_s = np.asarray(image_s, dtype=np.float64), np.asarray(scan_s, dtype=np.float64)
    if image_s.size == 0 or scan_s.size == 0:
        raise InputError(where, f"the recording holds {image_s.size} images and {scan_s.size} scans: nothing to pair")
    order = np.argsort(scan_s, kind="stable")
    sorted_s = scan_s[order]
    j = np.clip(np.searchsorted(sorted_s, image_s), 1, max(len(sorted_s) - 1, 1))
    lo = np.clip(j - 1, 0, len(sorted_s) - 1)
    hi = np.clip(j, 0, len(sorted_s) - 1)
    near = np.where(np.abs(image_s - sorted_s[lo]) <= np.abs(image_s - sorted_s[hi]), lo, hi)
    dt = image_s - sorted_s[near]
    pairs, skipped = [], {}
    for i in range(image_s.size):
        if abs(dt[i]) > cfg.tolerance_s:
            skipped[i] = f"no scan within {cfg.tolerance_s * 1e3:g} ms"
            continue
        rate = None if turn_rate is None else turn_rate(float(image_s[i]))
        if rate is not None and rate > cfg.max_turn_deg_s:
            skipped[i] = f"turning {rate:.0f} deg/s"
            continue
        pairs.append(Pair(i, int(order[near[i]]), float(image_s[i]), float(sorted_s[near[i]])))
    if not pairs and all(r.startswith("no scan") for r in skipped.values()):
        raise InputError(where, f"no image within {cfg.tolerance_s * 1e3:g} ms of any scan (closest: "
                                f"{np.abs(dt).min() * 1e3:.1f} ms); raise the tolerance if the clocks are offset")
    if not pairs:
        raise InputError(where, f"every image was skipped ({', '.join(sorted(set(skipped.values())))})")
    return pairs, skipped


def candidate_slots(pairs: list[Pair], n: int, per_slot: int) -> list[list[Pair]]:
    """N time slots over the pairs' span, each with up to ``per_slot`` pairs nearest its middle (one scan once)."""
    if len(pairs) <= n:
        return [[p] for p in pairs]
    t0 = min(p.image_s for p in pairs)
    t = np.array([p.image_s - t0 for p in pairs])  # relative: epoch stamps leave no room for a small epsilon
    span = max(float(t.max()), 1e-12)
    slot_of = np.minimum((t / span * n).astype(int), n - 1)  # the last pair belongs to the last slot
    slots = []
    for k in range(n):
        middle = (k + 0.5) * span / n
        inside = sorted((i for i in range(len(pairs)) if slot_of[i] == k), key=lambda i: abs(t[i] - middle))
        seen, slot = set(), []
        for i in inside:
            if pairs[i].scan not in seen:
                seen.add(pairs[i].scan)
                slot.append(pairs[i])
            if len(slot) == per_slot:
                break
        if slot:
            slots.append(slot)
    return slots


def image_quality(rgb: np.ndarray) -> tuple[float, float]:
    """(mean grey 0..255, sharpness = variance of the Laplacian) of an (H, W, 3) uint8 image, at most 640 wide."""
    grey = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    if grey.shape[1] > 640:
        s = 640 / grey.shape[1]
        grey = cv2.resize(grey, (640, max(1, round(grey.shape[0] * s))), interpolation=cv2.INTER_AREA)
    return float(grey.mean()), float(cv2.Laplacian(grey, cv2.CV_64F).var())


def choose(slots: list[list[Pair]], quality_of: Callable[[int], tuple[float, float]],
           cfg: PickConfig) -> tuple[list[Pair], dict[int, str]]:
    """Per slot the first pair whose image is neither dark nor blurred (and whose scan is not taken yet);
    {image index: reason} for the images judged and dropped.

    quality_of(i): ``image_quality`` of image i. It is asked for each slot's first pair (their median sharpness is
    the blur reference), then for further pairs of a slot only while the slot has no frame."""
    cache: dict[int, tuple[float, float]] = {}

    def q(i: int) -> tuple[float, float]:
        if i not in cache:
            cache[i] = quality_of(i)
        return cache[i]

    median = float(np.median([q(slot[0].image)[1] for slot in slots])) if slots else 0.0
    picked, reasons, used = [], {}, set()
    for slot in slots:
        for p in slot:
            if p.scan in used:
                reasons[p.image] = "its scan is paired with an image already picked"
                continue
            bright, sharp = q(p.image)
            if bright < cfg.min_brightness:
                reasons[p.image] = f"dark (mean grey {bright:.0f})"
            elif median > 0 and sharp < cfg.blur_ratio * median:
                reasons[p.image] = f"blurred (sharpness {sharp / median:.2f} of the median)"
            else:
                picked.append(p)
                used.add(p.scan)
                break
    return sorted(picked, key=lambda p: p.image_s), reasons


def pick_table(picked: list[Pair], judged: dict[int, str], skipped: dict[int, str], n_images: int,
               t0: float) -> str:
    """The printed report: one row per picked or judged image, then a count per reason for the rest."""
    rows = [f"{'frame':>5}  {'image t [s]':>11}  {'scan dt [ms]':>12}  status"]
    by_image = {p.image: (f"{k:03d}", p) for k, p in enumerate(picked)}
    for i in sorted(set(by_image) | set(judged)):
        if i in by_image:
            name, p = by_image[i]
            rows.append(f"{name:>5}  {p.image_s - t0:11.3f}  {p.dt_s * 1e3:12.1f}  picked")
        else:
            rows.append(f"{'-':>5}  {'':>11}  {'':>12}  image {i}: skipped, {judged[i]}")
    counts = Counter(skipped.values())
    rest = n_images - len(picked) - len(judged) - sum(counts.values())
    for reason, c in sorted(counts.items()):
        rows.append(f"skipped {c} image(s): {reason}")
    if rest > 0:
        rows.append(f"not needed: {rest} other paired image(s)")
    rows.append(f"picked {len(picked)} of {n_images} images")
    return "\n".join(rows)


def pick(where: str, image_s: np.ndarray, scan_s: np.ndarray, cfg: PickConfig,
         image_quality_of: Callable[[int], tuple[float, float]],
         turn_rate: Callable[[float], float | None] | None = None) -> tuple[list[Pair], str]:
    """Pair, slot, judge and choose: (picked pairs in time order, the printed table).

    image_quality_of(i): ``image_quality`` of image i (decoded on demand, only for the candidates)."""
    pairs, skipped = pair_images(where, image_s, scan_s, cfg, turn_rate)
    slots = candidate_slots(pairs, cfg.frames, cfg.per_slot)
    picked, judged = choose(slots, image_quality_of, cfg)
    if not picked:
        raise InputError(where, f"every candidate image was skipped ({', '.join(sorted(set(judged.values())))})")
    return picked, pick_table(picked, judged, skipped, len(image_s), float(np.min(image_s)))
