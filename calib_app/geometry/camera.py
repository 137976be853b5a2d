"""Pinhole camera with OpenCV distortion models: projection, image/frustum masks, resize and crop that keep K
consistent.

Points are in the camera frame (OpenCV: x right, y down, z forward). Pixel (u, v) = (0, 0) is the centre of the
top-left pixel, as in OpenCV. Distortion models, with OpenCV's coefficient order:
    ``none``         no distortion
    ``plumb_bob``    (k1, k2, p1, p2, k3)   radial-tangential, cv2.projectPoints (ROS name)
    ``rational_polynomial``  (k1, k2, p1, p2, k3, k4, k5, k6)  radial factor (1 + k1 r^2 + k2 r^4 + k3 r^6) /
                                            (1 + k4 r^2 + k5 r^4 + k6 r^6), cv2's 8-coefficient model (ROS name)
    ``equidistant``  (k1, k2, k3, k4)      fisheye, cv2.fisheye.projectPoints
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import torch

DISTORTION_MODELS = {"none": 0, "plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}
RADIAL_TANGENTIAL = ("plumb_bob", "rational_polynomial")  # cv2.projectPoints / cv2.undistort models


@dataclass(frozen=True, eq=False)
class PinholeCamera:
    """Intrinsics of one camera.

    width, height: image size in pixels.
    K: (3, 3) camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]].
    distortion_model: one of DISTORTION_MODELS; dist: its coefficients in OpenCV order.
    """

    width: int
    height: int
    K: np.ndarray
    distortion_model: str = "none"
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must be (3, 3), got {K.shape}")
        if not np.all(np.isfinite(K)):
            raise ValueError("K has non-finite entries")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"fx and fy must be > 0, got fx={K[0, 0]:g}, fy={K[1, 1]:g}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        if self.distortion_model not in DISTORTION_MODELS:
            raise ValueError(f"unknown distortion model {self.distortion_model!r}; "
                             f"expected one of {sorted(DISTORTION_MODELS)}")
        dist = np.asarray(self.dist, dtype=np.float64).reshape(-1)
        n = DISTORTION_MODELS[self.distortion_model]
        if self.distortion_model == "none":
            dist = np.zeros(0)
        elif self.distortion_model in RADIAL_TANGENTIAL and 4 <= dist.size < n:
            dist = np.concatenate([dist, np.zeros(n - dist.size)])  # k3 (and k4..k6) may be omitted
        elif dist.size > n and np.allclose(dist[n:], 0):
            dist = dist[:n]  # e.g. ROS camera_info pads with zeros
        if dist.size != n:
            raise ValueError(f"{self.distortion_model} needs {n} coefficients, got {dist.size}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # ----------------------------------------------------------------------------------------------- properties
    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)."""
        return self.width, self.height

    @property
    def is_distorted(self) -> bool:
        return self.distortion_model != "none" and bool(np.any(self.dist != 0))

    def opencv_dist(self) -> np.ndarray:
        """Coefficients as cv2 expects them (length 5 for plumb_bob, 8 for rational_polynomial, 4 for equidistant,
        empty for none)."""
        return self.dist.copy()

    # ------------------------------------------------------------------------------------------------- projection
    def project(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project camera-frame points (N, 3) -> pixels uv (N, 2) float64 and depth z (N,).

        Points with z <= 0 get uv = nan (they are behind the camera); use ``in_frustum`` for the mask.
        """
        p = np.asarray(p_cam, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got {p.shape}")
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = np.where(z > 0, p[:, 0] / z, np.nan)
            yn = np.where(z > 0, p[:, 1] / z, np.nan)
        xd, yd = _distort_np(xn, yn, self.distortion_model, self.dist) if self.is_distorted else (xn, yn)
        uv = np.stack([self.fx * xd + self.K[0, 1] * yd + self.cx, self.fy * yd + self.cy], axis=1)
        return uv, z

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Mask (N,) of pixels whose rounded position lies inside the image (shrunk by ``margin`` px)."""
        uv = np.asarray(uv)
        u, v = uv[:, 0], uv[:, 1]
        with np.errstate(invalid="ignore"):
            return ((u >= -0.5 + margin) & (u < self.width - 0.5 - margin)
                    & (v >= -0.5 + margin) & (v < self.height - 0.5 - margin))

    def in_frustum(self, p_cam: np.ndarray, min_depth: float = 0.1, max_depth: float = np.inf) -> np.ndarray:
        """Mask (N,) of camera-frame points in front of the camera (min_depth < z < max_depth) that land in the image.

        With distortion, points far outside the field of view can fold back into the image (the distortion
        polynomial turns round); ``in_fov`` removes them.
        """
        return self.project_in_frustum(p_cam, min_depth, max_depth)[2]

    def project_in_frustum(self, p_cam: np.ndarray, min_depth: float = 0.1,
                           max_depth: float = np.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``project`` and ``in_frustum`` of camera-frame points (N, 3) from one projection: uv (N, 2), z (N,),
        mask (N,)."""
        uv, z = self.project(p_cam)
        return uv, z, (z > min_depth) & (z < max_depth) & self.in_image(uv) & self.in_fov(p_cam)

    @functools.cached_property  # frozen dataclass: cached_property writes the instance __dict__ directly
    def max_normalized_radius(self) -> float:
        """Largest undistorted radius sqrt(x^2 + y^2) (x = X/Z, y = Y/Z) that can really be seen in the image.

        The smaller of: where the radial distortion stops being monotonic (beyond it, points fold back), and
        1.2 x the undistorted radius of the farthest image corner (margin for tangential terms). inf without
        distortion.
        """
        if not self.is_distorted:
            return float("inf")
        if self.distortion_model in RADIAL_TANGENTIAL:
            r = np.linspace(0.0, 20.0, 200001)[1:]  # up to ~87 deg off axis
            rd = r * _radial(r * r, self.dist)
        else:
            k1, k2, k3, k4 = self.dist
            theta = np.linspace(0.0, np.pi / 2, 200001)[1:-1]
            t2 = theta * theta
            rd = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))  # distorted radius is theta_d
            r = np.tan(theta)
        turning = np.flatnonzero((np.diff(rd) <= 0) | (rd[1:] <= 0))
        last = turning[0] if turning.size else r.size - 1  # rd increases on r[0..last]
        corners = np.array([[-0.5, -0.5], [self.width - 0.5, -0.5], [-0.5, self.height - 0.5],
                            [self.width - 0.5, self.height - 0.5]])
        y = (corners[:, 1] - self.cy) / self.fy
        x = (corners[:, 0] - self.cx - self.K[0, 1] * y) / self.fx
        rd_corner = float(np.sqrt(x * x + y * y).max())
        reach = np.flatnonzero(rd[: last + 1] >= rd_corner)
        if reach.size == 0:  # the whole monotonic range lies inside the image
            return float(r[last]) if turning.size else float("inf")
        return float(min(r[last], 1.2 * r[reach[0]])) if turning.size else float(1.2 * r[reach[0]])

    def in_fov(self, p_cam: np.ndarray) -> np.ndarray:
        """Mask (N,) of points with z > 0 whose undistorted radius is below ``max_normalized_radius``."""
        p = np.asarray(p_cam, dtype=np.float64)
        z = p[:, 2]
        if not self.is_distorted:  # every finite radius is seen
            return (z > 0) & np.isfinite(p[:, 0]) & np.isfinite(p[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.hypot(p[:, 0], p[:, 1]) / z
        return (z > 0) & (r < self.max_normalized_radius)

    # ---------------------------------------------------------------------------------------- resize and crop
    def scaled(self, sx: float, sy: float | None = None) -> "PinholeCamera":
        """The camera seen through ``cv2.resize`` by factors (sx, sy); pixel centres map as (u + 0.5) * s - 0.5."""
        sy = sx if sy is None else sy
        K = self.K.copy()
        K[0, 0] *= sx
        K[0, 1] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return PinholeCamera(int(round(self.width * sx)), int(round(self.height * sy)), K,
                             self.distortion_model, self.dist)

    def resized(self, width: int, height: int) -> "PinholeCamera":
        """The camera after resizing the image to exactly (width, height)."""
        cam = self.scaled(width / self.width, height / self.height)
        return PinholeCamera(width, height, cam.K, self.distortion_model, self.dist)

    def cropped(self, x0: int, y0: int, width: int, height: int) -> "PinholeCamera":
        """The camera after cropping the image to [y0:y0+height, x0:x0+width]."""
        K = self.K.copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
        return PinholeCamera(width, height, K, self.distortion_model, self.dist)

    def undistorted(self) -> "PinholeCamera":
        """The same K without distortion (the camera of an image undistorted with cv2.undistort(img, K, dist))."""
        return PinholeCamera(self.width, self.height, self.K, "none")

    # ------------------------------------------------------------------------------------------------------ torch
    def project_torch(self, p_cam: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Batched projection: p_cam (..., N, 3) -> uv (..., N, 2), z (..., N). Same model as ``project``.

        Points with z <= 1e-6 get a huge uv (far outside the image) instead of nan, so masks stay cheap.
        """
        z = p_cam[..., 2]
        behind = z <= 1e-6
        zs = z.clamp_min(1e-6)
        xn = (p_cam[..., 0] / zs).masked_fill(behind, 1e6)
        yn = (p_cam[..., 1] / zs).masked_fill(behind, 1e6)
        if self.is_distorted:
            xd, yd = _distort_torch(xn, yn, self.distortion_model, self.dist)
        else:
            xd, yd = xn, yn
        u = self.fx * xd + float(self.K[0, 1]) * yd + self.cx
        v = self.fy * yd + self.cy
        return torch.stack([u, v], dim=-1), z

    def to_dict(self) -> dict:
        return {"width": self.width, "height": self.height, "K": self.K.tolist(),
                "distortion_model": self.distortion_model, "dist": self.dist.tolist()}


def _radial(r2, d):
    """The radial factor of plumb_bob (k1, k2, p1, p2, k3) or rational_polynomial (..., k4, k5, k6) at r2 = r^2;
    r2: numpy array or torch tensor."""
    k1, k2, k3 = d[0], d[1], d[4]
    num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    if len(d) < 8:
        return num
    k4, k5, k6 = d[5], d[6], d[7]
    return num / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))


def _distort_np(xn: np.ndarray, yn: np.ndarray, model: str, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised coordinates -> distorted normalised coordinates, as OpenCV does."""
    if model == "none" or d.size == 0:
        return xn, yn
    if model in RADIAL_TANGENTIAL:
        p1, p2 = d[2], d[3]
        r2 = xn * xn + yn * yn
        radial = _radial(r2, d)
        xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
        yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
        return xd, yd
    k1, k2, k3, k4 = d  # equidistant
    r = np.sqrt(xn * xn + yn * yn)
    theta = np.arctan(r)
    t2 = theta * theta
    theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(r > 1e-12, theta_d / np.where(r > 1e-12, r, 1.0), 1.0)
    return xn * scale, yn * scale


def _distort_torch(xn: torch.Tensor, yn: torch.Tensor, model: str, d: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    if model in RADIAL_TANGENTIAL:
        p1, p2 = float(d[2]), float(d[3])
        r2 = xn * xn + yn * yn
        radial = _radial(r2, [float(c) for c in d])
        xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
        yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
        return xd, yd
    k1, k2, k3, k4 = (float(c) for c in d)
    r = torch.sqrt(xn * xn + yn * yn)
    theta = torch.atan(r)
    t2 = theta * theta
    theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    scale = torch.where(r > 1e-12, theta_d / r.clamp_min(1e-12), torch.ones_like(r))
    return xn * scale, yn * scale
