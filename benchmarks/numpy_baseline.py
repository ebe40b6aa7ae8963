"""A straightforward NumPy implementation of kneejax's method, for the benchmark's comparison column.

Written as a careful scientist would: vectorised over the samples of one trial, a Python loop over
trials, float64 throughout. Same reading of the paper as :mod:`kneejax` (docs: README "How the
paper is read"): Eqs. 10-13 with hard thresholds, the ``"paper"`` correction (heading alignment,
then Eqs. 6-8 as the minimal rotation), Case 2 by ``searchsorted`` of the update indices and slerp,
Eq. 9, and ``R = Rx(FE) Rz(IE) Ry(AA)``. Not used by the library or its tests.
"""

from __future__ import annotations

import numpy as np

G = 9.81


def qmul(p, q):
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def qconj(q):
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def qrot(q, v):
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def two_vectors(a, b):
    """Minimal rotation a -> b; the half-turn about the vertical (x if a is vertical) when opposite."""
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    nb = np.linalg.norm(b, axis=-1, keepdims=True)
    q = np.concatenate([na * nb + np.sum(a * b, -1, keepdims=True), np.cross(a, b)], -1)
    nq = np.linalg.norm(q, axis=-1, keepdims=True)
    deg = nq < 1e-6 * np.maximum(na * nb, 1e-12)
    out = q / np.where(nq > 0, nq, 1.0)
    if np.any(deg):
        ah = a / np.where(na > 0, na, 1.0)
        perp = np.array([0.0, 0, 1]) - ah[..., 2:3] * ah
        perp_x = np.array([1.0, 0, 0]) - ah[..., 0:1] * ah
        perp = np.where(np.linalg.norm(perp, axis=-1, keepdims=True) < 1e-3, perp_x, perp)
        half = np.concatenate([np.zeros_like(na), perp / np.linalg.norm(perp, axis=-1, keepdims=True)], -1)
        out = np.where(deg, half, out)
    return out


def aligned_correction(a, b):
    """Heading alignment about z (horizontal projections), then Eqs. 6-8 on the remaining tilt."""
    pa = a * np.array([1.0, 1.0, 0.0])
    pb = b * np.array([1.0, 1.0, 0.0])
    ok = (np.linalg.norm(pa, axis=-1) > 1e-3) & (np.linalg.norm(pb, axis=-1) > 1e-3)
    h = two_vectors(np.where(ok[:, None], pa, pb), pb)
    h[~ok] = [1.0, 0, 0, 0]
    return qmul(two_vectors(qrot(h, a), b), h)


def slerp(p, q, t):
    c = np.sum(p * q, -1, keepdims=True)
    q = np.where(c < 0, -q, q)
    c = np.abs(c)
    e = q - c * p
    s = np.linalg.norm(e, axis=-1, keepdims=True)
    phi = np.arctan2(s, c)
    tt = t[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(s > 1e-12, np.sin(tt * phi) / s, tt / np.maximum(c, 1e-12))
    return np.cos(tt * phi) * p + ratio * e


def interpolate(measured, update):
    """Case 2: slerp between the previous and the next update, held outside, identity if none."""
    n = len(update)
    idx = np.flatnonzero(update)
    if len(idx) == 0:
        return np.tile([1.0, 0, 0, 0], (n, 1))
    t = np.arange(n)
    k = np.searchsorted(idx, t, side="right")  # idx[k-1] <= t < idx[k]
    prev = idx[np.clip(k - 1, 0, len(idx) - 1)]
    nxt = idx[np.clip(k, 0, len(idx) - 1)]
    span = nxt - prev
    frac = np.where(span > 0, (t - prev) / np.where(span > 0, span, 1), 0.0)
    frac = np.where(t < idx[0], 1.0, np.where(t > idx[-1], 0.0, frac))
    return slerp(measured[prev], measured[nxt], frac)


def anatomical_quat(superior, hinge):
    """q_A/S of Eqs. 1-4 (rows X, Y, Z), by Shepperd's method."""
    x = hinge / np.linalg.norm(hinge)
    y = np.cross(superior, x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    R = np.stack([x, y, z])
    tr = np.trace(R)
    cand = np.array(
        [
            [1 + tr, R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]],
            [R[2, 1] - R[1, 2], 1 + 2 * R[0, 0] - tr, R[0, 1] + R[1, 0], R[0, 2] + R[2, 0]],
            [R[0, 2] - R[2, 0], R[0, 1] + R[1, 0], 1 + 2 * R[1, 1] - tr, R[1, 2] + R[2, 1]],
            [R[1, 0] - R[0, 1], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1], 1 + 2 * R[2, 2] - tr],
        ]
    )
    q = cand[np.argmax([tr, R[0, 0], R[1, 1], R[2, 2]])]
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def angle(a, a0):
    return np.arctan2(np.linalg.norm(np.cross(a, a0), axis=-1), a @ a0)


def estimate_trial(tg, sg, ta, sa, tq, sq, cal, tol=0.02, tilt_max=0.05235987755982988, rate_min=0.5235987755982988, align_min=0.99):  # 3 deg, 30 deg/s
    """FE, IE, AA (degrees, (n, 3)) of one trial; ``cal`` is a dict of float64 arrays."""
    a0t, a0s, nt, ns = cal["a0_thigh"], cal["a0_shank"], cal["n_thigh"], cal["n_shank"]
    # Eqs. 10-13
    # Eq. 10 against gravity as each accelerometer measured it in the still period, |a(0)| (kneejax.criteria)
    dev = np.maximum(np.abs(np.linalg.norm(ta, axis=-1) - np.linalg.norm(a0t)), np.abs(np.linalg.norm(sa, axis=-1) - np.linalg.norm(a0s)))
    tilt = 0.5 * (angle(ta, a0t) + angle(sa, a0s))
    case1a = (dev <= tol * G) & (tilt <= tilt_max)
    rt, rs = np.linalg.norm(tg, axis=-1), np.linalg.norm(sg, axis=-1)
    align = 0.5 * (np.abs(tg @ nt) / np.maximum(rt, 1e-9) + np.abs(sg @ ns) / np.maximum(rs, 1e-9))
    case1b = ~case1a & (np.minimum(rt, rs) >= rate_min) & (align >= align_min)
    update = case1a | case1b
    # Eqs. 6-8 (after heading alignment) and Case 2
    measured = aligned_correction(qrot(sq, ns), qrot(tq, nt))
    corr = interpolate(measured, update)
    # Eq. 9 and the decomposition
    q = qmul(qmul(cal["q_at_t"], qconj(tq)), qmul(corr, qmul(sq, qconj(cal["q_as_s"]))))
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r11 = 1 - 2 * (x * x + z * z)
    r21 = 2 * (y * z + w * x)
    fe = np.arctan2(r21, r11)
    ie = np.arctan2(-r01, np.hypot(r11, r21))
    aa = np.arctan2(r02, r00)
    return np.degrees(np.stack([fe, ie, aa], -1))


def calibration_dict(cal) -> dict:
    """The float64 arrays :func:`estimate_trial` needs, from a :class:`kneejax.Calibration`."""
    a0t, a0s = np.asarray(cal.a0_thigh, float), np.asarray(cal.a0_shank, float)
    nt, ns = np.asarray(cal.n_thigh, float), np.asarray(cal.n_shank, float)
    return {"a0_thigh": a0t, "a0_shank": a0s, "n_thigh": nt, "n_shank": ns,
            "q_at_t": anatomical_quat(a0t / np.linalg.norm(a0t), nt), "q_as_s": anatomical_quat(a0s / np.linalg.norm(a0s), ns)}


def estimate_trials(trials: list[dict], cal: dict) -> list[np.ndarray]:
    """Loop over trials (each a dict of the six signal arrays); returns one (n, 3) array per trial."""
    return [estimate_trial(t["thigh_gyr"], t["shank_gyr"], t["thigh_acc"], t["shank_acc"], t["thigh_quat"], t["shank_quat"], cal) for t in trials]
