"""Point-cloud readers and writers: every format round-trips, every bad file is a one-line InputError."""

from __future__ import annotations

import numpy as np
import pytest

from calib_app.errors import InputError
from calib_app.io.clouds import Cloud, read_cloud, write_cloud


@pytest.fixture
def cloud(rng) -> Cloud:
    pts = rng.uniform(-40, 40, (257, 3)).astype(np.float32)
    return Cloud(pts, rng.uniform(0, 1, 257).astype(np.float32))


@pytest.mark.parametrize("suffix", [".bin", ".npy", ".pcd", ".ply"])
def test_write_read_round_trip_keeps_points_and_intensity(tmp_path, cloud, suffix):
    path = write_cloud(tmp_path / f"scan{suffix}", cloud)
    back = read_cloud(path)
    assert back.points.dtype == np.float32 and back.points.shape == (257, 3)
    assert np.array_equal(back.points, cloud.points)
    assert back.intensity is not None and np.allclose(back.intensity, cloud.intensity)
    assert back.path == str(path) and len(back) == 257
    assert [p.name for p in tmp_path.iterdir()] == [f"scan{suffix}"]  # no temp file left behind


@pytest.mark.parametrize("suffix", [".npy", ".pcd", ".ply"])
def test_clouds_without_intensity(tmp_path, cloud, suffix):
    path = write_cloud(tmp_path / f"xyz{suffix}", Cloud(cloud.points))
    back = read_cloud(path)
    assert back.intensity is None and np.array_equal(back.points, cloud.points)


def test_kitti_bin_layout(tmp_path):
    data = np.array([[1, 2, 3, 0.5], [4, 5, 6, 0.25]], dtype="<f4")
    (tmp_path / "k.bin").write_bytes(data.tobytes())
    c = read_cloud(tmp_path / "k.bin")
    assert np.array_equal(c.points, data[:, :3]) and np.array_equal(c.intensity, data[:, 3])


def test_npz_with_named_keys_or_first_array(tmp_path, cloud):
    np.savez(tmp_path / "named.npz", points=cloud.points, intensity=cloud.intensity)
    c = read_cloud(tmp_path / "named.npz")
    assert np.array_equal(c.points, cloud.points) and np.array_equal(c.intensity, cloud.intensity)
    np.savez(tmp_path / "first.npz", np.c_[cloud.points, cloud.intensity])
    c = read_cloud(tmp_path / "first.npz")
    assert np.array_equal(c.points, cloud.points) and np.allclose(c.intensity, cloud.intensity)


def test_real_kitti_scan(kitti_frame):
    c = read_cloud(kitti_frame.cloud)
    assert len(c) == kitti_frame.cloud.stat().st_size // 16 and c.intensity is not None
    assert 0.0 <= c.intensity.min() and c.intensity.max() <= 1.0
    assert 50 < np.linalg.norm(c.points, axis=1).max() < 130  # an HDL-64 sees ~120 m


def _bad(tmp_path, name: str, data: bytes) -> str:
    (tmp_path / name).write_bytes(data)
    return str(tmp_path / name)


@pytest.mark.parametrize("name,data,match", [
    ("odd.bin", b"\0" * 13, "size 13 bytes is not a multiple of 16"),
    ("truncated.bin", np.ones((10, 4), "<f4").tobytes()[:-4], "156 bytes is not a multiple of 16"),
    ("empty.bin", b"", "empty cloud"),
    ("nan.bin", np.array([[np.nan, 2, 3, 0], [np.nan, 0, 0, 0]], "<f4").tobytes(), "no valid points: all 2 are NaN"),
    ("inf.bin", np.array([[np.inf, 2, 3, 0]], "<f4").tobytes(), "no valid points: all 1"),
    ("origin.bin", np.zeros((3, 4), "<f4").tobytes(), "no valid points: all 3 are NaN/inf or at the sensor origin"),
    ("nan_intensity.bin", np.array([[1, 2, 3, np.nan]], "<f4").tobytes(), "1 of 1 intensity values are NaN/inf"),
    ("garbage.pcd", b"not a pcd file\n", "no points"),
    ("garbage.ply", b"ply\nformat nonsense\n", "no points"),
    ("garbage.npy", b"\x93NUMPYgarbage", "not a readable .npy"),
    ("garbage.npz", b"PK\x03\x04garbage", "not a readable .npz"),
    ("scan.xyz", b"1 2 3\n", "unknown point-cloud extension"),
])
def test_bad_files_raise_input_error_naming_the_file(tmp_path, name, data, match):
    path = _bad(tmp_path, name, data)
    with pytest.raises(InputError, match=match) as e:
        read_cloud(path)
    assert str(e.value).startswith(path) and "\n" not in str(e.value)


def test_bad_arrays(tmp_path):
    np.save(tmp_path / "wide.npy", np.zeros((5, 6), np.float32))
    with pytest.raises(InputError, match=r"\(N, 3\) or \(N, 4\).*\(5, 6\)"):
        read_cloud(tmp_path / "wide.npy")
    np.save(tmp_path / "empty.npy", np.zeros((0, 3), np.float32))
    with pytest.raises(InputError, match="empty cloud"):
        read_cloud(tmp_path / "empty.npy")
    np.save(tmp_path / "nan.npy", np.array([[0, 0, np.nan]]))
    with pytest.raises(InputError, match="no valid points"):
        read_cloud(tmp_path / "nan.npy")
    np.savez(tmp_path / "mismatch.npz", points=np.zeros((3, 3)), intensity=np.zeros(2))
    with pytest.raises(InputError, match="'intensity' has 2 values for 3 points"):
        read_cloud(tmp_path / "mismatch.npz")
    np.savez(tmp_path / "none.npz")
    with pytest.raises(InputError, match="no arrays"):
        read_cloud(tmp_path / "none.npz")


def test_no_return_points_are_dropped_and_intensity_stays_aligned(tmp_path, caplog):
    """An organised scan (rows = rings) marks missing returns with NaN (PCL, REP 117: also +-inf) or with the origin
    (Ouster, Hesai); the reader drops them, keeps the order of the rest and says so once."""
    rng = np.random.default_rng(0)
    grid = rng.uniform(1, 30, (4, 50, 3)).astype(np.float32)  # (rings, columns, 3)
    inten = rng.uniform(0, 1, (4, 50)).astype(np.float32)
    grid[0, 3] = np.nan
    grid[1, 7] = (np.inf, 0, 0)
    grid[2, :5] = 0.0
    grid[3, 9, 2] = -np.inf
    inten[0, 3] = np.nan  # a missing return's intensity does not matter
    points, inten = grid.reshape(-1, 3), inten.reshape(-1)
    good = np.isfinite(points).all(axis=1) & (points != 0).any(axis=1)
    assert good.sum() == 200 - 8
    for name in ("organised.pcd", "organised.npy"):
        path = tmp_path / name
        if name.endswith(".npy"):
            np.save(path, np.c_[points, inten])
        else:
            import open3d as o3d

            pcd = o3d.t.geometry.PointCloud()
            pcd.point["positions"] = o3d.core.Tensor(points)
            pcd.point["intensity"] = o3d.core.Tensor(inten[:, None].copy())
            assert o3d.t.io.write_point_cloud(str(path), pcd)
        caplog.clear()
        with caplog.at_level("WARNING", logger="calib_app"):
            c = read_cloud(path)
        assert len(c) == 192 and c.dropped == 8
        np.testing.assert_array_equal(c.points, points[good])
        np.testing.assert_array_equal(c.intensity, inten[good])
        assert [r.getMessage() for r in caplog.records] == [
            f"{path}: dropped 8 of 200 points with no return (NaN/inf coordinates or at the sensor origin)"]
    write_cloud(tmp_path / "clean.bin", Cloud(points[good], inten[good]))
    assert read_cloud(tmp_path / "clean.bin").dropped == 0


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_cloud(tmp_path / "nope.bin")


def test_empty_pcd_is_an_error(tmp_path):
    write_cloud(tmp_path / "one.pcd", Cloud(np.zeros((1, 3), np.float32)))
    text = (tmp_path / "one.pcd").read_text(errors="replace")
    (tmp_path / "zero.pcd").write_text(text.replace("POINTS 1", "POINTS 0").replace("WIDTH 1", "WIDTH 0"))
    with pytest.raises(InputError, match="no points"):
        read_cloud(tmp_path / "zero.pcd")


def test_cloud_validates_shapes():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        Cloud(np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"intensity must be \(4,\)"):
        Cloud(np.zeros((4, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="cannot write"):
        write_cloud("x.txt", Cloud(np.zeros((1, 3))))


def _velodyne_pcd(path, points, intensity, ring, width=None, height=1, ring_type="U 2"):
    """A .pcd as ROS drivers write it: fields x y z intensity ring (binary)."""
    kind, size = ring_type.split()
    fmt = {"U": "<u", "I": "<i", "F": "<f"}[kind] + size
    rec = np.zeros(len(points), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"),
                                       ("ring", fmt)])
    rec["x"], rec["y"], rec["z"] = points.T
    rec["intensity"], rec["ring"] = intensity, ring
    width = len(points) if width is None else width
    header = (f"VERSION 0.7\nFIELDS x y z intensity ring\nSIZE 4 4 4 4 {size}\nTYPE F F F F {kind}\n"
              f"COUNT 1 1 1 1 1\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\n"
              "DATA binary\n")
    path.write_bytes(header.encode() + rec.tobytes())
    return path


def test_ring_field_is_kept_and_follows_dropped_points(tmp_path, rng):
    """ROS drivers store points column by column (firing order) with a ring field: the reader keeps it, aligned
    with the points that remain after dropping no-returns."""
    pts = rng.uniform(1, 30, (96, 3)).astype(np.float32)
    ring = np.tile(np.arange(16, dtype=np.uint16), 6)  # 6 firing columns of 16 lasers
    pts[[5, 40]] = np.nan
    c = read_cloud(_velodyne_pcd(tmp_path / "velodyne.pcd", pts, rng.uniform(0, 255, 96), ring))
    keep = np.ones(96, bool)
    keep[[5, 40]] = False
    assert c.ring is not None and c.ring.dtype == np.int64
    np.testing.assert_array_equal(c.ring, ring[keep])
    np.testing.assert_array_equal(c.points, pts[keep])
    # written back as .pcd / .ply, the ring field survives
    for suffix in (".pcd", ".ply"):
        back = read_cloud(write_cloud(tmp_path / f"again{suffix}", c))
        np.testing.assert_array_equal(back.ring, c.ring)
    assert read_cloud(write_cloud(tmp_path / "k.bin", c)).ring is None  # KITTI .bin has no field for it


def test_organised_pcd_rows_are_rings(tmp_path, rng):
    """An organised .pcd (HEIGHT = beams, as Ouster and organised Velodyne clouds) gives each point its row."""
    import open3d as o3d

    grid = rng.uniform(1, 30, (8, 25, 3)).astype(np.float32)  # (rows, columns, 3)
    grid[2, 4] = np.nan
    pcd = o3d.t.geometry.PointCloud()
    pcd.point["positions"] = o3d.core.Tensor(grid.reshape(-1, 3))
    path = tmp_path / "organised.pcd"
    assert o3d.t.io.write_point_cloud(str(path), pcd, write_ascii=True)
    text = path.read_text()
    assert "WIDTH 200" in text and "HEIGHT 1" in text
    path.write_text(text.replace("WIDTH 200", "WIDTH 25").replace("HEIGHT 1", "HEIGHT 8"))
    c = read_cloud(path)
    rows = np.repeat(np.arange(8), 25)
    np.testing.assert_array_equal(c.ring, np.delete(rows, 2 * 25 + 4))
    assert read_cloud(write_cloud(tmp_path / "flat.pcd", Cloud(grid.reshape(-1, 3)))).ring is None  # HEIGHT 1


def test_npz_ring_and_bad_ring_fields(tmp_path, rng):
    pts = rng.uniform(1, 30, (40, 3)).astype(np.float32)
    ring = np.repeat(np.arange(4), 10)
    np.savez(tmp_path / "r.npz", points=pts, ring=ring)
    np.testing.assert_array_equal(read_cloud(tmp_path / "r.npz").ring, ring)
    np.savez(tmp_path / "short.npz", points=pts, ring=ring[:-1])
    with pytest.raises(InputError, match="'ring' has 39 values for 40 points"):
        read_cloud(tmp_path / "short.npz")
    np.savez(tmp_path / "frac.npz", points=pts, ring=ring + 0.5)
    with pytest.raises(InputError, match="ring numbers .* point 0 has 0.5"):
        read_cloud(tmp_path / "frac.npz")
    # a driver that leaves the field at 0 gives no ring information: the scorer reads the rings itself
    c = read_cloud(_velodyne_pcd(tmp_path / "zero.pcd", pts, np.ones(40), np.zeros(40), ring_type="F 4"))
    assert c.ring is None
    # float ring numbers (some exporters) are accepted when they are whole
    c = read_cloud(_velodyne_pcd(tmp_path / "float.pcd", pts, np.ones(40), ring.astype(np.float32), ring_type="F 4"))
    np.testing.assert_array_equal(c.ring, ring)


def test_a_pcd_time_field_is_kept_with_the_points(tmp_path, cloud):
    t = np.linspace(0.0, 0.1, len(cloud))
    ring = np.arange(len(cloud)) % 16
    path = write_cloud(tmp_path / "timed.pcd", Cloud(cloud.points, cloud.intensity, ring=ring, time=t))
    back = read_cloud(path)
    np.testing.assert_allclose(back.time, t) and np.testing.assert_array_equal(back.ring, ring)
    assert read_cloud(write_cloud(tmp_path / "plain.pcd", cloud)).time is None
    with pytest.raises(ValueError, match="time must be"):
        Cloud(cloud.points, time=t[:-1])
