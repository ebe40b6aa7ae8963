"""Precision-aware guards (kneejax._numerics.eps): the same meaning in float32 and float64."""

import jax
import jax.numpy as jnp
import numpy as np

from kneejax import soa
from kneejax._numerics import eps


def test_eps_is_the_machine_epsilon_of_the_dtype():
    assert eps(jnp.float32) == float(np.finfo(np.float32).eps)
    assert eps(np.float64) == float(np.finfo(np.float64).eps)
    assert eps(jnp.int32) == eps(jnp.float32) and eps(bool) == eps(jnp.float32)


def _slerp_angle_error(dtype, s):
    """|slerp(p, q, 1/2)| angle error (rad) against the exact half angle, for p, q ``2 asin(s)`` apart."""
    half = np.arcsin(s)  # |q - (p.q) p| = sin(phi) with phi the quaternion half-angle
    p = tuple(jnp.asarray(x, dtype) for x in (1.0, 0.0, 0.0, 0.0))
    q = tuple(jnp.asarray(x, dtype) for x in (np.cos(half), 0.0, 0.0, np.sin(half)))
    w, _, _, z = soa.quat_slerp(p, q, jnp.asarray(0.5, dtype))
    return abs(2.0 * np.arctan2(float(z), float(w)) - half)


def test_slerp_series_is_exact_to_rounding_in_float64():
    """The small-angle series switches where its O(s^4) error is below rounding: in float64 a fixed
    switch at s = 1e-3 left relative errors of 1.5e-14 (70 ulp) at s = 5e-4."""
    with jax.enable_x64(True):
        for s in (5e-4, 1e-4, 2e-5):
            assert _slerp_angle_error(jnp.float64, s) < 10 * eps(jnp.float64) * s
    for s in (5e-3, 5e-4, 1e-5):
        assert _slerp_angle_error(jnp.float32, s) < 10 * eps(jnp.float32) * max(s, 1e-3)
