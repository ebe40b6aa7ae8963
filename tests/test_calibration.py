"""Calibration: Eqs. 1-4, the Seel et al. 2014 hinge fit, and the sign resolution."""

import warnings

import jax.numpy as jnp
import numpy as np
import pytest

from kneejax import rotations as R
from kneejax.calibration import anatomical_frame, calibrate_windows, relative_sign


def _angle(u, v):
    return np.degrees(np.arccos(np.clip(abs(np.dot(u, v)), 0, 1)))


def test_anatomical_frame_hand_case():
    M = np.asarray(anatomical_frame(jnp.array([0.1, 0.0, 9.8]), jnp.array([1.0, 0.0, 0.05])))
    np.testing.assert_allclose(M @ M.T, np.eye(3), atol=1e-6)
    assert np.linalg.det(M) > 0
    np.testing.assert_allclose(M[0], np.array([1.0, 0, 0.05]) / np.linalg.norm([1.0, 0, 0.05]), atol=1e-6)  # X = hinge
    np.testing.assert_allclose(M[1], [0, 1, 0], atol=1e-6)  # Y = Z x X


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


def test_degenerate_movement_warns(fe_session):
    """A thigh that does not move leaves its hinge axis unidentified: the fit says so."""
    d, s, cal = fe_session
    sl = s.window("hinge_cal")
    rng = np.random.default_rng(0)
    still_thigh = rng.normal(scale=1e-3, size=s.thigh_gyr[sl].shape)
    with pytest.warns(UserWarning, match="identif"):
        c = calibrate_windows(s.thigh_acc[s.window("still")], s.shank_acc[s.window("still")],
                              still_thigh, s.shank_gyr[sl], s.thigh_quat[sl], s.shank_quat[sl])
    assert float(c.identifiability) < 0.02
