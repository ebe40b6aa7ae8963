"""Tests of the plain-NumPy oracle ``tests/reference_numpy.py`` (Vitali et al. 2017).

Hand-worked cases for each equation, plus one end-to-end synthetic hinge session built here from
scratch (with scipy's ``Rotation``, not with the oracle's helpers): random sensor mountings, a
hinge knee flexing, a thigh that turns about the vertical and tilts, a non-hinge interval with
IE/AA, and IMU world frames that differ by a 150 deg heading offset plus slow drift.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation as Rot

try:  # tests/ on sys.path (pytest's default rootdir-relative import)
    import reference_numpy as ref
except ImportError:  # tests/ imported as a package
    from tests import reference_numpy as ref

G = 9.81
DEG = np.pi / 180.0


def _q(R) -> np.ndarray:
    """Scalar-first quaternion of a matrix (scipy is scalar-last by default)."""
    x, y, z, w = Rot.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def _angle_deg(R) -> float:
    return float(np.degrees(np.linalg.norm(Rot.from_matrix(R).as_rotvec())))


# ---------------------------------------------------------------------------------------------
# Quaternion helpers and the Rx(FE) Rz(IE) Ry(AA) decomposition
# ---------------------------------------------------------------------------------------------


def test_quat_to_dcm_matches_scipy_scalar_first():
    rng = np.random.default_rng(0)
    for R in Rot.random(20, random_state=rng):
        x, y, z, w = R.as_quat()
        np.testing.assert_allclose(ref.quat_to_dcm([w, x, y, z]), R.as_matrix(), atol=1e-12)
        # q and -q are the same rotation
        np.testing.assert_allclose(ref.quat_to_dcm([-w, -x, -y, -z]), R.as_matrix(), atol=1e-12)
        np.testing.assert_allclose(ref.quat_to_dcm(ref.dcm_to_quat(R.as_matrix())), R.as_matrix(), atol=1e-12)


def test_quat_to_dcm_rotates_sensor_into_world():
    # 90 deg about z: the sensor x axis points along world y
    q = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
    np.testing.assert_allclose(ref.quat_to_dcm(q) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize(
    "fe,ie,aa",
    [(0.0, 0.0, 0.0), (30.0, 0.0, 0.0), (0.0, 20.0, 0.0), (0.0, 0.0, -15.0), (60.0, -10.0, 5.0), (-20.0, 45.0, 100.0),
     (120.0, 80.0, -170.0)],
)
def test_decomposition_round_trip(fe, ie, aa):
    a, b, c = np.radians([fe, ie, aa])
    R = ref.rot_x(a) @ ref.rot_z(b) @ ref.rot_y(c)
    # independent construction: intrinsic X, then Z, then Y
    np.testing.assert_allclose(R, Rot.from_euler("XZY", [a, b, c]).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(np.degrees(ref.decompose_fe_ie_aa(R)), [fe, ie, aa], atol=1e-9)


def test_knee_angles_eq9_hand_case():
    # identical world frames, sensor = anatomical frame on the thigh; shank sensor = anatomical shank
    truth = np.array([[40.0, 10.0, -5.0], [0.0, 0.0, 0.0]])
    qT = np.array([_q(np.eye(3))] * 2)
    qS = np.array([_q(Rot.from_euler("XZY", np.radians(t)).as_matrix()) for t in truth])
    ang = ref.knee_angles(qT, qS, np.eye(3), np.eye(3), np.eye(3))
    np.testing.assert_allclose(ang, truth, atol=1e-9)
    # a correction C = Rz(psi) with the shank world rotated by -psi undoes the offset
    psi = 150 * DEG
    qS_off = np.array([_q(ref.rot_z(-psi) @ ref.quat_to_dcm(q)) for q in qS])
    C = np.array([ref.rot_z(psi)] * 2)
    np.testing.assert_allclose(ref.knee_angles(qT, qS_off, np.eye(3), np.eye(3), C), truth, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# Eqs. 1-4
# ---------------------------------------------------------------------------------------------


def test_anatomical_frame_hand_cases():
    np.testing.assert_allclose(ref.anatomical_frame([0, 0, 1], [1, 0, 0]), np.eye(3), atol=1e-12)
    # hinge along sensor y, superior along sensor z: Y = z x y = -x
    R = ref.anatomical_frame([0, 0, 2.0], [0, 1, 0])
    np.testing.assert_allclose(R, [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-12)
    # a superior axis that is not perpendicular to the hinge is re-orthogonalised (Eq. 2)
    R = ref.anatomical_frame([0.1, 0.0, 1.0], [1, 0, 0])
    np.testing.assert_allclose(R, np.eye(3), atol=1e-12)


def test_anatomical_frame_is_right_handed_with_x_hinge():
    rng = np.random.default_rng(1)
    for _ in range(50):
        hinge = rng.normal(size=3)
        sup = rng.normal(size=3)
        R = ref.anatomical_frame(sup, hinge)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(R[0], hinge / np.linalg.norm(hinge), atol=1e-12)
        # Z stays in the half-space of the measured superior axis and in the plane of (sup, hinge)
        assert R[2] @ sup > 0
        assert abs(np.linalg.det(np.vstack([R[2], sup, hinge]))) < 1e-10


def test_superior_axis_is_unit_mean():
    acc = np.array([[0.0, 0.1, 9.8], [0.0, -0.1, 9.82], [0.2, 0.0, 9.81]])
    m = acc.mean(axis=0)
    np.testing.assert_allclose(ref.superior_axis(acc), m / np.linalg.norm(m), atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Eqs. 6-8
# ---------------------------------------------------------------------------------------------

I4 = np.array([1.0, 0.0, 0.0, 0.0])


def test_correction_90_deg_about_z():
    # shank world sees the hinge along x, thigh world along y: C = Rz(90 deg)
    C = ref.correction_at(I4, I4, [0, 1, 0], [1, 0, 0])
    np.testing.assert_allclose(C, ref.rot_z(np.pi / 2), atol=1e-12)
    np.testing.assert_allclose(C @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_correction_uses_the_orientations():
    # R_WS/S = Rz(30 deg), n_S = x -> a = Rz(30) x; R_WT/T = I, n_T = y: C = Rz(60 deg)
    qS = _q(ref.rot_z(30 * DEG))
    C = ref.correction_at(I4, qS, [0, 1, 0], [1, 0, 0])
    np.testing.assert_allclose(C, ref.rot_z(60 * DEG), atol=1e-12)


def test_correction_aligned_is_identity():
    np.testing.assert_allclose(ref.correction_at(I4, I4, [0.3, -0.2, 0.9], [0.3, -0.2, 0.9]), np.eye(3), atol=1e-12)


def test_correction_opposite_horizontal_is_heading_flip():
    C = ref.correction_at(I4, I4, [-1, 0, 0], [1, 0, 0])
    np.testing.assert_allclose(C, ref.rot_z(np.pi), atol=1e-12)
    np.testing.assert_allclose(C @ [1, 0, 0], [-1, 0, 0], atol=1e-12)


def test_correction_opposite_tilted_and_vertical():
    a = np.array([np.cos(0.3), 0.0, np.sin(0.3)])
    C = ref.correction_at(I4, I4, -a, a)
    np.testing.assert_allclose(C @ a, -a, atol=1e-12)
    np.testing.assert_allclose(C @ C.T, np.eye(3), atol=1e-12)
    C = ref.correction_at(I4, I4, [0, 0, -1], [0, 0, 1])
    np.testing.assert_allclose(C, ref.rot_x(np.pi), atol=1e-12)


def test_correction_general_is_minimal_rotation():
    rng = np.random.default_rng(2)
    for _ in range(30):
        qT, qS = (_q(R) for R in Rot.random(2, random_state=rng).as_matrix())
        nT, nS = (v / np.linalg.norm(v) for v in rng.normal(size=(2, 3)))
        a = ref.quat_to_dcm(qS) @ nS
        b = ref.quat_to_dcm(qT) @ nT
        C = ref.correction_at(qT, qS, nT, nS)
        np.testing.assert_allclose(C @ a, b, atol=1e-10)
        np.testing.assert_allclose(C @ C.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(C) == pytest.approx(1.0)
        # rotation angle equals the angle between a and b (Eq. 7), axis along a x b (Eq. 6)
        rv = Rot.from_matrix(C).as_rotvec()
        assert np.linalg.norm(rv) == pytest.approx(np.arccos(np.clip(a @ b, -1, 1)), abs=1e-9)
        np.testing.assert_allclose(np.cross(rv, np.cross(a, b)), 0.0, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# Case 2 interpolation
# ---------------------------------------------------------------------------------------------


def test_interpolation_midpoint_about_z():
    N = 11
    mask = np.zeros(N, dtype=bool)
    mask[[2, 8]] = True
    Cu = np.array([np.eye(3)] * N)
    Cu[8] = ref.rot_z(np.pi / 2)
    C = ref.interpolate_corrections(Cu, mask)
    np.testing.assert_allclose(C[5], ref.rot_z(np.pi / 4), atol=1e-12)  # midpoint
    np.testing.assert_allclose(C[4], ref.rot_z(np.pi / 2 * 2 / 6), atol=1e-12)
    for t in (0, 1, 2):  # held before the first update
        np.testing.assert_allclose(C[t], np.eye(3), atol=1e-12)
    for t in (8, 9, 10):  # held after the last update
        np.testing.assert_allclose(C[t], ref.rot_z(np.pi / 2), atol=1e-12)
    # compact form (one row per update) gives the same
    np.testing.assert_allclose(ref.interpolate_corrections(Cu[mask], mask), C, atol=1e-14)


def test_interpolation_midpoint_general_rotations():
    rng = np.random.default_rng(3)
    Ci, Cj = Rot.random(2, random_state=rng).as_matrix()
    mask = np.array([True, False, False, False, True])
    C = ref.interpolate_corrections(np.array([Ci, Cj]), mask)
    rel = Rot.from_matrix(Ci.T @ Cj).as_rotvec()
    for t, f in ((1, 0.25), (2, 0.5), (3, 0.75)):
        expected = Ci @ Rot.from_rotvec(f * rel).as_matrix()
        np.testing.assert_allclose(C[t], expected, atol=1e-10)


def test_interpolation_without_updates_is_identity():
    C = ref.interpolate_corrections(np.zeros((0, 3, 3)), np.zeros(4, dtype=bool))
    np.testing.assert_allclose(C, np.array([np.eye(3)] * 4))


# ---------------------------------------------------------------------------------------------
# Eqs. 10-13
# ---------------------------------------------------------------------------------------------


def _crit(aT, aS, wT, wS, nT=(1.0, 0, 0), nS=(1.0, 0, 0)):
    a0 = np.array([0.0, 0.0, G])
    c1a, c1b = ref.hinge_criteria(
        np.atleast_2d(aT), np.atleast_2d(aS), np.atleast_2d(wT), np.atleast_2d(wS), a0, a0, nT, nS
    )
    return bool(c1a[0]), bool(c1b[0])


UP = np.array([0.0, 0.0, G])
W0 = np.zeros(3)


def _tilted(deg):
    return G * np.array([np.sin(deg * DEG), 0.0, np.cos(deg * DEG)])


def _rate(dps, align=1.0, n=(1.0, 0, 0)):
    n = np.asarray(n, dtype=float)
    perp = np.cross(n, [0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.cross(n, [1.0, 0, 0])
    perp /= np.linalg.norm(perp)
    return dps * DEG * (align * n + np.sqrt(1 - align**2) * perp)


def test_eq10_acceleration_magnitude():
    assert _crit(UP, UP, W0, W0) == (True, False)
    assert _crit(1.019 * UP, UP, W0, W0)[0]
    assert not _crit(1.021 * UP, UP, W0, W0)[0]
    assert _crit(UP, 0.981 * UP, W0, W0)[0]
    assert not _crit(UP, 0.979 * UP, W0, W0)[0]  # the max of the two segments counts


def test_eq11_tilt_mean():
    assert _crit(_tilted(2.9), _tilted(2.9), W0, W0)[0]
    assert not _crit(_tilted(3.1), _tilted(3.1), W0, W0)[0]
    assert _crit(_tilted(5.5), _tilted(0.3), W0, W0)[0]  # mean 2.9
    assert not _crit(_tilted(5.9), _tilted(0.3), W0, W0)[0]  # mean 3.1


def test_eq12_rate_minimum():
    aT = _tilted(30)  # not stationary-vertical, so Case 1a does not mask Case 1b
    assert _crit(aT, aT, _rate(31), _rate(40)) == (False, True)
    assert _crit(aT, aT, _rate(29), _rate(40)) == (False, False)
    assert _crit(aT, aT, _rate(40), _rate(29)) == (False, False)


def test_eq13_alignment_mean_with_absolute_values():
    aT = _tilted(30)
    assert _crit(aT, aT, _rate(50, 0.995), _rate(50, 0.995))[1]
    assert not _crit(aT, aT, _rate(50, 0.985), _rate(50, 0.985))[1]
    assert _crit(aT, aT, _rate(50, 1.0), _rate(50, 0.985))[1]  # mean 0.9925
    assert not _crit(aT, aT, _rate(50, 1.0), _rate(50, 0.975))[1]  # mean 0.9875
    # thigh and shank rotating in opposite senses about the hinge, and a hinge axis of either sign
    assert _crit(aT, aT, _rate(50), -_rate(50))[1]
    assert _crit(aT, aT, _rate(50), _rate(50), nS=(-1.0, 0, 0))[1]
    # the axis must be the segment's own hinge axis
    assert not _crit(aT, aT, _rate(50), _rate(50), nT=(0, 1.0, 0))[1]


def test_case1b_excludes_case1a():
    # stationary-vertical accelerometers *and* hinge-like rotation: Case 1a only
    assert _crit(UP, UP, _rate(50), _rate(50)) == (True, False)


def test_zero_rate_is_not_case1b():
    a = _tilted(30)
    assert _crit(a, a, W0, W0) == (False, False)


# ---------------------------------------------------------------------------------------------
# Signs
# ---------------------------------------------------------------------------------------------


def test_fix_hinge_signs_from_shared_vertical():
    rng = np.random.default_rng(4)
    R_T_AT = Rot.random(random_state=rng).as_matrix()  # thigh sensor mounting (sensor <- anatomical)
    R_S_AS = Rot.random(random_state=rng).as_matrix()
    nT = R_T_AT @ [1.0, 0, 0]
    nS = R_S_AS @ [1.0, 0, 0]
    qT, qS = [], []
    for k in range(20):
        R_W_A = Rot.from_euler("ZXY", [0.3 * k, 0.1 * k, 0.4 * np.sin(k)]).as_matrix()  # tilted hinge
        qT.append(_q(ref.rot_z(0.2) @ R_W_A @ R_T_AT.T))
        qS.append(_q(ref.rot_z(2.6) @ R_W_A @ R_S_AS.T))  # other heading, same vertical
    out = ref.fix_hinge_signs(nT, -nS, qT, qS)
    np.testing.assert_allclose(out[0], nT, atol=1e-12)
    np.testing.assert_allclose(out[1], nS, atol=1e-12)
    out = ref.fix_hinge_signs(nT, nS, qT, qS)
    np.testing.assert_allclose(out[1], nS, atol=1e-12)


def test_overall_sign_from_fe():
    assert ref.overall_sign_from_fe([10.0, 20.0, -5.0]) == 1
    assert ref.overall_sign_from_fe([0.0, 0.0]) == 1
    assert ref.overall_sign_from_fe([-10.0, 2.0]) == -1


def test_flipping_both_axes_flips_fe_and_aa():
    rng = np.random.default_rng(5)
    D = np.diag([-1.0, -1.0, 1.0])
    for _ in range(10):
        fe, ie, aa = rng.uniform(-60, 60, 3) * DEG
        R = ref.rot_x(fe) @ ref.rot_z(ie) @ ref.rot_y(aa)
        np.testing.assert_allclose(ref.decompose_fe_ie_aa(D @ R @ D), [-fe, ie, -aa], atol=1e-12)


# ---------------------------------------------------------------------------------------------
# End-to-end synthetic hinge session
# ---------------------------------------------------------------------------------------------

FS = 100.0
DURATION = 40.0
STILL = (0.0, 3.0)
CAL = (3.0, 13.0)
NONHINGE_CORE = (24.0, 28.0)


def _win(t, t0, t1):
    """sin^2 bump on [t0, t1] (zero value and slope at both ends)."""
    tau = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return np.sin(np.pi * tau) ** 2


def _ramp(t, t0, t1):
    """Smooth 0 -> 1 ramp on [t0, t1] with zero slope at both ends."""
    tau = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return tau - np.sin(2 * np.pi * tau) / (2 * np.pi)


def _swings(t, t0, amp_deg, n=4, period=1.75):
    inside = (t >= t0) & (t < t0 + n * period)
    return np.where(inside, amp_deg * np.sin(np.pi * (t - t0) / period) ** 2, 0.0)


def _segment_angles(t):
    """Thigh (yaw, flexion, abduction) in the world and knee (FE, IE, AA), in degrees."""
    t = np.asarray(t, dtype=float)
    # hinge calibration 3-13 s: the thigh turns about the vertical (400 deg) throughout, and in
    # 5-11 s it also flexes and abducts (a tilted hinge, which the sign fix needs); knee flexes.
    w_cal = _win(t, 5.0, 11.0)
    yaw = 400.0 * _ramp(t, 3.0, 13.0) + 90.0 * _ramp(t, 22.0, 30.0)
    flex = w_cal * 25.0 * np.sin(2 * np.pi * 0.5 * (t - 5.0)) + _swings(t, 15.0, 35.0) + _swings(t, 30.0, 35.0)
    abd = w_cal * 15.0 * np.sin(2 * np.pi * 0.3 * (t - 5.0)) + 8.0 * _win(t, *NONHINGE_CORE)
    fe = (
        _win(t, 3.0, 13.0) * (55.0 + 15.0 * np.sin(2 * np.pi * 0.45 * (t - 3.0)))
        + _swings(t, 15.0, 50.0)
        + 50.0 * _win(t, 22.0, 30.0)
        + _swings(t, 30.0, 50.0)
    )
    # non-hinge interval: IE and AA while the knee is flexed and the thigh turns and tilts
    ie = 12.0 * _win(t, *NONHINGE_CORE)
    aa = -6.0 * _win(t, *NONHINGE_CORE) * np.cos(np.pi * (t - NONHINGE_CORE[0]) / 4.0)
    return yaw, flex, abd, fe, ie, aa


def _frames(t, mount_T, mount_S):
    """True sensor-to-world rotations of both sensors, and anatomical frames, at times t."""
    yaw, flex, abd, fe, ie, aa = _segment_angles(t)
    R_W_AT = Rot.from_euler("ZXY", np.column_stack([yaw, flex, abd]), degrees=True)
    R_AT_AS = Rot.from_euler("XZY", np.column_stack([fe, ie, aa]), degrees=True)
    R_W_AS = R_W_AT * R_AT_AS
    return R_W_AT, R_W_AS, R_W_AT * mount_T, R_W_AS * mount_S


R_THIGH_SENSOR = np.array([0.06, 0.07, -0.20])  # thigh sensor in the thigh anatomical frame (hip at 0)
R_KNEE = np.array([0.0, 0.0, -0.45])
R_SHANK_SENSOR = np.array([0.05, 0.06, -0.18])  # shank sensor in the shank frame, from the knee


def _positions(t, mount_T, mount_S):
    R_W_AT, R_W_AS, _, _ = _frames(t, mount_T, mount_S)
    pT = R_W_AT.apply(R_THIGH_SENSOR)
    pS = R_W_AT.apply(R_KNEE) + R_W_AS.apply(R_SHANK_SENSOR)
    return pT, pS


def make_session(heading_offset_deg=150.0, drift=True, seed=7):
    rng = np.random.default_rng(seed)
    # mount = R_A/sensor (random, so the sensor axes are nowhere near the anatomical axes)
    mount_T, mount_S = Rot.random(2, random_state=rng)
    N = int(DURATION * FS)
    t = np.arange(N) / FS

    _, _, R_W_T, R_W_S = _frames(t, mount_T, mount_S)

    # gyroscopes: body rate in the sensor frame, central difference on SO(3)
    h = 1e-5
    gyr = []
    for idx in (2, 3):
        Rm = _frames(t - h, mount_T, mount_S)[idx]
        Rp = _frames(t + h, mount_T, mount_S)[idx]
        gyr.append((Rm.inv() * Rp).as_rotvec() / (2 * h))
    # accelerometers: specific force R_S/W (p'' + g z) with the sensors off the joint centres
    h = 1e-3
    pm, p0, pp = (_positions(t + d, mount_T, mount_S) for d in (-h, 0.0, h))
    acc = []
    for k, R in enumerate((R_W_T, R_W_S)):
        pdd = (pp[k] - 2 * p0[k] + pm[k]) / h**2
        f_W = pdd + np.array([0.0, 0.0, G])
        acc.append(R.inv().apply(f_W) + rng.normal(scale=0.005, size=(N, 3)))

    # each IMU's world frame: the same vertical, headings that differ and drift
    if drift:
        dT = 0.1 * t
        dS = heading_offset_deg + 0.3 * t + 0.002 * t**2
    else:
        dT = np.zeros(N)
        dS = np.full(N, heading_offset_deg)
    q_T = (Rot.from_euler("z", dT[:, None], degrees=True) * R_W_T).as_quat()[:, [3, 0, 1, 2]]
    q_S = (Rot.from_euler("z", dS[:, None], degrees=True) * R_W_S).as_quat()[:, [3, 0, 1, 2]]

    fe, ie, aa = _segment_angles(t)[3:]
    session = dict(
        fs=FS,
        thigh_gyr=gyr[0],
        shank_gyr=gyr[1],
        thigh_acc=acc[0],
        shank_acc=acc[1],
        thigh_quat=q_T,
        shank_quat=q_S,
        still=np.array([int(STILL[0] * FS), int(STILL[1] * FS)]),
        hinge_cal=np.array([int(CAL[0] * FS), int(CAL[1] * FS)]),
        truth_deg=np.column_stack([fe, ie, aa]),
    )
    truth = dict(
        t=t,
        R_AT_T=mount_T.as_matrix(),
        R_AS_S=mount_S.as_matrix(),
        n_T=mount_T.inv().apply([1.0, 0, 0]),
        n_S=mount_S.inv().apply([1.0, 0, 0]),
        C=Rot.from_euler("z", (dT - dS)[:, None], degrees=True).as_matrix(),
    )
    return session, truth


@pytest.fixture(scope="module")
def synthetic():
    session, truth = make_session()
    return session, truth, ref.estimate_reference(session)


def _err(a, b):
    d = np.asarray(a) - np.asarray(b)
    return np.abs((d + 180.0) % 360.0 - 180.0)


def test_session_truth_is_consistent():
    # the generator itself: Eq. 9 with the true frames and true correction reproduces the truth
    session, truth = make_session()
    ang = ref.knee_angles(session["thigh_quat"], session["shank_quat"], truth["R_AT_T"], truth["R_AS_S"], truth["C"])
    assert _err(ang, session["truth_deg"]).max() < 1e-6


def test_seel_hinge_axes_recovered(synthetic):
    session, truth, _ = synthetic
    c0, c1 = session["hinge_cal"]
    nT, nS = ref.hinge_axes_seel(session["thigh_gyr"][c0:c1], session["shank_gyr"][c0:c1])
    assert np.degrees(np.arccos(min(1.0, abs(nT @ truth["n_T"])))) < 0.01
    assert np.degrees(np.arccos(min(1.0, abs(nS @ truth["n_S"])))) < 0.01


def test_end_to_end_axes_signs_and_frames(synthetic):
    _, truth, res = synthetic
    # relative and overall sign: flexion positive, matching the generator's +x hinge
    assert res["n_T"] @ truth["n_T"] > 0.9999
    assert res["n_S"] @ truth["n_S"] > 0.9999
    assert _angle_deg(res["R_AT_T"] @ truth["R_AT_T"].T) < 0.05
    assert _angle_deg(res["R_AS_S"] @ truth["R_AS_S"].T) < 0.05


def test_end_to_end_flags(synthetic):
    session, truth, res = synthetic
    t = truth["t"]
    still = (t >= 0.2) & (t < 2.8)
    assert res["case1a"][still].all() and not res["case1b"][still].any()
    swings = (t >= 15.0) & (t < 22.0)
    assert res["case1b"][swings].mean() > 0.3
    core = (t >= NONHINGE_CORE[0]) & (t < NONHINGE_CORE[1])
    assert not res["update"][core].any()  # Case 2 interpolation carries C across the non-hinge part
    np.testing.assert_array_equal(res["update"], res["case1a"] | res["case1b"])
    assert not (res["case1a"] & res["case1b"]).any()


def test_end_to_end_corrected_angles_match_truth(synthetic):
    session, truth, res = synthetic
    err = _err(res["angles_deg"], session["truth_deg"])
    assert err.max() < 0.5, err.max(axis=0)
    # the interpolated correction is the true heading correction
    dC = [_angle_deg(res["C"][k] @ truth["C"][k].T) for k in range(0, len(truth["t"]), 10)]
    assert max(dC) < 0.5


def test_end_to_end_uncorrected_eq5_is_far_off(synthetic):
    session, _, res = synthetic
    err = _err(res["angles_uncorrected_deg"], session["truth_deg"])
    assert np.median(err.max(axis=1)) > 30.0


def test_end_to_end_without_world_offset_eq5_and_eq9_agree():
    # seed 1: the unsigned Seel axes both come out opposite to the true (+x, flexion positive)
    # hinge after the relative sign fix, so the overall "flexion positive" flip is exercised here
    session, truth = make_session(heading_offset_deg=0.0, drift=False, seed=1)
    # a shorter copy keeps the test fast: still, calibration, rest, first swings
    n = int(22.0 * FS)
    N = int(DURATION * FS)
    short = {k: (v[:n] if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == N else v)
             for k, v in session.items()}
    c0, c1 = short["hinge_cal"]
    nT, nS = ref.hinge_axes_seel(short["thigh_gyr"][c0:c1], short["shank_gyr"][c0:c1])
    nT, nS = ref.fix_hinge_signs(nT, nS, short["thigh_quat"][c0:c1], short["shank_quat"][c0:c1])
    assert nT @ truth["n_T"] < -0.9999 and nS @ truth["n_S"] < -0.9999

    res = ref.estimate_reference(short)
    assert res["n_T"] @ truth["n_T"] > 0.9999 and res["n_S"] @ truth["n_S"] > 0.9999
    assert _err(res["angles_deg"], short["truth_deg"]).max() < 0.5
    assert _err(res["angles_uncorrected_deg"], short["truth_deg"]).max() < 0.5
