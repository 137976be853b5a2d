"""Image edges: colour Canny, short chains dropped, orientation split, distance."""

import numpy as np
import pytest

from calib_app.edges.image_edges import (
    ImageEdgeConfig,
    detect_image_edges,
    edge_distance,
    image_gradients,
    oriented_edges,
    to_gray,
)


def rectangle_image(fg=(200, 200, 200), bg=(40, 40, 40)):
    img = np.zeros((80, 120, 3), np.uint8)
    img[:] = bg
    img[20:60, 30:90] = fg
    return img


def test_rectangle_outline_is_found_and_split_by_orientation():
    img = rectangle_image()
    edges = detect_image_edges(img)
    ys, xs = np.nonzero(edges)
    assert edges.sum() > 150
    # every edge pixel lies on the outline (within the blur)
    on_outline = (np.minimum(np.abs(xs - 29.5), np.abs(xs - 89.5)) <= 1.5) | \
                 (np.minimum(np.abs(ys - 19.5), np.abs(ys - 59.5)) <= 1.5)
    assert on_outline.all()
    split = oriented_edges(img, edges)
    assert split.shape == (2,) + edges.shape
    v, h = split
    assert v[35:45, 28:32].any() and not h[35:45, 28:32].any()  # left side: vertical line
    assert h[18:22, 50:70].any() and not v[18:22, 50:70].any()  # top side: horizontal line


def test_colour_edges_where_gray_levels_agree():
    # red on green of (nearly) the same gray value: invisible to gray Canny, clear in colour
    img = rectangle_image(fg=(200, 60, 60), bg=(0, 150, 80))
    g = to_gray(img)
    assert abs(int(g[40, 60]) - int(g[5, 5])) < 8
    assert detect_image_edges(img, ImageEdgeConfig(color=True)).sum() > 150
    gx_c, gy_c = image_gradients(img, ImageEdgeConfig(color=True))
    gx_g, gy_g = image_gradients(img, ImageEdgeConfig(color=False))
    border = np.hypot(gx_c, gy_c)[40, 28:32].max(), np.hypot(gx_g, gy_g)[40, 28:32].max()
    assert border[0] > 5 * border[1]


def test_short_chains_are_dropped():
    img = rectangle_image()
    img[5:8, 5:8] = 255  # a speck: a contour of ~12 px
    with_specks = detect_image_edges(img, ImageEdgeConfig(min_contour_px=1))
    without = detect_image_edges(img, ImageEdgeConfig(min_contour_px=30))
    assert with_specks[2:11, 2:11].any() and not without[2:11, 2:11].any()


def test_edge_distance():
    e = np.zeros((20, 30), bool)
    e[10, 15] = True
    d = edge_distance(e)
    assert d[10, 15] == 0 and d[10, 25] == pytest.approx(10, abs=0.05) and d[13, 19] == pytest.approx(5, abs=0.05)
    assert np.all(edge_distance(np.zeros((4, 4), bool)) >= 1e3)


def test_bad_input():
    with pytest.raises(ValueError, match="uint8"):
        detect_image_edges(np.zeros((10, 10, 3), np.float32))
    with pytest.raises(ValueError, match=r"\(H, W"):
        to_gray(np.zeros((10, 10, 4), np.uint8))


def test_edge_potential():
    from calib_app.edges.image_edges import edge_potential

    d = np.array([[0.0, 2.0, 4.0]], np.float32)
    np.testing.assert_allclose(edge_potential(d, 2.0), np.exp(-d / 2.0), rtol=1e-6)
    with pytest.raises(ValueError, match="sigma"):
        edge_potential(d, 0.0)
