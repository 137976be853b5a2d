"""Candidate objectives of the objective study (docs/objective-study.md). Each has prepare(frame) -> P,
anchor(P, T) -> S (the set of points seen at T, fixed while candidates are scored) and score(S, Ts (M, 4, 4)) -> (M,),
higher is better. Scratch research code: compact on purpose, not part of the package."""
import dataclasses
import numpy as np, cv2
from calib_app.edges.scorer import EdgeScorer, EdgeScorerConfig, edge_alignment, visible_edge_points
from calib_app.edges.image_edges import ImageEdgeConfig, image_gradients
from calib_app.calibrate import undistorted_image
from calib_app.geometry.se3 import apply

def pinhole(frame):
    img, cam = undistorted_image(frame.image, frame.camera)
    return dataclasses.replace(frame, image=img, camera=cam) if img is not frame.image else frame

def project(cam, pts, T):  # pts (A,3) ; T (M,4,4) -> u, v, z (M, A)
    pc = np.einsum("mij,aj->mai", T[:, :3, :3].astype(np.float32), pts.astype(np.float32)) + T[:, None, :3, 3].astype(np.float32)
    z = pc[..., 2]; zs = np.where(z > 1e-3, z, 1.0)
    return cam.fx * pc[..., 0] / zs + cam.cx, cam.fy * pc[..., 1] / zs + cam.cy, z

class Edge:
    """Today's edge alignment at a fixed potential width (px, or relative to f when rel)."""
    def __init__(self, sigma=4.0, rel=False, scaled=False, name=None):
        self.sigma, self.rel, self.scaled = sigma, rel, scaled
        self.name = name or f"edge(s={sigma}{'f' if rel else 'px'}{',scaled' if scaled else ''})"
    def prepare(self, frame):
        cfg = EdgeScorerConfig()
        if self.scaled:
            k = frame.camera.fx / 721.5
            cfg = dataclasses.replace(cfg, image=dataclasses.replace(cfg.image, blur_px=1.5 * k, min_contour_px=int(30 * k)),
                                      zbuffer_kernel=(int(7 * k) | 1, int(3 * k) | 1))
        self.sc = EdgeScorer(cfg)
        return self.sc.prepare(frame)
    def anchor(self, P, T):
        s = self.sigma * P.camera.fx if self.rel else self.sigma
        st = self.sc.anchored(P, T)
        return dataclasses.replace(st, sigma_px=float(s))
    def score(self, S, Ts):
        return edge_alignment(S.camera, S.distance, *self.sc.anchor_arrays(S), Ts, S.sigma_px, 512)

def zbuffer_visible(cam, pts, T, kernel, rel=0.05, m=0.3, min_z=1.0):
    pc = apply(T, pts); uv, z = cam.project(pc)
    H, W = cam.height, cam.width
    ok = cam.in_frustum(pc, min_depth=min_z, max_depth=np.inf)
    idx = np.flatnonzero(ok)
    u = np.rint(uv[idx, 0]).astype(int); v = np.rint(uv[idx, 1]).astype(int)
    depth = np.full(H * W, 1e6, np.float32); np.minimum.at(depth, v * W + u, z[idx].astype(np.float32))
    depth = cv2.erode(depth.reshape(H, W), np.ones(kernel, np.uint8))
    seen = z[idx] <= depth[v, u] * (1 + rel) + m
    idx, u, v = idx[seen], u[seen], v[seen]
    order = np.argsort(z[idx], kind="stable"); _, first = np.unique((v * W + u)[order], return_index=True)
    return np.sort(idx[order[first]])

def equalise(x):
    r = np.argsort(np.argsort(x, kind="stable"), kind="stable")
    return (r / max(len(x), 1)).astype(np.float32)

class NID:
    """1 - NID of equalised LiDAR intensity vs equalised gray (16 bins, linear soft binning of the image value)."""
    name = "nid"
    def __init__(self, bins=16, blur_rel=0.0):
        self.bins, self.blur_rel = bins, blur_rel
    def prepare(self, frame):
        g = cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY); g = cv2.equalizeHist(g).astype(np.float32) / 256.0
        if self.blur_rel > 0:
            g = cv2.GaussianBlur(g, (0, 0), self.blur_rel * frame.camera.fx)
        r = np.linalg.norm(frame.points, axis=1)
        keep = r > 2.5
        k = frame.camera.fx / 721.5
        return dict(cam=frame.camera, gray=g, pts=frame.points[keep], inten=frame.intensity[keep], kernel=(int(7 * k) | 1, int(3 * k) | 1))
    def anchor(self, P, T):
        idx = zbuffer_visible(P["cam"], P["pts"], T, P["kernel"])
        return dict(P, a_pts=P["pts"][idx], a_int=equalise(P["inten"][idx]))
    def score(self, S, Ts):
        cam, g, b = S["cam"], S["gray"], self.bins
        H, W = g.shape
        li = np.minimum((S["a_int"] * b).astype(int), b - 1)
        out = np.empty(len(Ts))
        for s in range(0, len(Ts), 64):
            u, v, z = project(cam, S["a_pts"], Ts[s:s + 64])
            for j in range(u.shape[0]):
                ok = (z[j] > 0.5) & (u[j] >= 0) & (u[j] <= W - 1) & (v[j] >= 0) & (v[j] <= H - 1)
                gv = cv2.remap(g, u[j][ok].reshape(1, -1), v[j][ok].reshape(1, -1), cv2.INTER_LINEAR)[0] if ok.sum() < 32000 else g[np.rint(v[j][ok]).astype(int), np.rint(u[j][ok]).astype(int)]
                x = gv * b - 0.5; i0 = np.floor(x).astype(int); f = x - i0
                i0c = np.clip(i0, 0, b - 1); i1c = np.clip(i0 + 1, 0, b - 1)
                l = li[ok]
                hist = np.bincount(l * b + i0c, 1 - f, b * b) + np.bincount(l * b + i1c, f, b * b)
                p = hist / max(hist.sum(), 1e-9)
                pl, pi = p.reshape(b, b).sum(1), p.reshape(b, b).sum(0)
                H_j = -np.sum(p[p > 0] * np.log(p[p > 0])); Hl = -np.sum(pl[pl > 0] * np.log(pl[pl > 0])); Hi = -np.sum(pi[pi > 0] * np.log(pi[pi > 0]))
                mi = Hl + Hi - H_j
                out[s + j] = 1.0 - (H_j - mi) / max(H_j, 1e-9)
        return out

class Grad:
    """Oriented gradient agreement: LiDAR outline points (depth + reflectance edges) on the image gradient component
    across the outline, blurred by blur_rel*f, normalised by the image's own 95th percentile, capped at 1."""
    def __init__(self, blur_rel=0.003, name=None):
        self.blur_rel = blur_rel; self.name = name or f"grad(b={blur_rel}f)"
    def prepare(self, frame):
        k = frame.camera.fx / 721.5
        cfg = EdgeScorerConfig(zbuffer_kernel=(int(7 * k) | 1, int(3 * k) | 1))
        self.sc = EdgeScorer(cfg)
        P = self.sc.prepare(frame)
        gx, gy = image_gradients(frame.image, ImageEdgeConfig(blur_px=max(self.blur_rel * frame.camera.fx, 0.8)))
        maps = np.stack([np.abs(gx), np.abs(gy)])
        scale = np.quantile(np.hypot(gx, gy), 0.95) + 1e-6
        P = dataclasses.replace(P, distance=np.minimum(maps / scale, 1.0).astype(np.float32))
        return P
    def anchor(self, P, T):
        return self.sc.anchored(P, T)
    def score(self, S, Ts):
        # reuse edge_alignment's bilinear sampler: exp(-max(d - s,0)/sigma) with d = -value trick is awkward; do it here
        pts, w, ch, _ = self.sc.anchor_arrays(S)
        cam = S.camera; C, H, W = S.distance.shape; flat = S.distance.reshape(-1)
        u, v, z = project(cam, pts, Ts)
        inside = (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1) & (z > 0.1)
        uc = np.clip(u, 0, W - 1.001); vc = np.clip(v, 0, H - 1.001); u0 = uc.astype(int); v0 = vc.astype(int)
        du = uc - u0; dv = vc - v0; i = v0 * W + u0 + ch * H * W
        val = (flat[i] * (1 - du) + flat[i + 1] * du) * (1 - dv) + (flat[i + W] * (1 - du) + flat[i + W + 1] * du) * dv
        val = np.where(inside, val, 0.0)
        return (val @ w) / max(w.sum(), 1e-9)

class Combo:
    def __init__(self, parts, weights, name):
        self.parts, self.w, self.name = parts, weights, name
    def prepare(self, frame):
        return [p.prepare(frame) for p in self.parts]
    def anchor(self, P, T):
        return [p.anchor(q, T) for p, q in zip(self.parts, P)]
    def score(self, S, Ts):
        return sum(w * p.score(s, Ts) for p, s, w in zip(self.parts, S, self.w))

class Multi:
    """Mean over frames of an objective; frame i scored at D @ static @ motion_i, Ts given for frame 0's static."""
    def __init__(self, obj):
        self.obj = obj; self.name = "multi:" + obj.name
    def prepare(self, frames):  # list of (frame, motion)
        return [(self.obj.prepare(f), m) for f, m in frames]
    def anchor(self, P, T):
        return [(self.obj.anchor(p, T @ m), m) for p, m in P]
    def score(self, S, Ts):
        return np.mean([self.obj.score(s, Ts @ m) for s, m in S], axis=0)
