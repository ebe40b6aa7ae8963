"""Rotation algebra: hand cases and hypothesis properties (round trips, sign invariance)."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from kneejax import rotations as R

finite = st.floats(-1.0, 1.0, allow_nan=False, width=32)
vec3 = arrays(np.float64, 3, elements=finite).filter(lambda v: np.linalg.norm(v) > 0.1)
vec4 = arrays(np.float64, 4, elements=finite).filter(lambda v: np.linalg.norm(v) > 0.1)
SETTINGS = settings(max_examples=60, deadline=None)


def _unit(v):
    return v / np.linalg.norm(v)


def test_hand_cases():
    qz = R.quat_from_axis_angle(jnp.array([0.0, 0, 1]), jnp.pi / 2)
    np.testing.assert_allclose(R.quat_rotate(qz, jnp.array([1.0, 0, 0])), [0, 1, 0], atol=1e-6)
    np.testing.assert_allclose(R.quat_to_matrix(qz), R.rot_z(jnp.pi / 2), atol=1e-6)
    np.testing.assert_allclose(R.rot_x(jnp.pi / 2) @ jnp.array([0.0, 1, 0]), [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(R.rot_y(jnp.pi / 2) @ jnp.array([0.0, 0, 1]), [1, 0, 0], atol=1e-6)
    # Hamilton order: p ⊗ q applies q first
    qx = R.quat_from_axis_angle(jnp.array([1.0, 0, 0]), jnp.pi / 2)
    v = jnp.array([0.0, 1, 0])
    np.testing.assert_allclose(R.quat_rotate(R.quat_mul(qz, qx), v), R.quat_rotate(qz, R.quat_rotate(qx, v)), atol=1e-6)
    # Eq. 8 (Rodrigues) equals the quaternion of the same axis and angle
    k = _unit(np.array([1.0, 2.0, -0.5]))
    np.testing.assert_allclose(R.rodrigues(k, 0.7), R.quat_to_matrix(R.quat_from_axis_angle(k, 0.7)), atol=1e-6)


@SETTINGS
@given(vec4, vec3)
def test_matrix_and_quaternion_agree(q, v):
    q = _unit(q)
    np.testing.assert_allclose(R.quat_to_matrix(q) @ v, R.quat_rotate(q, v), atol=1e-5)
    q2 = np.asarray(R.matrix_to_quat(R.quat_to_matrix(q)))
    assert abs(abs(np.dot(q2, q)) - 1) < 1e-5  # round trip up to sign


@SETTINGS
@given(vec4, vec3)
def test_sign_invariance(q, v):
    q = _unit(q)
    np.testing.assert_allclose(R.quat_rotate(q, v), R.quat_rotate(-q, v), atol=1e-6)
    if abs(q[0]) > 1e-3:  # at a half-turn r and -r are the same rotation
        np.testing.assert_allclose(R.quat_to_rotvec(q), R.quat_to_rotvec(-q), atol=1e-5)
    back = np.asarray(R.quat_from_rotvec(R.quat_to_rotvec(-q)))
    assert abs(abs(np.dot(back, q)) - 1) < 1e-5


@SETTINGS
@given(vec3)
def test_rotvec_round_trip(rv):
    rv = rv * 3.0 / max(np.linalg.norm(rv), 1.0)  # angles below pi
    np.testing.assert_allclose(R.quat_to_rotvec(R.quat_from_rotvec(rv)), rv, atol=1e-4)


@SETTINGS
@given(vec3, vec3)
def test_two_vectors_is_the_minimal_rotation(a, b):
    q = R.quat_from_two_vectors(a, b)
    np.testing.assert_allclose(R.quat_rotate(q, _unit(a)), _unit(b), atol=1e-4)
    # minimal: the angle is the angle between the vectors (Eq. 7), the axis is a x b (Eq. 6)
    ang = float(R.quat_angle(q))
    assert abs(ang - np.arccos(np.clip(np.dot(_unit(a), _unit(b)), -1, 1))) < 1e-3


def test_two_vectors_degenerate_cases():
    a = jnp.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(R.quat_from_two_vectors(a, a), [1, 0, 0, 0], atol=1e-7)
    q = R.quat_from_two_vectors(a, -a)  # half-turn about the vertical
    np.testing.assert_allclose(q, [0, 0, 0, 1], atol=1e-7)
    up = jnp.array([0.0, 0.0, 1.0])
    q = R.quat_from_two_vectors(up, -up)  # vertical: any horizontal axis
    np.testing.assert_allclose(R.quat_rotate(q, up), -up, atol=1e-6)
    # 0.0115 deg short of a half-turn, float32: 1 + a.b cancels to 0 or 6e-8 (a half-turn, 2e-4
    # off), the true w is 1e-4
    near = jnp.array([1e-4, -0.5, 0.0])
    q = R.quat_from_two_vectors(jnp.array([0.0, 1.0, 0.0]), near)
    np.testing.assert_allclose(R.quat_rotate(q, jnp.array([0.0, 1.0, 0.0])), _unit(near), atol=2e-6)
    for b in (a, -a, jnp.array([0.0, 1.0, 0.0])):
        g = jax.grad(lambda x: jnp.sum(R.quat_from_two_vectors(x, b) * jnp.arange(4.0)))(a)
        assert np.all(np.isfinite(g))


@SETTINGS
@given(vec4, vec4, st.floats(0.0, 1.0))
def test_slerp_endpoints_and_constant_speed(p, q, t):
    p, q = _unit(p), _unit(q)
    np.testing.assert_allclose(abs(np.dot(R.quat_slerp(p, q, 0.0), p)), 1, atol=1e-5)
    np.testing.assert_allclose(abs(np.dot(R.quat_slerp(p, q, 1.0), q)), 1, atol=1e-5)
    full = float(R.quat_angle(R.quat_mul(R.quat_conj(p), q)))
    part = float(R.quat_angle(R.quat_mul(R.quat_conj(p), R.quat_slerp(p, q, t))))
    assert abs(part - t * full) < 1e-3


def test_gradients_finite_at_identity():
    z = jnp.zeros(3)
    assert np.all(np.isfinite(jax.grad(lambda r: jnp.sum(R.quat_from_rotvec(r)))(z)))
    i = jnp.array([1.0, 0, 0, 0])
    assert np.all(np.isfinite(jax.grad(lambda q: jnp.sum(R.quat_to_rotvec(q)))(i)))
    assert np.all(np.isfinite(jax.grad(lambda t: jnp.sum(R.quat_slerp(i, i, t)))(0.5)))
    assert np.all(np.isfinite(jax.grad(lambda v: R.angle_between(v, v))(jnp.array([1.0, 0, 0]))))
    assert np.all(np.isfinite(jax.grad(lambda v: R.safe_norm(v))(z)))
