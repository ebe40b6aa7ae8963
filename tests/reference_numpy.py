"""A slow, deliberately plain NumPy reading of Vitali et al. (2017), used as a test oracle.

"Method for Estimating Three-Dimensional Knee Rotations Using Two Inertial Measurement Units:
Validation with a Coordinate Measurement Machine", Sensors 17(9):1970. Equation numbers below refer
to that paper (Sections 2.2 and 2.3); the hinge-axis identification follows Seel et al. (2014),
reference [21] of the paper.

This module is an *independent* oracle for the JAX pipeline in ``kneejax``: it does not import
``kneejax`` and re-implements the few quaternion/rotation helpers it needs. It loops per sample
wherever the paper reads per sample, trading speed for obviousness.

Conventions (``docs/CONVENTIONS.md``):

* quaternions scalar-first ``(w, x, y, z)``, Hamilton product; ``q_WS`` maps sensor-frame vectors
  into the sensor's own world frame, and ``quat_to_dcm(q)`` is the DCM ``R_WS/S``;
* world frames z up; accelerometers read ``+g`` along "up" at rest;
* gyroscopes in rad/s, accelerometers in m/s^2; degrees only for the returned joint angles and the
  thresholds that the paper states in degrees;
* ``R_AT/AS = Rx(FE) Rz(IE) Ry(AA)`` (AA applied first, FE last).

Readings of places where the paper is terse (see also the docstrings):

* Eq. 10 is read as a bound on the accelerometer *magnitude* against gravity as the same sensor
  measured it in the still period: ``max(| |a_T| - |a0_T| |, | |a_S| - |a0_S| |) <= 0.02 g`` (the
  sensor-frame ``a`` and the world-frame ``g`` cannot be subtracted as vectors).
* Eq. 13 is read with absolute values: the sign of ``w . n`` depends on the arbitrary sign of the
  hinge axis and on whether the segment rotates in flexion or extension.
* Eq. 6 gives the axis; it is normalised (the paper writes ``k-hat``).
* Case 2 "linear interpolation" of ``C`` is read as interpolation on the rotation group (slerp), so
  the interpolated matrices stay rotations.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

__all__ = [
    "quat_to_dcm",
    "dcm_to_quat",
    "quat_slerp",
    "skew",
    "rot_x",
    "rot_y",
    "rot_z",
    "superior_axis",
    "dominant_axis",
    "hinge_axes_seel",
    "fix_hinge_signs",
    "overall_sign_from_fe",
    "anatomical_frame",
    "hinge_criteria",
    "correction_at",
    "heading_rotation",
    "heading_first_correction",
    "interpolate_corrections",
    "decompose_fe_ie_aa",
    "knee_angles",
    "estimate_reference",
]

# |k| below which Eqs. 6-8 are treated as degenerate (vectors parallel or anti-parallel).
PARALLEL_EPS = 1e-9


# --------------------------------------------------------------------------------------------
# Minimal rotation helpers (written here on purpose: the oracle does not reuse kneejax)
# --------------------------------------------------------------------------------------------


def quat_to_dcm(q) -> np.ndarray:
    """DCM of one unit quaternion ``(w, x, y, z)``: ``v_W = R v_S`` equals ``q (0, v_S) q*``."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def dcm_to_quat(R) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    q = q / np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    return q


def quat_slerp(q0, q1, f: float) -> np.ndarray:
    """Shortest-path spherical interpolation from ``q0`` (f = 0) to ``q1`` (f = 1)."""
    q0 = np.asarray(q0, dtype=float) / np.linalg.norm(q0)
    q1 = np.asarray(q1, dtype=float) / np.linalg.norm(q1)
    d = float(np.dot(q0, q1))
    if d < 0.0:  # q and -q are the same rotation: take the short way round
        q1 = -q1
        d = -d
    d = min(d, 1.0)
    omega = np.arccos(d)
    if omega < 1e-12:
        return q0.copy()
    s = np.sin(omega)
    q = (np.sin((1.0 - f) * omega) / s) * q0 + (np.sin(f * omega) / s) * q1
    return q / np.linalg.norm(q)


def skew(k) -> np.ndarray:
    """Skew-symmetric matrix with ``skew(k) @ v == cross(k, v)``."""
    kx, ky, kz = np.asarray(k, dtype=float)
    return np.array([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])


def rot_x(a: float) -> np.ndarray:
    """Right-handed rotation by ``a`` rad about x."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Right-handed rotation by ``a`` rad about y."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Right-handed rotation by ``a`` rad about z."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


# --------------------------------------------------------------------------------------------
# Section 2.2: segment frames (functional alignment)
# --------------------------------------------------------------------------------------------


def superior_axis(acc_still) -> np.ndarray:
    """Superior axis ``Z_A`` in the sensor frame: unit mean of the still-period accelerometer.

    Section 2.2: "the average acceleration measured during the still period yields a first
    estimate of the ... Z_AS axis (superior-inferior axis)". Accelerometers read +g along "up",
    so the mean points superiorly when the segment is vertical.
    """
    acc_still = np.asarray(acc_still, dtype=float)
    total = np.zeros(3)
    for t in range(acc_still.shape[0]):
        total += acc_still[t]
    return _unit(total / acc_still.shape[0])


def dominant_axis(gyr) -> np.ndarray:
    """Principal eigenvector of ``sum_t w(t) w(t)^T`` (the segment's dominant rotation axis)."""
    gyr = np.asarray(gyr, dtype=float)
    M = np.zeros((3, 3))
    for t in range(gyr.shape[0]):
        M += np.outer(gyr[t], gyr[t])
    vals, vecs = np.linalg.eigh(M)
    return vecs[:, int(np.argmax(vals))]


def _sph_to_vec(phi: float, theta: float) -> np.ndarray:
    # Seel et al. 2014: j = (cos(phi) cos(theta), cos(phi) sin(theta), sin(phi))
    return np.array([np.cos(phi) * np.cos(theta), np.cos(phi) * np.sin(theta), np.sin(phi)])


def _vec_to_sph(v) -> tuple[float, float]:
    v = _unit(v)
    return float(np.arcsin(np.clip(v[2], -1.0, 1.0))), float(np.arctan2(v[1], v[0]))


def _canonical_sign(v: np.ndarray) -> np.ndarray:
    # The Seel cost is even in each axis; for a deterministic output make the largest-magnitude
    # component positive. This carries no meaning: fix_hinge_signs / the overall sign decide later.
    return v if v[int(np.argmax(np.abs(v)))] >= 0 else -v


def hinge_axes_seel(gyr_thigh, gyr_shank) -> tuple[np.ndarray, np.ndarray]:
    """Hinge axis of each segment in its sensor frame, after Seel et al. (2014), ref. [21].

    Minimises ``sum_t (|w_T(t) x j_T| - |w_S(t) x j_S|)^2`` over unit ``j_T, j_S`` written in
    spherical coordinates, with ``scipy.optimize.least_squares`` from several starting points
    (each segment's dominant rotation axis, and pairs of sensor axes), keeping the lowest cost.

    The result is only defined up to the sign of each axis; it is returned "unsigned" (with the
    largest-magnitude component made positive, for determinism).
    """
    wT = np.asarray(gyr_thigh, dtype=float)
    wS = np.asarray(gyr_shank, dtype=float)

    def residuals(x):
        jT = _sph_to_vec(x[0], x[1])
        jS = _sph_to_vec(x[2], x[3])
        # e(t) = |w_T(t) x j_T| - |w_S(t) x j_S| for all t at once (the optimiser calls this often)
        return np.linalg.norm(np.cross(wT, jT), axis=1) - np.linalg.norm(np.cross(wS, jS), axis=1)

    dT = dominant_axis(wT)
    dS = dominant_axis(wS)
    axes = [np.eye(3)[i] for i in range(3)]
    starts = [(dT, dS)]
    starts += [(dT, a) for a in axes]
    starts += [(a, dS) for a in axes]
    starts += [(a, b) for a in axes for b in axes]

    best_cost, best_x = np.inf, None
    for jT0, jS0 in starts:
        x0 = np.array([*_vec_to_sph(jT0), *_vec_to_sph(jS0)])
        sol = least_squares(residuals, x0, method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=2000)
        if sol.cost < best_cost:
            best_cost, best_x = sol.cost, sol.x
    jT = _unit(_sph_to_vec(best_x[0], best_x[1]))
    jS = _unit(_sph_to_vec(best_x[2], best_x[3]))
    return _canonical_sign(jT), _canonical_sign(jS)


def fix_hinge_signs(n_T, n_S, quat_thigh_cal, quat_shank_cal) -> tuple[np.ndarray, np.ndarray]:
    """Relative sign of the two hinge axes; returns ``(n_T, n_S)`` with ``n_S`` possibly negated.

    Both world frames share the vertical (z up), so the vertical components of ``R_WT/T n_T`` and
    ``R_WS/S n_S`` agree when the signs agree. ``n_S`` is negated when
    ``sum_t z(R_WT/T n_T) z(R_WS/S n_S) < 0`` over the calibration-movement samples.
    """
    n_T = _unit(n_T)
    n_S = _unit(n_S)
    qT = np.asarray(quat_thigh_cal, dtype=float)
    qS = np.asarray(quat_shank_cal, dtype=float)
    score = 0.0
    for t in range(qT.shape[0]):
        zT = (quat_to_dcm(qT[t]) @ n_T)[2]
        zS = (quat_to_dcm(qS[t]) @ n_S)[2]
        score += zT * zS
    if score < 0.0:
        n_S = -n_S
    return n_T, n_S


def overall_sign_from_fe(fe_deg_during_cal) -> int:
    """+1 if the mean FE over the calibration movement is >= 0, else -1 ("flexion positive").

    Negating both hinge axes maps ``R_A`` to ``diag(-1, -1, 1) R_A`` (X and Y = Z x X flip), and
    ``D Rx(a) Rz(b) Ry(c) D = Rx(-a) Rz(b) Ry(-c)``: FE and AA change sign, IE does not.
    """
    return 1 if float(np.mean(np.asarray(fe_deg_during_cal, dtype=float))) >= 0.0 else -1


def anatomical_frame(superior, hinge) -> np.ndarray:
    """``R_A/sensor`` (rows X, Y, Z in sensor coordinates), Eqs. 1-4.

    X = hinge (medial-lateral), Y = normalize(Z x X) (Eq. 1), Z = X x Y (Eq. 2), R = [X; Y; Z]
    (Eqs. 3, 4).
    """
    X = _unit(hinge)
    Z0 = _unit(superior)
    Y = _unit(np.cross(Z0, X))  # Eq. 1
    Z = np.cross(X, Y)  # Eq. 2 (re-orthogonalised superior axis)
    return np.vstack([X, Y, Z])  # Eqs. 3 / 4


# --------------------------------------------------------------------------------------------
# Section 2.3: hinge criteria (Eqs. 10-13)
# --------------------------------------------------------------------------------------------


def _angle_deg(a, b) -> float:
    c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def hinge_criteria(
    thigh_acc,
    shank_acc,
    thigh_gyr,
    shank_gyr,
    a0_T,
    a0_S,
    n_T,
    n_S,
    acc_tol_g: float = 0.02,
    tilt_max_deg: float = 3.0,
    rate_min_dps: float = 30.0,
    align_min: float = 0.99,
    g: float = 9.81,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample Case 1a (stationary hinge) and Case 1b (rotating hinge) flags.

    * Eq. 10: ``max(| |a_T| - |a0_T| |, | |a_S| - |a0_S| |) <= acc_tol_g * g`` (gravity's magnitude
      as each accelerometer measured it in the still period);
    * Eq. 11: ``mean(angle(a_T, a0_T), angle(a_S, a0_S)) <= tilt_max_deg``;
    * Case 1a = Eq. 10 and Eq. 11;
    * Eq. 12: ``min(|w_T|, |w_S|) >= rate_min_dps`` (gyros in rad/s, threshold in deg/s);
    * Eq. 13: ``mean(|w_T . n_T| / |w_T|, |w_S . n_S| / |w_S|) > align_min`` (absolute values;
      a zero rate counts as ratio 0);
    * Case 1b = (not Case 1a) and Eq. 12 and Eq. 13.
    """
    aT = np.asarray(thigh_acc, dtype=float)
    aS = np.asarray(shank_acc, dtype=float)
    wT = np.asarray(thigh_gyr, dtype=float)
    wS = np.asarray(shank_gyr, dtype=float)
    a0_T = np.asarray(a0_T, dtype=float)
    a0_S = np.asarray(a0_S, dtype=float)
    n_T = _unit(n_T)
    n_S = _unit(n_S)
    rate_min = np.radians(rate_min_dps)
    N = aT.shape[0]
    case1a = np.zeros(N, dtype=bool)
    case1b = np.zeros(N, dtype=bool)
    for t in range(N):
        # Eq. 10
        # gravity as each accelerometer measured it in the still period, |a(0)|
        dev = max(abs(np.linalg.norm(aT[t]) - np.linalg.norm(a0_T)), abs(np.linalg.norm(aS[t]) - np.linalg.norm(a0_S)))
        eq10 = dev <= acc_tol_g * g
        # Eq. 11
        tilt = 0.5 * (_angle_deg(aT[t], a0_T) + _angle_deg(aS[t], a0_S))
        eq11 = tilt <= tilt_max_deg
        case1a[t] = eq10 and eq11
        # Eq. 12
        rT = np.linalg.norm(wT[t])
        rS = np.linalg.norm(wS[t])
        eq12 = min(rT, rS) >= rate_min
        # Eq. 13 (absolute values)
        alT = abs(np.dot(wT[t], n_T)) / rT if rT > 0 else 0.0
        alS = abs(np.dot(wS[t], n_S)) / rS if rS > 0 else 0.0
        eq13 = 0.5 * (alT + alS) > align_min
        case1b[t] = (not case1a[t]) and eq12 and eq13
    return case1a, case1b


# --------------------------------------------------------------------------------------------
# Section 2.3: correction DCM (Eqs. 6-8) and Case 2 interpolation
# --------------------------------------------------------------------------------------------


def correction_at(q_T, q_S, n_T, n_S) -> np.ndarray:
    """``C_WT/WS`` at one sample from the hinge constraint, Eqs. 6-8.

    ``a = R_WS/S n_S``, ``b = R_WT/T n_T``; Eq. 6: ``k = a x b`` (normalised); Eq. 7:
    ``theta = arccos(a . b)``; Eq. 8: ``C = I + sin(theta) K + (1 - cos(theta)) K^2``. ``C`` maps
    WS coordinates to WT coordinates and ``C a = b``.

    Degenerate cases (``|a x b| < PARALLEL_EPS``): aligned (``a . b > 0``) gives ``C = I``; opposite
    gives a rotation by pi about the axis perpendicular to ``a`` that is closest to world z,
    ``normalize(z - (z . a) a)`` (for a horizontal hinge that is the vertical, i.e. a pure heading
    flip), or about world x if ``a`` is vertical.
    """
    a = _unit(quat_to_dcm(q_S) @ _unit(n_S))
    b = _unit(quat_to_dcm(q_T) @ _unit(n_T))
    return _rotation_a_to_b(a, b)


def _rotation_a_to_b(a, b) -> np.ndarray:
    """The minimal rotation carrying unit ``a`` onto unit ``b``: Eq. 6 axis, Eq. 7 angle, Eq. 8 DCM."""
    k = np.cross(a, b)  # Eq. 6
    s = np.linalg.norm(k)
    d = float(np.clip(np.dot(a, b), -1.0, 1.0))
    if s < PARALLEL_EPS:
        if d > 0:
            return np.eye(3)
        z = np.array([0.0, 0.0, 1.0])
        axis = z - np.dot(z, a) * a
        if np.linalg.norm(axis) < 1e-6:
            axis = np.array([1.0, 0.0, 0.0]) - a[0] * a
        K = skew(_unit(axis))
        return np.eye(3) + 2.0 * (K @ K)
    K = skew(k / s)
    th = np.arccos(d)  # Eq. 7
    return np.eye(3) + np.sin(th) * K + (1.0 - np.cos(th)) * (K @ K)  # Eq. 8


def heading_rotation(a, b) -> np.ndarray:
    """Rotation about world z carrying the horizontal projection of ``a`` onto that of ``b``."""
    pa = np.array([a[0], a[1], 0.0])
    pb = np.array([b[0], b[1], 0.0])
    if np.linalg.norm(pa) < 1e-3 or np.linalg.norm(pb) < 1e-3:
        return np.eye(3)
    psi = np.arctan2(pb[1], pb[0]) - np.arctan2(pa[1], pa[0])
    return rot_z(psi)


def heading_first_correction(q_T, q_S, n_T, n_S) -> np.ndarray:
    """The ``"paper"`` reading of Eqs. 6-8 at one sample: align the headings, then Eqs. 6-8.

    ``H`` turns the horizontal projection of ``a = R_WS/S n_S`` onto that of ``b = R_WT/T n_T``
    about world z; the minimal rotation (Eqs. 6-8) then carries ``H a`` onto ``b``:
    ``C = R(H a -> b) H``.
    """
    a = _unit(quat_to_dcm(q_S) @ _unit(n_S))
    b = _unit(quat_to_dcm(q_T) @ _unit(n_T))
    H = heading_rotation(a, b)
    return _rotation_a_to_b(H @ a, b) @ H


def interpolate_corrections(C_updates, update_mask) -> np.ndarray:
    """Case 2: ``C`` at every sample from the corrections at the update samples.

    ``update_mask`` is (N,) bool. ``C_updates`` is either (N, 3, 3) (only the rows where the mask
    is set are read) or (K, 3, 3) with K = number of updates, in time order. Between consecutive
    updates ``i < t < j`` the rotation is slerped from ``C_i`` to ``C_j`` with fraction
    ``(t - i) / (j - i)``; before the first update and after the last it is held; with no update
    it is the identity everywhere.
    """
    mask = np.asarray(update_mask, dtype=bool)
    Cu = np.asarray(C_updates, dtype=float)
    N = mask.shape[0]
    idx = [t for t in range(N) if mask[t]]
    out = np.empty((N, 3, 3))
    if len(idx) == 0:
        for t in range(N):
            out[t] = np.eye(3)
        return out
    if Cu.shape[0] == N:
        C_at = {i: Cu[i] for i in idx}
    elif Cu.shape[0] == len(idx):
        C_at = {i: Cu[m] for m, i in enumerate(idx)}
    else:
        raise ValueError("C_updates must have N rows or one row per update")
    q_at = {i: dcm_to_quat(C_at[i]) for i in idx}

    first, last = idx[0], idx[-1]
    prev = None
    nxt_pos = 0
    for t in range(N):
        if mask[t]:
            out[t] = C_at[t]
            prev = t
            nxt_pos += 1
            continue
        if t < first:
            out[t] = C_at[first]
        elif t > last:
            out[t] = C_at[last]
        else:
            i, j = prev, idx[nxt_pos]
            f = (t - i) / (j - i)
            out[t] = quat_to_dcm(quat_slerp(q_at[i], q_at[j], f))
    return out


# --------------------------------------------------------------------------------------------
# Eqs. 5 / 9 and the decomposition Rx(FE) Rz(IE) Ry(AA)
# --------------------------------------------------------------------------------------------


def decompose_fe_ie_aa(R) -> np.ndarray:
    """(FE, IE, AA) in rad with ``R = Rx(FE) Rz(IE) Ry(AA)``.

    Multiplying out (c = cos, s = sin; a = FE, b = IE, c = AA):

        R = [[ cb cc,             -sb,    cb sc            ],
             [ ca sb cc + sa sc,   ca cb, ca sb sc - sa cc ],
             [ sa sb cc - ca sc,   sa cb, sa sb sc + ca cc ]]

    so IE = asin(-R[0,1]), FE = atan2(R[2,1], R[1,1]), AA = atan2(R[0,2], R[0,0]) (|IE| < 90 deg).
    """
    R = np.asarray(R, dtype=float)
    ie = np.arcsin(np.clip(-R[0, 1], -1.0, 1.0))
    fe = np.arctan2(R[2, 1], R[1, 1])
    aa = np.arctan2(R[0, 2], R[0, 0])
    return np.array([fe, ie, aa])


def knee_angles(q_T, q_S, R_AT_T, R_AS_S, C) -> np.ndarray:
    """(N, 3) [FE, IE, AA] in degrees from Eq. 9 (Eq. 5 when ``C`` is the identity).

    ``R_AT/AS = R_AT/T R_T/WT C_WT/WS R_WS/S R_S/AS`` with ``R_T/WT = R_WT/T^T`` and
    ``R_S/AS = R_AS/S^T``. ``C`` is (N, 3, 3) or a single (3, 3) used at every sample.
    """
    qT = np.asarray(q_T, dtype=float)
    qS = np.asarray(q_S, dtype=float)
    R_AT_T = np.asarray(R_AT_T, dtype=float)
    R_AS_S = np.asarray(R_AS_S, dtype=float)
    C = np.asarray(C, dtype=float)
    N = qT.shape[0]
    out = np.empty((N, 3))
    for t in range(N):
        Ct = C if C.ndim == 2 else C[t]
        R_WT_T = quat_to_dcm(qT[t])
        R_WS_S = quat_to_dcm(qS[t])
        R = R_AT_T @ R_WT_T.T @ Ct @ R_WS_S @ R_AS_S.T  # Eq. 9
        out[t] = np.degrees(decompose_fe_ie_aa(R))
    return out


# --------------------------------------------------------------------------------------------
# The whole method on one session (NPZ contract of docs/CONVENTIONS.md)
# --------------------------------------------------------------------------------------------


def _run_with_axes(s, sup_T, sup_S, a0_T, a0_S, n_T, n_S, crit_kw, correction="paper"):
    R_AT_T = anatomical_frame(sup_T, n_T)  # Eq. 4
    R_AS_S = anatomical_frame(sup_S, n_S)  # Eq. 3
    case1a, case1b = hinge_criteria(
        s["thigh_acc"], s["shank_acc"], s["thigh_gyr"], s["shank_gyr"], a0_T, a0_S, n_T, n_S, **crit_kw
    )
    update = case1a | case1b
    qT, qS = s["thigh_quat"], s["shank_quat"]
    N = qT.shape[0]
    at = heading_first_correction if correction == "paper" else correction_at
    C_upd = np.empty((N, 3, 3))
    for t in range(N):
        C_upd[t] = at(qT[t], qS[t], n_T, n_S) if update[t] else np.eye(3)  # Eqs. 6-8
    C = interpolate_corrections(C_upd, update)  # Case 2
    angles = knee_angles(qT, qS, R_AT_T, R_AS_S, C)  # Eq. 9
    return dict(
        angles_deg=angles,
        case1a=case1a,
        case1b=case1b,
        update=update,
        n_T=n_T,
        n_S=n_S,
        R_AT_T=R_AT_T,
        R_AS_S=R_AS_S,
        C=C,
    )


def estimate_reference(session: dict, correction: str = "paper", **criteria_kwargs) -> dict:
    """Run the whole method on a session dict (keys as in ``docs/CONVENTIONS.md``).

    1. ``still`` -> superior axes (unit mean acceleration) and ``a0`` (mean acceleration, Eq. 11);
    2. ``hinge_cal`` -> hinge axes (Seel et al.), relative sign from the shared vertical, Eqs. 1-4;
    3. Eqs. 10-13 per sample, corrections (Eqs. 6-8) at update samples, Case 2 interpolation,
       angles (Eq. 9);
    4. overall sign: if the mean corrected FE over ``hinge_cal`` is negative, both hinge axes are
       negated and steps 2-3 are rerun (this flips FE and AA and leaves C and the flags unchanged).

    ``correction`` is ``"paper"`` (:func:`heading_first_correction`) or ``"absolute"`` (Eqs. 6-8
    literally, :func:`correction_at`). ``criteria_kwargs`` are passed to
    :func:`hinge_criteria` (thresholds, ``g``).
    Returns ``angles_deg`` (N, 3) [FE, IE, AA], ``angles_uncorrected_deg`` (Eq. 5), ``case1a``,
    ``case1b``, ``update``, ``n_T``, ``n_S``, ``R_AT_T``, ``R_AS_S`` and the per-sample ``C``.
    """
    s = {k: np.asarray(v) for k, v in session.items()}
    for key in ("thigh_acc", "shank_acc", "thigh_gyr", "shank_gyr", "thigh_quat", "shank_quat"):
        s[key] = np.asarray(s[key], dtype=float)
    s0, s1 = (int(v) for v in s["still"])
    c0, c1 = (int(v) for v in s["hinge_cal"])

    # Section 2.2: still period -> superior axes; a(0) of Eq. 11
    sup_T = superior_axis(s["thigh_acc"][s0:s1])
    sup_S = superior_axis(s["shank_acc"][s0:s1])
    a0_T = np.mean(s["thigh_acc"][s0:s1], axis=0)
    a0_S = np.mean(s["shank_acc"][s0:s1], axis=0)

    # Section 2.2: hinge calibration movement -> hinge axes (Seel et al. [21]), relative sign
    n_T, n_S = hinge_axes_seel(s["thigh_gyr"][c0:c1], s["shank_gyr"][c0:c1])
    n_T, n_S = fix_hinge_signs(n_T, n_S, s["thigh_quat"][c0:c1], s["shank_quat"][c0:c1])

    res = _run_with_axes(s, sup_T, sup_S, a0_T, a0_S, n_T, n_S, criteria_kwargs, correction)
    # overall sign: flexion positive during the calibration movement
    if overall_sign_from_fe(res["angles_deg"][c0:c1, 0]) < 0:
        res = _run_with_axes(s, sup_T, sup_S, a0_T, a0_S, -n_T, -n_S, criteria_kwargs, correction)

    res["angles_uncorrected_deg"] = knee_angles(
        s["thigh_quat"], s["shank_quat"], res["R_AT_T"], res["R_AS_S"], np.eye(3)
    )  # Eq. 5
    return res
