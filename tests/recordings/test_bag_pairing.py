"""Pairing images with scans, picking N frames over the recording, and the table of why the rest was skipped."""

from __future__ import annotations

import numpy as np
import pytest

from calib_app.errors import InputError
from calib_app.recordings.pairing import (
    PickConfig,
    candidate_slots,
    choose,
    image_quality,
    pair_images,
    pick,
    pick_table,
)


def test_each_image_gets_the_nearest_scan_within_the_tolerance():
    scans = np.arange(10) * 0.1  # 10 Hz
    images = np.array([0.02, 0.148, 0.31, 0.45, 0.93])  # 0.45 is 50 ms from two scans; 0.93 is 30 ms from 0.9
    pairs, skipped = pair_images("rec", images, scans, PickConfig(tolerance_s=0.04))
    assert [(p.image, p.scan) for p in pairs] == [(0, 0), (2, 3), (4, 9)]
    assert pairs[1].dt_s == pytest.approx(0.01)
    assert skipped == {1: "no scan within 40 ms", 3: "no scan within 40 ms"}


def test_scans_out_of_order_are_paired_by_stamp():
    pairs, _ = pair_images("rec", np.array([0.21]), np.array([0.3, 0.2, 0.1]), PickConfig())
    assert pairs[0].scan == 1 and pairs[0].scan_s == pytest.approx(0.2)


def test_no_image_near_any_scan_is_an_input_error():
    with pytest.raises(InputError, match=r"rec: no image within 50 ms of any scan \(closest: 70.0 ms\)"):
        pair_images("rec", np.array([1.07, 2.5]), np.array([1.0, 2.0]), PickConfig())


def test_fast_turns_are_skipped():
    scans = np.arange(5) * 0.1
    rate = {0.0: 5.0, 0.1: 80.0, 0.2: None, 0.3: 10.0, 0.4: 45.0}
    pairs, skipped = pair_images("rec", scans.copy(), scans, PickConfig(max_turn_deg_s=30),
                                 lambda t: rate[round(t, 1)])
    assert [p.image for p in pairs] == [0, 2, 3]
    assert skipped == {1: "turning 80 deg/s", 4: "turning 45 deg/s"}


def test_slots_spread_over_the_recording():
    t = np.arange(100) * 0.1  # 10 s
    pairs, _ = pair_images("rec", t, t, PickConfig())
    slots = candidate_slots(pairs, 4, 3)
    assert len(slots) == 4
    firsts = [s[0].image_s for s in slots]
    assert np.allclose(firsts, [1.2, 3.7, 6.2, 8.7], atol=0.06)  # the middles of four 2.5 s slots
    assert all(len(s) == 3 for s in slots)


def _image(level: float, sharp: bool, rng) -> np.ndarray:
    img = np.full((120, 160, 3), level, np.float32)
    if sharp:
        img[::8] = level + level / 2
        img[:, ::8] = level + level / 2
    else:
        img += rng.normal(0, 1, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def test_dark_and_blurred_images_are_skipped(rng):
    t = np.arange(6) * 0.1
    pairs, skipped = pair_images("rec", t, t, PickConfig())
    # slot 1 judges images 1, 2, 0 (nearest its middle first), slot 2 images 4, 3, 5
    imgs = [_image(120, True, rng), _image(8, True, rng), _image(120, False, rng), _image(120, True, rng),
            _image(120, True, rng), _image(120, True, rng)]
    cfg = PickConfig(frames=2, per_slot=3)
    slots = candidate_slots(pairs, cfg.frames, cfg.per_slot)
    asked = []
    picked, judged = choose(slots, lambda i: asked.append(i) or image_quality(imgs[i]), cfg)
    assert judged[1].startswith("dark (mean grey") and judged[2].startswith("blurred (sharpness")
    assert [p.image for p in picked] == [0, 4]
    assert sorted(asked) == [0, 1, 2, 4]  # images 3 and 5: their slot had a frame already, never decoded
    table = pick_table(picked, judged, skipped, 6, 0.0)
    assert "  000" in table and "image 1: skipped, dark" in table and "image 2: skipped, blurred" in table
    assert "not needed: 2 other paired image(s)" in table
    assert table.splitlines()[-1] == "picked 2 of 6 images"


def test_one_scan_is_picked_once():
    scans = np.array([0.0])
    images = np.array([0.0, 0.01, 0.02])
    picked, table = pick("rec", images, scans, PickConfig(frames=3), lambda i: (100.0, 50.0))
    assert len(picked) == 1
    assert table.count("its scan is paired with an image already picked") == 2


def test_pick_config_is_checked():
    with pytest.raises(ValueError):
        PickConfig(frames=0)
    with pytest.raises(ValueError):
        PickConfig(tolerance_s=0)
