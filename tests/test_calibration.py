"""Calibration: Eqs. 1-4, the hinge fits (Seel et al. 2014 gyro-only; gravity-aided robust), and the sign resolution."""

import warnings

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import trial_mask
from scipy.spatial.transform import Rotation

from kneejax import rotations as R
from kneejax.calibration import (
    VERTICAL_MIN_DEG,
    Calibration,
    calibrate_windows,
    flexion_contrast,
    hinge_elevation_rms,
    mean_flexion,
    relative_sign,
    with_own_stand,
)
from kneejax.frames import anatomical_frame, axis_direction
from kneejax.hinge_fit import GYRO_ONLY_MAX_VERTICAL_RMS, fit_hinge_axes, rate_from_quaternions


def _angle(u, v):
    return np.degrees(np.arccos(np.clip(abs(np.dot(u, v)), 0, 1)))


def test_anatomical_frame_hand_case():
    M = np.asarray(anatomical_frame(jnp.array([0.1, 0.0, 9.8]), jnp.array([1.0, 0.0, 0.05])))
    np.testing.assert_allclose(M @ M.T, np.eye(3), atol=1e-6)
    assert np.linalg.det(M) > 0
    np.testing.assert_allclose(M[0], np.array([1.0, 0, 0.05]) / np.linalg.norm([1.0, 0, 0.05]), atol=1e-6)  # X = hinge
    np.testing.assert_allclose(M[1], [0, 1, 0], atol=1e-6)  # Y = Z x X


def test_axis_direction_in_a_turned_sensor_frame():
    # an anatomical frame turned arbitrarily in its sensor: a direction given by its anatomical
    # coordinates at a known turn and elevation reads them back, whatever its length
    turned = Rotation.from_euler("xyz", [20.0, -35.0, 110.0], degrees=True).as_matrix()  # anatomical -> sensor
    superior, hinge = (jnp.asarray(turned @ v, jnp.float32) for v in (np.array([0.0, 0.03, 9.8]), np.array([2.0, 0.0, 0.0])))
    frame = np.asarray(anatomical_frame(superior, hinge), np.float64)  # rows X, Y, Z in sensor coordinates
    for turn, elevation in [(12.0, 3.0), (-170.0, -40.0), (0.0, 89.9)]:
        t, e = np.radians(turn), np.radians(elevation)
        a = 5.0 * np.array([np.cos(e) * np.cos(t), np.cos(e) * np.sin(t), np.sin(e)])
        got = np.degrees(np.asarray(axis_direction(superior, hinge, jnp.asarray(frame.T @ a, jnp.float32))))
        np.testing.assert_allclose(got, [turn, elevation], atol=2e-3)


def test_hinge_axes_and_signs_from_simulated_session(fe_session):
    d, s, cal = fe_session
    assert _angle(cal.n_thigh, d["sim_hinge_thigh"]) < 1.0
    assert _angle(cal.n_shank, d["sim_hinge_shank"]) < 1.0
    # signs: both point along the true FE axis (flexion positive)
    assert np.dot(cal.n_thigh, d["sim_hinge_thigh"]) > 0
    assert np.dot(cal.n_shank, d["sim_hinge_shank"]) > 0
    assert float(cal.sign_agreement) > 0.9
    assert float(cal.identifiability) > 0.05
    assert cal.warnings() == []


@pytest.mark.parametrize("psi", [0.0, 90.0, 179.5, 180.0, -120.0])
def test_relative_sign_at_any_heading_offset(fe_session, psi):
    d, s, cal = fe_session
    sl = s.window("hinge_cal")
    turn = R.quat_from_axis_angle(jnp.array([0.0, 0, 1]), np.radians(psi))
    shank_quat = R.quat_mul(turn, jnp.asarray(s.shank_quat[sl], jnp.float32))
    thigh_quat = jnp.asarray(s.thigh_quat[sl], jnp.float32)
    n_t = jnp.asarray(d["sim_hinge_thigh"], jnp.float32)
    n_s = jnp.asarray(d["sim_hinge_shank"], jnp.float32)
    assert float(relative_sign(n_t, n_s, thigh_quat, shank_quat)) > 0.95
    assert float(relative_sign(n_t, -n_s, thigh_quat, shank_quat)) < -0.95
    # and the whole calibration resolves both signs
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        c = calibrate_windows(s.thigh_acc[s.window("still")], s.shank_acc[s.window("still")],
                              s.thigh_gyr[sl], s.shank_gyr[sl], np.asarray(thigh_quat), np.asarray(shank_quat))
    assert np.dot(c.n_thigh, n_t) > 0.99 and np.dot(c.n_shank, n_s) > 0.99


def test_degenerate_movement_is_said(fe_session):
    """A thigh that does not move leaves its hinge axis unidentified: the fit says so."""
    d, s, cal = fe_session
    sl = s.window("hinge_cal")
    rng = np.random.default_rng(0)
    still_thigh = rng.normal(scale=1e-3, size=s.thigh_gyr[sl].shape)
    still_quat = np.tile(s.thigh_quat[sl][:1], (len(still_thigh), 1))  # its orientation does not change either
    c = calibrate_windows(s.thigh_acc[s.window("still")], s.shank_acc[s.window("still")],
                          still_thigh, s.shank_gyr[sl], still_quat, s.shank_quat[sl])
    assert float(c.identifiability) < 0.02 and any("identif" in w for w in c.warnings())


# --------------------------------------------------------------------------- wobbling thigh IMU
def _rot(axis: int, a: np.ndarray) -> np.ndarray:
    """Elementary rotations (N, 3, 3) about x / y / z by angles ``a`` (rad)."""
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    rows = {0: [[o, z, z], [z, c, -s], [z, s, c]], 1: [[c, z, s], [z, o, z], [-s, z, c]], 2: [[c, -s, z], [s, c, z], [z, z, o]]}[axis]
    return np.stack([np.stack(r, -1) for r in rows], -2)


def _about(k: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Rotations (N, 3, 3) about unit ``k`` by angles ``a`` (Rodrigues)."""
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = a[:, None, None]
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * (K @ K)


def walking_hinge(seed: int = 0, fs: float = 100.0, seconds: float = 30.0, wobble: float = 0.0, wobble_hz: float = 10.0):
    """A hand-made walking-like hinge: hip flexion, abduction and rotation at 0.9 strides/s, a slow
    change of heading, knee flexion 2-67 deg; random sensor mountings, the shank IMU in a world
    frame turned by a random heading. ``wobble`` (rad/s amplitude, at ``wobble_hz``) rotates the
    thigh IMU about the thigh's long axis relative to the bone (a loose strap). Rates are the exact
    body rates of the sensor orientations (central differences) plus 0.01 rad/s noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * fs)) / fs
    ph = 2 * np.pi * 0.9 * t
    r_t = (_rot(2, np.radians(40 * np.sin(2 * np.pi * 0.03 * t))) @ _rot(2, np.radians(6 * np.sin(ph + 1.9)))
           @ _rot(1, np.radians(4 * np.sin(ph + 0.7))) @ _rot(0, np.radians(10 + 22 * np.sin(ph))))  # thigh -> world, x = hinge
    r_s = r_t @ _rot(0, -np.radians(32 - 30 * np.cos(2 * ph + 0.4) + 5 * np.sin(ph)))
    m_t, m_s = (np.asarray(R.quat_to_matrix(jnp.asarray(q / np.linalg.norm(q))), np.float64) for q in rng.standard_normal((2, 4)))
    long_t = m_t.T @ np.array([0.0, 0, 1])
    wob = _about(long_t, wobble / (2 * np.pi * wobble_hz) * np.sin(2 * np.pi * wobble_hz * t))
    s_t = r_t @ m_t @ wob  # sensor -> world
    s_s = _rot(2, np.full_like(t, rng.uniform(-np.pi, np.pi))) @ r_s @ m_s

    def rate(S):
        W = np.einsum("nji,njk->nik", S, np.gradient(S, 1.0 / fs, axis=0))
        return np.stack([W[:, 2, 1] - W[:, 1, 2], W[:, 0, 2] - W[:, 2, 0], W[:, 1, 0] - W[:, 0, 1]], -1) / 2 + 0.01 * rng.standard_normal((len(t), 3))

    quat = [np.asarray(R.matrix_to_quat(jnp.asarray(S, jnp.float32)), np.float64) for S in (s_t, s_s)]
    return dict(fs=fs, gyr_t=rate(s_t), gyr_s=rate(s_s), q_t=quat[0], q_s=quat[1],
                still_t=np.tile(m_t.T @ [0, 0, 9.81], (100, 1)), still_s=np.tile(m_s.T @ [0, 0, 9.81], (100, 1)),
                hinge_t=m_t.T @ [1.0, 0, 0], hinge_s=m_s.T @ [1.0, 0, 0])


def _cal(w, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return calibrate_windows(w["still_t"], w["still_s"], w["gyr_t"], w["gyr_s"], w["q_t"], w["q_s"], **kw)


@pytest.fixture(scope="module")
def wobbly_walk():
    return walking_hinge(seed=3, wobble=10.0)


def test_clean_walking_hinge_keeps_the_gyro_fit():
    w = walking_hinge(seed=4)
    c = _cal(w, fs=w["fs"])
    assert float(c.hinge_aided) == 0.0 and float(c.gyro_only_relative_residual) < 0.01
    assert _angle(c.n_thigh, w["hinge_t"]) < 0.5 and _angle(c.n_shank, w["hinge_s"]) < 0.5


def test_wobbling_thigh_imu_uses_the_aided_fit(wobbly_walk):
    """A 10 Hz, +-10 rad/s wobble about the thigh's long axis: the gyro-only fit puts the thigh's
    hinge on the wobble axis (vertical constraint badly broken); the automatic choice takes the
    gravity-aided fit, which recovers both axes, signs included."""
    w = wobbly_walk
    g = _cal(w, fs=w["fs"], hinge_method="gyro")
    assert _angle(g.n_thigh, w["hinge_t"]) > 45 and float(g.vertical_rms) > 0.3
    c = _cal(w, fs=w["fs"])
    assert float(c.hinge_aided) == 1.0
    assert _angle(c.n_thigh, w["hinge_t"]) < 2.0 and _angle(c.n_shank, w["hinge_s"]) < 2.0
    assert np.sign(np.dot(c.n_thigh, w["hinge_t"])) == np.sign(np.dot(c.n_shank, w["hinge_s"]))
    assert float(c.sign_agreement) > 0.5 and c.warnings() == []  # the hinge stays near horizontal in walking
    # without a sample rate it is inferred from the orientations: the same axes
    c2 = _cal(w)
    assert _angle(c2.n_thigh, c.n_thigh) < 0.2 and _angle(c2.n_shank, c.n_shank) < 0.2


def test_fit_hinge_axes_without_orientations_is_the_gyro_fit(fe_session):
    d, s, cal = fe_session
    sl = s.window("hinge_cal")
    fit = fit_hinge_axes(s.thigh_gyr[sl], s.shank_gyr[sl])
    assert float(fit.aided) == 0.0 and float(fit.vertical_rms) == 0.0
    assert _angle(fit.n_thigh, d["sim_hinge_thigh"]) < 1.0 and _angle(fit.n_shank, d["sim_hinge_shank"]) < 1.0
    # the simulated session keeps the gyro fit by the automatic rule; the aided fit agrees with it
    assert float(cal.hinge_aided) == 0.0 and float(cal.vertical_rms) < GYRO_ONLY_MAX_VERTICAL_RMS
    a = fit_hinge_axes(s.thigh_gyr[sl], s.shank_gyr[sl], thigh_quat=s.thigh_quat[sl], shank_quat=s.shank_quat[sl], fs=s.fs, method="aided")
    assert float(a.aided) == 1.0
    assert _angle(a.n_thigh, d["sim_hinge_thigh"]) < 3.0 and _angle(a.n_shank, d["sim_hinge_shank"]) < 3.0
    with pytest.raises(ValueError, match="method"):
        fit_hinge_axes(s.thigh_gyr[sl], s.shank_gyr[sl], method="olsson")


def test_rate_inference():
    fs = 100.0
    w = walking_hinge(seed=5, seconds=5.0)
    assert abs(rate_from_quaternions(w["gyr_s"], w["q_s"]) - fs) < 2.0
    assert rate_from_quaternions(np.zeros((50, 3)), np.tile([1.0, 0, 0, 0], (50, 1))) is None


def test_calibration_carries_the_stands_gyro_bias(fe_session):
    """Both calibrations keep each gyroscope's mean rate over the still window (``w0_*``, rad/s):
    the bias that the stationary rate conditions subtract."""
    from kneejax.movement_calibration import calibrate_movement

    _, s, cal = fe_session
    still = s.window("still")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        moved = calibrate_movement(s)
    for seg in ("thigh", "shank"):
        want = np.mean(np.asarray(getattr(s, f"{seg}_gyr")[still], np.float64), axis=0)
        assert np.linalg.norm(want) > np.radians(0.05)  # the simulated gyroscopes have a bias
        for c in (cal, moved):
            np.testing.assert_allclose(np.asarray(getattr(c, f"w0_{seg}")), want, atol=1e-7)


def test_a_given_calibration_takes_the_recordings_own_stand(fe_session):
    """A calibration fitted on another recording (``estimate --calibration``) keeps its axes and takes
    the gyroscope biases of the recording it is applied to, from that recording's still window."""
    import dataclasses

    _, s, cal = fe_session
    bias = np.radians([1.5, -0.8, 0.6]).astype(np.float32)
    other = dataclasses.replace(s, thigh_gyr=np.asarray(s.thigh_gyr) + bias)
    got = with_own_stand(other, cal)
    np.testing.assert_allclose(np.asarray(got.w0_thigh), np.asarray(cal.w0_thigh) + bias, atol=1e-6)
    np.testing.assert_allclose(np.asarray(got.w0_shank), np.asarray(cal.w0_shank), atol=1e-7)
    for field in ("a0_thigh", "a0_shank", "n_thigh", "n_shank"):
        np.testing.assert_array_equal(np.asarray(getattr(got, field)), np.asarray(getattr(cal, field)))


def _sagittal_chain(theta_deg=30.0, phi_deg=45.0, heading_deg=70.0, n=400):
    """A thigh inclining by up to ``theta_deg`` and a shank by up to ``phi_deg`` about one
    horizontal hinge (world x), in the knee-flexing sense, the shank's world turned by
    ``heading_deg``; sensor frames are the segments' (scalar-first quaternions, sensor -> world)."""
    from scipy.spatial.transform import Rotation

    bump = np.sin(np.linspace(0.0, np.pi, n))[:, None] ** 2
    theta, phi = np.radians(theta_deg) * bump, np.radians(phi_deg) * bump
    q_t = Rotation.from_rotvec(theta * [1.0, 0.0, 0.0]).as_quat(scalar_first=True)
    q_s = (Rotation.from_euler("z", heading_deg, degrees=True) * Rotation.from_rotvec(-phi * [1.0, 0.0, 0.0])).as_quat(scalar_first=True)
    x, up = jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 0.0, 9.81])
    cal = Calibration(a0_thigh=up, a0_shank=up, n_thigh=x, n_shank=x)
    return cal, jnp.asarray(q_t, jnp.float32), jnp.asarray(q_s, jnp.float32), np.mean(theta), np.mean(phi)


def test_flexion_contrast_of_a_horizontal_hinge_by_hand():
    """FE is the sum of the two inclinations with the right relative sign, their difference with
    the wrong one (a heading offset absorbs the half turn); the hinge never leaves the horizontal."""
    cal, q_t, q_s, theta, phi = _sagittal_chain()
    assert abs(abs(float(mean_flexion(cal, q_t, q_s))) - (theta + phi)) < 1e-5
    expected = (abs(theta + phi) - abs(theta - phi)) / (abs(theta + phi) + abs(theta - phi))
    assert abs(float(flexion_contrast(cal, q_t, q_s)) - expected) < 1e-5
    flipped = Calibration(a0_thigh=cal.a0_thigh, a0_shank=cal.a0_shank, n_thigh=cal.n_thigh, n_shank=-cal.n_shank)
    assert abs(float(flexion_contrast(flipped, q_t, q_s)) + expected) < 1e-5
    assert float(hinge_elevation_rms(cal.n_thigh, cal.n_shank, q_t, q_s)) < 1e-5
    # each world tilted by 10 deg about its horizontal axis across the hinge: the hinge rises by 10 deg
    from scipy.spatial.transform import Rotation

    def raised(q, across):
        return jnp.asarray((Rotation.from_rotvec(np.radians(-10.0) * np.asarray(across)) * Rotation.from_quat(np.asarray(q), scalar_first=True))
                           .as_quat(scalar_first=True), jnp.float32)

    across_s = Rotation.from_euler("z", 70.0, degrees=True).apply([0.0, 1.0, 0.0])  # the shank's world is turned by 70 deg
    rms = float(hinge_elevation_rms(cal.n_thigh, cal.n_shank, raised(q_t, [0.0, 1.0, 0.0]), raised(q_s, across_s)))
    assert abs(np.degrees(rms) - 10.0) < 1e-3


@pytest.mark.parametrize("seed", [1, 3])
def test_a_hinge_that_stays_horizontal_gets_its_sign_from_the_flexion(seed):
    """A simulated hinge knee's landings taken as the flexion-only movement (detected): the hinge
    stays within a degree of the horizontal, where the vertical agreement of the fitted axes came
    out +1.00 / +0.99 for the wrong relative sign (FE 18.9 deg RMS); the flexion contrast gives
    the right one, and the evidence reported is that contrast."""
    import kneejax
    from kneejax import sim_human

    d = sim_human.simulate_human("drop_landing", seed=seed, duration_s=30, sensors="ideal", tissue=False, knee3d=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dd, rep = kneejax.fill_windows(d, source="test")
        s = kneejax.validate_session(dd, source="test")
        cal = kneejax.calibrate(s)
    assert rep.hinge_cal is not None
    w = s.window("hinge_cal")
    q_t, q_s = jnp.asarray(s.thigh_quat[w]), jnp.asarray(s.shank_quat[w])
    assert np.degrees(float(hinge_elevation_rms(cal.n_thigh, cal.n_shank, q_t, q_s))) < VERTICAL_MIN_DEG
    assert np.dot(cal.n_thigh, d["true_n_thigh"]) > 0 and np.dot(cal.n_shank, d["true_n_shank"]) > 0
    assert abs(float(cal.sign_agreement) - float(flexion_contrast(cal, q_t, q_s))) < 0.01  # the fit's resampled window
    fe = np.asarray(kneejax.estimate(s, cal).angles)[:, 0]
    assert np.sqrt(np.mean((fe - d["truth_deg"][:, 0]) ** 2)) < 0.5


def test_undetermined_axes_by_hand():
    """A residual of r of the rates moves the weakest direction by up to r / identifiability rad:
    undetermined from one radian on; a fit without residual is exact however ill-conditioned."""
    from kneejax.hinge_constraint import undetermined_axes

    f = lambda res, ident, rate: bool(undetermined_axes(jnp.float32(res), jnp.float32(ident), jnp.float32(rate)))  # noqa: E731
    assert f(0.05, 0.01, 1.0)  # a squat's: 5% residual, identifiability 0.01 -> 5 rad
    assert not f(0.03, 0.2, 1.0)  # a flexion-only movement's: 0.15 rad
    assert not f(0.0, 0.0, 1.0) and not f(1e-5, 0.0, 1.0)  # no residual (float32's resolution): exact
    assert f(0.011, 0.01, 1.0) and not f(0.009, 0.01, 1.0)  # the ratio at 1
    assert not f(0.05, 0.01, 10.0)  # relative to the rates
    from kneejax.hinge_constraint import axis_error_bound

    assert float(axis_error_bound(jnp.float32(0.05), jnp.float32(0.01), jnp.float32(2.0))) == pytest.approx(2.5, rel=1e-5)
    assert float(axis_error_bound(jnp.float32(1e-5), jnp.float32(0.0), jnp.float32(1.0))) == 0.0


@pytest.mark.parametrize("seed", [1, 2])
def test_squats_are_no_flexion_only_movement(seed):
    """A person's squats look like a hinge (their hinge residual is small), so detection takes them
    for the flexion-only movement. But thigh and shank turn about parallel axes in step: the paper's
    fit on them lands 30 / 80 deg off (FE 29 deg RMS). ``calibrate`` sees that its axes are
    undetermined and calibrates from the movement, both hinges from the planes the segments swing in."""
    import kneejax
    from kneejax import sim_human
    from kneejax.calibration import undetermined

    d = sim_human.simulate_human("squats", seed=seed, duration_s=30)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dd, rep = kneejax.fill_windows(d, source="test")
        s = kneejax.validate_session(dd, source="test")
        paper = kneejax.calibrate(s, method="paper")
        cal = kneejax.calibrate(s)
    assert rep.hinge_cal is not None  # taken for a flexion-only movement
    w = s.window("hinge_cal")
    assert undetermined(paper, s.thigh_gyr[w], s.shank_gyr[w])
    err = lambda a, b: np.degrees(np.arccos(min(1.0, abs(float(np.dot(a, b))))))  # noqa: E731
    assert err(paper.n_thigh, d["true_n_thigh"]) > 20 and err(paper.n_shank, d["true_n_shank"]) > 45
    assert float(cal.movement) == 1.0
    assert err(cal.n_thigh, d["true_n_thigh"]) < 5 and err(cal.n_shank, d["true_n_shank"]) < 20
    m = trial_mask(d)
    fe = np.asarray(kneejax.estimate(s, cal).angles)[m, 0]
    assert np.sqrt(np.mean((fe - d["truth_deg"][m, 0]) ** 2)) < 3.0

