"""Eq. 9 and the decomposition R_AT/AS = Rx(FE) Rz(IE) Ry(AA)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kneejax import rotations as R
from kneejax.angles import decompose_xzy, knee_rotation

angle = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(angle, st.floats(-1.5, 1.5), angle)
def test_decomposition_round_trip(fe, ie, aa):
    M = R.rot_x(fe) @ R.rot_z(ie) @ R.rot_y(aa)
    q = R.matrix_to_quat(M)
    out = np.array(decompose_xzy(q))
    np.testing.assert_allclose(out, [fe, ie, aa], atol=2e-4)
    out_neg = np.array(decompose_xzy(-q))  # quaternion sign does not matter
    np.testing.assert_allclose(out_neg, out, atol=1e-6)


def test_hand_case():
    q = R.matrix_to_quat(R.rot_x(0.5) @ R.rot_z(0.2) @ R.rot_y(-0.1))
    np.testing.assert_allclose(decompose_xzy(q), [0.5, 0.2, -0.1], atol=1e-6)


def test_gimbal_lock_is_finite_with_finite_gradients():
    for ie in (np.pi / 2, -np.pi / 2):
        q = R.matrix_to_quat(R.rot_x(0.3) @ R.rot_z(ie) @ R.rot_y(0.2))
        fe, ie_out, aa = decompose_xzy(q)
        assert abs(float(ie_out) - ie) < 1e-3
        assert np.isfinite(float(fe)) and np.isfinite(float(aa))
        g = jax.grad(lambda q: sum(jnp.sum(x) for x in decompose_xzy(q)))(q)
        assert np.all(np.isfinite(g))


def test_eq9_and_eq5():
    rng = np.random.default_rng(0)
    q_at_t, q_as_s = R.quat_normalize(rng.normal(size=(2, 4)))
    R_knee = R.rot_x(0.8) @ R.rot_z(0.1) @ R.rot_y(0.05)
    # world frames: thigh world = shank world turned by 150 deg about z
    C = R.quat_from_axis_angle(jnp.array([0.0, 0, 1]), np.radians(150.0))
    q_thigh_anat = R.quat_normalize(rng.normal(size=4))  # AT -> WT
    q_shank_anat_wt = R.quat_mul(q_thigh_anat, R.matrix_to_quat(R_knee))  # AS -> WT
    thigh_quat = R.quat_mul(q_thigh_anat, q_at_t)  # T -> WT
    shank_quat = R.quat_mul(R.quat_mul(R.quat_conj(C), q_shank_anat_wt), q_as_s)  # S -> WS
    q = knee_rotation(thigh_quat[None], shank_quat[None], q_at_t, q_as_s, C[None])
    np.testing.assert_allclose(np.array(decompose_xzy(q))[:, 0], [0.8, 0.1, 0.05], atol=1e-5)
    q5 = knee_rotation(thigh_quat[None], shank_quat[None], q_at_t, q_as_s, None)  # Eq. 5
    assert np.abs(np.array(decompose_xzy(q5))[:, 0] - [0.8, 0.1, 0.05]).max() > 0.3


@pytest.mark.parametrize("knee", ["right", "left"])
def test_knee_signs_make_internal_rotation_and_abduction_positive(knee):
    """X (hinge, flexion positive) points to the body's left on either leg, Y posterior, Z up
    (docs/CONVENTIONS.md); the signs must make IE > 0 internal (the tibia's front turns medially)
    and AA > 0 abduction (the distal shank moves laterally) on the given knee."""
    from kneejax.angles import knee_signs

    medial = np.array([1.0, 0, 0]) if knee == "right" else np.array([-1.0, 0, 0])
    anterior, down = np.array([0, -1.0, 0]), np.array([0, 0, -1.0])
    _, s_ie, s_aa = knee_signs(knee)
    for theta in (-10.0, 10.0):
        c, s = np.cos(np.radians(theta)), np.sin(np.radians(theta))
        rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        assert (s_ie * theta > 0) == (rz @ anterior @ medial > 0)  # internal rotation
        assert (s_aa * theta > 0) == (ry @ down @ -medial > 0)  # abduction
    with pytest.raises(ValueError, match="knee"):
        knee_signs("middle")
