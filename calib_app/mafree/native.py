"""The fused projection + scatter kernel (``project_scatter.c``), compiled on first use with the system C compiler.

The cost volume's torch path materialises every (candidate, point) pair of a chunk several times over (coordinates,
masks, the landing indices, the gathered rows); on a 2-core CPU that is most of a paper-size retrieval. One C loop
that projects, tests and adds each landing row straight into its pixel does the same arithmetic (see the C file)
without those arrays. It is optional: without a compiler (``cc``, or ``$CC``), or with ``CALIB_APP_NATIVE=0``, the
engine uses the torch path, which gives the same hits and sums (tested in tests/retrieval/test_native.py).

The library is built once per source version into ``$CALIB_APP_CACHE`` (default ``~/.cache/calib_app``) under a name
holding the source's hash, written to a temporary name and renamed, so concurrent first uses cannot load half a file.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import shlex
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import numpy as np
import torch

log = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("project_scatter.c")
FLAGS = ("-O3", "-fPIC", "-shared", "-ffp-contract=off", "-fno-math-errno", "-fno-trapping-math")
_lock = threading.Lock()
_state: dict[str, object] = {}


def cache_dir() -> Path:
    return Path(os.environ.get("CALIB_APP_CACHE") or Path.home() / ".cache" / "calib_app")


def enabled() -> bool:
    """False when the user switched the kernel off (``CALIB_APP_NATIVE=0``)."""
    return os.environ.get("CALIB_APP_NATIVE", "1").strip().lower() not in ("0", "false", "no", "off")


def _build(target: Path) -> None:
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        raise RuntimeError("no C compiler (cc) on PATH")
    compiler = shlex.split(cc)  # $CC may carry a wrapper or flags ("ccache gcc")
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=target.name + ".", suffix=".tmp", dir=target.parent)
    os.close(fd)
    try:
        r = subprocess.run([*compiler, *FLAGS, "-o", tmp, str(SOURCE)], capture_output=True, text=True, timeout=120)
        if r.returncode != 0:
            first = ((r.stderr or r.stdout).strip().splitlines() or ["no output"])[0]
            raise RuntimeError(f"{cc} failed: {first}")
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def library() -> ctypes.CDLL | None:
    """The loaded kernel, building it if needed; None (and one logged note) when it cannot be built."""
    if not enabled():
        return None
    with _lock:
        if "lib" in _state:
            return _state["lib"]  # type: ignore[return-value]
        digest = hashlib.sha256(SOURCE.read_bytes() + " ".join(FLAGS).encode()).hexdigest()[:16]
        target = cache_dir() / f"project_scatter-{digest}.so"  # a new source or flags: a new file
        lib = None
        try:
            if not target.is_file():
                _build(target)
            lib = ctypes.CDLL(str(target))
            fn = lib.project_scatter_mean
            p, i64, f32 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_float
            fn.argtypes = [p, p, p, p, i64, p, i64, f32, f32, f32, f32, i64, i64, f32, p, i64, i64, i64, p,
                           p, p, p, p, p, p, p, i64, p, i64]
            fn.restype = i64
            lib.cull_box.argtypes = [p, i64, p, p, f32, f32, f32, f32, f32, f32, f32, p]
            lib.cull_box.restype = i64
        except (OSError, RuntimeError, ValueError, subprocess.SubprocessError, AttributeError) as e:
            log.warning("the fused projection kernel is unavailable (%s); using the torch path", e)
            lib = None
        _state["lib"] = lib
        return lib


def _ptr(x: torch.Tensor | None) -> int | None:
    return None if x is None else x.data_ptr()


def project_scatter_mean(q: torch.Tensor, keep: torch.Tensor, t: np.ndarray, camera, min_depth: float,
                         rows: torch.Tensor, k: int, has_weights: bool, base: torch.Tensor | None = None,
                         correlation: tuple | None = None, weight_direction: torch.Tensor | None = None
                         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, int]:
    """One chunk's scatter-mean: -> mean (Mc, HW, k), count (Mc, HW), wsum (Mc, HW) or None, number of hits.

    q: (Nv, 3) float32 rotated points; keep: (Nv,) int64 rows of ``rows`` (N, kt) float32: k values, the count's 1,
    then the weight when ``has_weights``; t: (Mc, 3) translations; camera: the undistorted PinholeCamera (fx, fy,
    cx, cy, width, height) they are projected with; base: (HW, k) added to every mean (None: 0).
    With ``correlation`` = (f3d (N, f), f2d (HW, f), direction (kc,)): each row's first kc columns also get
    dot(f3d[row], f2d[pixel]) x direction. With ``weight_direction`` (k,) (needs the weights) every mean also gets
    wsum x weight_direction. Float32 CPU tensors (keep int64), made contiguous here.
    """
    f3d, f2d, direction = (None, None, None) if correlation is None else correlation
    fx, fy, cx, cy, width, height = camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height
    lib = library()
    if lib is None:
        raise RuntimeError("the fused projection kernel is not available")
    if q.ndim != 2 or q.shape[1] != 3 or q.dtype != torch.float32 or rows.dtype != torch.float32:
        raise ValueError(f"q must be (Nv, 3) float32 and rows float32, got {tuple(q.shape)} {q.dtype}, {rows.dtype}")
    t32 = torch.as_tensor(np.ascontiguousarray(t, dtype=np.float32))  # (Mc, 3)
    qt = q.T.contiguous()  # (3, Nv): the kernel reads x, y and z as separate rows (vector loads)
    keep, rows = keep.to(torch.int64).contiguous(), rows.contiguous()
    kt, hw, mc = int(rows.shape[1]), int(width) * int(height), int(len(t32))
    if kt != k + 1 + int(has_weights):
        raise ValueError(f"rows must have k + 1 (+ 1 with weights) = {k + 1 + int(has_weights)} columns, got {kt}")
    if base is not None:
        base = base.to(torch.float32).contiguous()
        if base.shape != (hw, k):
            raise ValueError(f"base must be ({hw}, {k}), got {tuple(base.shape)}")
    if weight_direction is not None and (not has_weights or weight_direction.numel() != k):
        raise ValueError(f"weight_direction must be ({k},) and needs the weights column")
    extra = [x.to(torch.float32).contiguous() if x is not None else None
             for x in (f3d, f2d, direction, weight_direction)]
    f3d, f2d, direction, weight_direction = extra
    mean = torch.empty(mc, hw, k)
    count = torch.empty(mc, hw)
    wsum = torch.empty(mc, hw) if has_weights else None
    acc = torch.empty(hw * kt)  # one candidate's sums: small enough to stay in cache
    for x in (qt, keep, rows, t32, base, f3d, f2d, direction, weight_direction):
        if x is not None and x.device.type != "cpu":
            raise ValueError("project_scatter_mean needs CPU tensors")
    f = 0 if f3d is None else int(f3d.shape[1])
    kc = 0 if direction is None else int(direction.numel())
    hits = lib.project_scatter_mean(_ptr(qt[0]), _ptr(qt[1]), _ptr(qt[2]), _ptr(keep), int(q.shape[0]), _ptr(t32),
                                    mc, fx, fy, cx, cy, int(width), int(height), min_depth, _ptr(rows), kt, int(k),
                                    int(has_weights), _ptr(weight_direction), _ptr(base), _ptr(mean), _ptr(count),
                                    _ptr(wsum), _ptr(acc),
                                    _ptr(f3d), _ptr(f2d), f, _ptr(direction), kc)
    return mean, count, wsum, int(hits)


def cull_box(q: torch.Tensor, t_lo: np.ndarray, t_hi: np.ndarray, min_depth: float,
             bounds: tuple[float, float, float, float]) -> torch.Tensor:
    """``cost_volume.cull_points`` for an undistorted camera whose normalised image box is ``bounds`` (xa, xb, ya,
    yb): indices (K,) int64 of the points q (N, 3) float32 that may land for a translation in [t_lo, t_hi]."""
    lib = library()
    if lib is None:
        raise RuntimeError("the fused projection kernel is not available")
    q = q.contiguous()
    xa, xb, ya, yb = bounds
    scale = 1e-4 * (1.0 + max(abs(xa), abs(xb), abs(ya), abs(yb)))  # cull_points' float32 slack
    t_abs = float(np.abs(t_lo).max() + np.abs(t_hi).max())
    lo = torch.as_tensor(np.asarray(t_lo, dtype=np.float32))
    hi = torch.as_tensor(np.asarray(t_hi, dtype=np.float32))
    idx = torch.empty(int(q.shape[0]), dtype=torch.int64)
    n = lib.cull_box(_ptr(q), int(q.shape[0]), _ptr(lo), _ptr(hi), min_depth, xa, xb, ya, yb, scale, t_abs, _ptr(idx))
    return idx[:n].clone()
