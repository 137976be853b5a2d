import numpy as np
from calib_app.retrieval.sampling import offsets_to_T
from calib_app.geometry.metrics import rre_geodesic_deg, rte_m

LEVELS = ((0.5, 0.025), (0.2, 0.01), (0.08, 0.004), (0.03, 0.0015))

def compass(obj, P, T0, levels=LEVELS, max_moves=25):
    """Compass search over 6 camera-frame offsets, re-anchored at the centre before each move; returns T, evals."""
    T = T0.copy(); n = 0
    for r_deg, t_m in levels:
        steps = np.diag([np.radians(r_deg)] * 3 + [t_m] * 3)
        D = np.concatenate([np.zeros((1, 6)), steps, -steps])
        for _ in range(max_moves):
            S = obj.anchor(P, T)
            cand = offsets_to_T(D) @ T
            s = obj.score(S, cand); n += len(cand)
            k = int(np.argmax(s))
            if k == 0 or s[k] <= s[0] + 1e-9:
                break
            T = cand[k]
    return T, n

def err(T, Tref):
    return float(rre_geodesic_deg(T, Tref)), float(rte_m(T, Tref)) * 100

def starts(n, rot_deg, trans_m, seed):
    rng = np.random.default_rng(seed)
    d = rng.uniform(-1, 1, (n, 6)) * np.array([np.radians(rot_deg)] * 3 + [trans_m] * 3)
    return offsets_to_T(d)
