"""Eqs. 6-8 and the Case 2 interpolation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kneejax import rotations as R
from kneejax.case2 import continuous_signs_soa, interpolate_corrections_soa
from kneejax.corrections import aligned_correction, heading_alignment

Z = jnp.array([0.0, 0.0, 1.0])


def _qz(deg):
    return R.quat_from_axis_angle(Z, jnp.radians(jnp.asarray(deg, jnp.float32)))


def interpolate(measured, weight):
    """Case 2 on (N, 4) quaternions: ``(correction (N, 4), since_update, until_update)``."""
    c, tau_p, tau_n = interpolate_corrections_soa(R.split(measured), weight)
    return jnp.stack(c, axis=-1), tau_p, tau_n


def _deg(q):
    return np.degrees(np.asarray(R.quat_angle(q)))


def test_interpolation_hand_case():
    # updates at samples 2 (0 deg) and 6 (80 deg about z): linear in between, held outside
    w = jnp.array([0, 0, 1, 0, 0, 0, 1, 0, 0], jnp.float32)
    meas = jnp.stack([_qz(0.0)] * 6 + [_qz(80.0)] * 3)
    correction, since, until = interpolate(meas, w)
    yaw = np.degrees(np.asarray(R.quat_to_rotvec(correction))[:, 2])
    np.testing.assert_allclose(yaw, [0, 0, 0, 20, 40, 60, 80, 80, 80], atol=1e-4)
    np.testing.assert_allclose(since, [1, 2, 0, 1, 2, 3, 0, 1, 2])
    np.testing.assert_allclose(until[2:7], [0, 3, 2, 1, 0])


def test_interpolation_without_updates_is_identity():
    correction, _, _ = interpolate(jnp.tile(_qz(30.0), (5, 1)), jnp.zeros(5))
    np.testing.assert_allclose(correction, np.tile([1, 0, 0, 0], (5, 1)), atol=1e-7)


def test_interpolation_gradient_in_weights_is_finite():
    meas = jnp.stack([_qz(d) for d in (0.0, 10, 20, 30, 40, 50)])

    def f(w):
        return jnp.sum(interpolate(meas, w)[0][:, 3])

    for w in (jnp.zeros(6), jnp.ones(6), jnp.array([0, 1, 0, 0, 1, 0.0]), jnp.full(6, 0.3)):
        assert np.all(np.isfinite(jax.grad(f)(w)))


def test_heading_alignment_any_offset():
    a = jnp.array([0.8, 0.0, 0.6])  # a tilted hinge
    for psi in (0.0, 45.0, 179.0, 180.0, -150.0):
        b = R.quat_rotate(_qz(psi), a)
        q = heading_alignment(a, b)
        assert abs(_deg(R.quat_mul(q, R.quat_conj(_qz(psi))))) < 1e-3


def test_heading_alignment_is_exact_near_the_half_turn_in_float32():
    """Within 1e-5 rad of 180 deg the half-angle form ``(|a||b| + a.b, a x b)`` cancels to rounding
    noise (0.6 deg of heading error in float32); the alignment must stay exact there."""
    rng = np.random.default_rng(3)
    a = jnp.asarray(rng.normal(size=(64, 3)), jnp.float32)
    for psi in (180.0 - 1e-4, 180.0 - 1e-3, -180.0 + 3e-4, 180.0, 90.0, -90.0, 1e-4):
        true = _qz(psi)
        q = heading_alignment(a, R.quat_rotate(true, a))
        assert np.max(_deg(R.quat_mul(q, R.quat_conj(true)))) < 1e-3, psi


def test_continuous_signs_chain_each_correction_into_its_predecessors_hemisphere():
    rng = np.random.default_rng(4)
    yaw = np.cumsum(rng.normal(0, 20, 40))  # turns through +-180 deg several times
    q = np.stack([np.cos(np.radians(yaw) / 2), 0 * yaw, 0 * yaw, np.sin(np.radians(yaw) / 2)], 1)
    flipped = q * rng.choice([-1.0, 1.0], (40, 1))
    out = np.stack(continuous_signs_soa(tuple(jnp.asarray(flipped.T, jnp.float32))), 1)
    np.testing.assert_allclose(np.abs(np.sum(out * q, 1)), 1.0, atol=1e-6)  # the same rotations
    assert np.all(np.sum(out[1:] * out[:-1], 1) >= 0)
    assert np.sum(out[0] * flipped[0]) > 0  # the first is kept without a reference
    ref = tuple(jnp.asarray(-flipped[0], jnp.float32))
    np.testing.assert_allclose(np.stack(continuous_signs_soa(tuple(jnp.asarray(flipped.T, jnp.float32)), ref), 1), -out)


def test_soft_interpolation_does_not_depend_on_the_measured_signs():
    """Soft weights average neighbouring corrections: once chained, ``q`` and ``-q`` give one result."""
    rng = np.random.default_rng(5)
    yaw = np.radians(178.0 + np.cumsum(rng.normal(0, 0.5, 60)))  # about the half-turn
    q = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], 1)
    w = jnp.asarray(rng.uniform(0, 1, 60), jnp.float32)
    results = []
    for signs in (np.ones((60, 1)), rng.choice([-1.0, 1.0], (60, 1))):
        c, _, _ = interpolate_corrections_soa(continuous_signs_soa(tuple(jnp.asarray((q * signs).T, jnp.float32))), w)
        results.append(np.degrees(np.asarray(R.quat_to_rotvec(jnp.stack(c, 1)))))
    np.testing.assert_allclose(results[0], results[1], atol=1e-4)


def test_paper_correction_recovers_heading_offset_where_the_minimal_rotation_fails():
    """A 150 deg heading offset and a tilted hinge: the bare minimal rotation (Eqs. 6-8 literally)
    turns about the hinge by ~2 e tan(psi/2); heading first, then Eqs. 6-8, is exact."""
    rng = np.random.default_rng(0)
    n = 50
    elev = np.radians(rng.uniform(-20, 20, n))
    azim = rng.uniform(0, 2 * np.pi, n)
    a = jnp.asarray(np.stack([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)], 1), jnp.float32)
    for psi in (150.0, 180.0, -179.0):
        true = _qz(psi)
        b = R.quat_rotate(true, a)
        assert np.max(_deg(R.quat_mul(aligned_correction(a, b), R.quat_conj(true)))) < 0.05
    bare = R.quat_from_two_vectors(a, R.quat_rotate(_qz(150.0), a))
    assert np.max(_deg(R.quat_mul(bare, R.quat_conj(_qz(150.0))))) > 10.0


def test_paper_correction_error_is_bounded_by_the_tilt_between_frames():
    rng = np.random.default_rng(1)
    n = 200
    elev = np.radians(rng.uniform(-15, 15, n))
    azim = rng.uniform(0, 2 * np.pi, n)
    a = jnp.asarray(np.stack([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)], 1), jnp.float32)
    tilt_deg = 0.7
    tilt = R.quat_from_rotvec(jnp.asarray(np.radians([tilt_deg * 0.6, tilt_deg * 0.8, 0.0]), jnp.float32))
    true = R.quat_mul(tilt, _qz(120.0))
    b = R.quat_rotate(true, a)
    err = _deg(R.quat_mul(aligned_correction(a, b), R.quat_conj(true)))
    assert err.max() < 1.05 * tilt_deg
    assert np.isclose(_deg(R.quat_mul(aligned_correction(a, b), R.quat_conj(true))).min(), 0.0, atol=tilt_deg)


def test_paper_correction_gradients_finite():
    a = jnp.tile(jnp.array([1.0, 0, 0]), (3, 1))
    for b in (a, -a, R.quat_rotate(_qz(30.0), a), jnp.tile(jnp.array([0.0, 0, 1.0]), (3, 1))):
        g = jax.grad(lambda a, b: jnp.sum(aligned_correction(a, b) * jnp.arange(4.0)), argnums=(0, 1))(a, b)
        assert all(np.all(np.isfinite(x)) for x in g)


@pytest.mark.parametrize("reverse", [False, True])
def test_recurrence_adjoint_matches_autodiff_of_the_scan(reverse):
    """The hand-written adjoint of the linear recurrences equals JAX's differentiation of the scan."""
    from kneejax.recurrences import _recurrences, _recurrences_scan

    rng = np.random.default_rng(7)
    n = 77  # not a multiple of the chunk length
    a = jnp.asarray(rng.uniform(0.0, 1.0, n), jnp.float32).at[5].set(0.0).at[40].set(1.0)
    b = tuple(jnp.asarray(rng.normal(size=n), jnp.float32) for _ in range(3))
    init = tuple(jnp.asarray(v, jnp.float32) for v in rng.normal(size=3))
    w = [jnp.asarray(rng.normal(size=n), jnp.float32) for _ in range(4)]

    def loss(fn):
        def f(a, b, init):
            x, prod = fn(a, b, init, reverse)
            return sum(jnp.sum(wi * xi) for wi, xi in zip(w, x)) + jnp.sum(w[3] * prod)
        return f

    v1, g1 = jax.value_and_grad(loss(_recurrences), argnums=(0, 1, 2))(a, b, init)
    v2, g2 = jax.value_and_grad(loss(_recurrences_scan), argnums=(0, 1, 2))(a, b, init)
    np.testing.assert_allclose(v1, v2, rtol=1e-6)
    for x, y in zip(jax.tree.leaves(g1), jax.tree.leaves(g2)):
        np.testing.assert_allclose(x, y, rtol=2e-4, atol=2e-5)
