"""The ``"smoother"`` correction: its filters against plain NumPy, its special case (Case 2), what it
must not swallow, and the tilt-rate condition (pieces, padding, gradients and JSON:
tests/test_variant_suite.py)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import kneejax
from kneejax import units
from kneejax.case2 import interpolate_corrections_soa
from kneejax.corrections import Smoother, Tracked
from kneejax.corrections.smoother import MIN_TIME_CONSTANT_S, SmootherState, information, piece_state, smooth_soa
from kneejax.criteria import hinge_criteria
from kneejax.estimator import Signals, estimate_signals

FS = 100.0


def _riccati(w, q, init=0.0, reverse=False):
    """``I_t = I_{t-1} / (1 + q I_{t-1}) + w_t``, one sample at a time (float64)."""
    idx = range(len(w) - 1, -1, -1) if reverse else range(len(w))
    out, i = np.zeros(len(w)), init
    for t in idx:
        i = i / (1 + q * i) + w[t]
        out[t] = i
    return out


@pytest.mark.parametrize("reverse", [False, True])
def test_information_is_the_riccati_recursion(reverse):
    rng = np.random.default_rng(0)
    w = rng.uniform(0, 50, 400) * (rng.uniform(size=400) < 0.3)
    w[100:300] = 0.0  # a long stretch without information: the information decays as 1 / (q k)
    q = 1e-3
    info, prev = jax.jit(information, static_argnums=(3,))(jnp.asarray(w, jnp.float32), q, 7.0, reverse)
    ref = _riccati(w, q, 7.0, reverse)
    np.testing.assert_allclose(info, ref, rtol=2e-5)
    ref_prev = np.concatenate([ref[1:], [7.0]]) if reverse else np.concatenate([[7.0], ref[:-1]])
    np.testing.assert_allclose(prev, ref_prev, rtol=2e-5)


def _measured(psi, w_heading, w_tilt=None, tilt=None):
    """Smoother measurements (8 channels) of headings ``psi`` (rad) with the given information."""
    n = len(psi)
    tilt = np.zeros((n, 2)) if tilt is None else tilt
    w_tilt = w_heading if w_tilt is None else w_tilt
    half = np.linalg.norm(tilt, axis=1) / 2
    axis = tilt / np.maximum(2 * half[:, None], 1e-12)
    tq = np.concatenate([np.cos(half)[:, None], np.sin(half)[:, None] * axis], axis=1)
    ch = [np.cos(psi), np.sin(psi), tq[:, 0], tq[:, 1], tq[:, 2], w_heading, w_tilt, (w_heading > 0).astype(float)]
    return tuple(jnp.asarray(c, jnp.float32) for c in ch)


def _params(**kw):
    return kneejax.Params(correction=Smoother(**kw))


def _heading_of(corr):
    w, x, y, z = (np.asarray(c, np.float64) for c in corr)
    return np.unwrap(2 * np.arctan2(z, w))


def test_posterior_mean_is_the_least_squares_path():
    """The two-filter smoother's mean equals the direct solution of the random walk's normal
    equations, ``argmin sum w_t (x_t - z_t)^2 + sum (x_t - x_{t-1})^2 / q`` (a tridiagonal system),
    here for the heading's sine channel, which is linear in the measurements."""
    rng = np.random.default_rng(1)
    n = 300
    psi = 0.3 * np.sin(np.arange(n) / 40) + 0.05 * rng.normal(size=n)
    w = rng.uniform(0, 1, n) * 400.0
    w[120:200] = 0.0
    p = Smoother(heading_rw=0.2)
    q = 0.2**2 / FS
    m = _measured(psi, w)
    out = jax.jit(lambda m: smooth_soa(m, p, FS))(m)
    # normal equations for the sine channel
    z = np.sin(psi)
    A = np.diag(w.astype(np.float64)) + (np.diag(np.r_[1.0, 2 * np.ones(n - 2), 1.0]) - np.eye(n, k=1) - np.eye(n, k=-1)) / q
    x = np.linalg.solve(A, w * z)
    xc = np.linalg.solve(A, w * np.cos(psi))
    np.testing.assert_allclose(_heading_of(out[0]), np.unwrap(np.arctan2(x, xc)), atol=2e-4)


def test_exact_updates_without_information_between_are_case2():
    """The paper's Case 2 is the special case: exact updates (tiny update noise), none between:
    the straight line between updates, held before the first and after the last. (Case 2 blends
    by slerp, the smoother the embedded heading (cos, sin) linearly: they differ by about
    ``theta^3 / 60`` for ``theta`` between neighbouring updates, 0.04 deg at 20 deg, 0.5 deg at 46.)"""
    n = 600
    psi = np.full(n, np.nan)
    ups = {50: 0.2, 51: 0.2, 300: 0.55, 301: 0.55, 520: 0.2}
    w = np.zeros(n)
    for k, v in ups.items():
        psi[k], w[k] = v, 1.0
    psi = np.where(np.isnan(psi), 2.0, psi)  # between updates: garbage with no information
    p = Smoother(update_sd=1e-3)
    m = _measured(psi, w / 1e-3**2)
    corr, since = jax.jit(lambda m: smooth_soa(m, p, FS))(m)
    # Case 2 on the heading-only corrections
    half = jnp.asarray(psi / 2, jnp.float32)
    measured = (jnp.cos(half), jnp.zeros(n), jnp.zeros(n), jnp.sin(half))
    ref, tau, _ = interpolate_corrections_soa(measured, jnp.asarray(w, jnp.float32))
    np.testing.assert_allclose(_heading_of(corr), _heading_of(ref), atol=np.radians(0.1))
    np.testing.assert_array_equal(np.asarray(since)[[50, 300, 520]], 0.0)


def test_gait_frequency_heading_change_is_not_swallowed():
    """Measured heading = a slow drift + a 1 Hz relative heading swing (IE in gait, 8 deg) at full
    quality between updates: the smoothed correction follows the drift and lets through < 1% of the
    swing (time constant hinge_sd / heading_rw, 3.5 s by default)."""
    t = np.arange(int(60 * FS)) / FS
    drift = np.radians(0.5) * t
    swing = np.radians(8.0) * np.sin(2 * np.pi * 1.0 * t)
    p = Smoother()
    w = np.full(len(t), 1.0 / (float(p.hinge_sd) ** 2 * FS))
    corr, _ = jax.jit(lambda m: smooth_soa(m, p, FS))(_measured(drift + swing, w))
    err = _heading_of(corr) - drift
    inner = slice(int(10 * FS), int(50 * FS))
    amp = 2 * np.abs(np.mean(err[inner] * np.sin(2 * np.pi * t[inner])))  # the swing's share in the estimate
    assert amp < 0.01 * np.radians(8.0)
    assert np.max(np.abs(err[inner])) < np.radians(0.3)  # and the drift is tracked


_smooth = jax.jit(lambda m, p: smooth_soa(m, p, FS))


def _swing_passed(p: Smoother, channel: str, f: float = 1.0) -> float:
    """The share of a relative swing at ``f`` Hz (IE or AA in gait) that the smoothed correction
    takes in, measured at quality 1 between updates in the ``"heading"`` or the ``"tilt"`` (about x)."""
    t = np.arange(int(30 * FS)) / FS
    swing = np.radians(8.0) * np.sin(2 * np.pi * f * t)
    w = np.full(len(t), 1.0 / (float(p.hinge_sd) ** 2 * FS))
    if channel == "heading":
        corr, _ = _smooth(_measured(swing, w), p)
        got = _heading_of(corr)
    else:
        tilt = np.stack([swing, np.zeros_like(t)], 1)
        corr, _ = _smooth(_measured(np.zeros_like(t), w, float(p.tilt_share) * w, tilt), p)
        got = 2 * np.arctan2(np.asarray(corr[1], np.float64), np.asarray(corr[0], np.float64))
    inner = slice(int(5 * FS), int(25 * FS))
    return float(2 * np.mean(got[inner] * np.sin(2 * np.pi * f * t[inner])) / np.radians(8.0))


def test_time_constants_and_their_floor_keep_a_gait_cycle_out_of_the_correction():
    """Settings a fit reaches without a floor (a 0.05 s heading time constant: a huge walk, a tiny
    ``hinge_sd``; a 0.13 s tilt one) take most of a 1 Hz swing into the correction;
    :meth:`Smoother.with_min_time_constant` caps the walks at :data:`MIN_TIME_CONSTANT_S`. Each
    passes ``1 / (1 + (2 pi f tau)^2)`` of the swing: the time constants are what they say."""
    fast = Smoother(heading_rw=0.88, tilt_rw=1.0, hinge_sd=0.04)
    capped = fast.with_min_time_constant(MIN_TIME_CONSTANT_S)
    assert float(capped.hinge_sd) == float(fast.hinge_sd)
    np.testing.assert_allclose([float(x) for x in capped.time_constants()], MIN_TIME_CONSTANT_S, rtol=1e-5)
    for p in (fast, capped):
        for channel, tau in zip(("heading", "tilt"), p.time_constants()):
            np.testing.assert_allclose(_swing_passed(p, channel), 1.0 / (1.0 + (2 * np.pi * float(tau)) ** 2), rtol=0.05)
    assert min(_swing_passed(fast, c) for c in ("heading", "tilt")) > 0.5
    default = Smoother()
    assert all(float(x) > MIN_TIME_CONSTANT_S for x in default.time_constants())
    same = lambda a, b: jax.tree.all(jax.tree.map(lambda x, y: bool(np.all(np.asarray(x) == np.asarray(y))), a, b))  # noqa: E731
    assert same(default.with_min_time_constant(MIN_TIME_CONSTANT_S), default) and same(fast.with_min_time_constant(0.0), fast)
    tracked = Tracked(smoother=fast).with_min_time_constant(MIN_TIME_CONSTANT_S)
    assert float(tracked.smoother.heading_rw) == float(capped.heading_rw)


@pytest.mark.parametrize("reverse", [False, True])
def test_piece_states_chain_to_the_one_pass_states(reverse):
    rng = np.random.default_rng(2)
    n = 500
    w = rng.uniform(0, 30, n) * (rng.uniform(size=n) < 0.2)
    m = _measured(rng.normal(scale=0.3, size=n), w, w * 0.1, rng.normal(scale=0.02, size=(n, 2)))
    p = Smoother()
    st = jax.jit(piece_state, static_argnums=(4,))
    whole = st(m, p, FS, SmootherState.empty(), reverse)
    cut = 230
    a, b = tuple(c[:cut] for c in m), tuple(c[cut:] for c in m)
    first, second = (b, a) if reverse else (a, b)
    chained = st(second, p, FS, st(first, p, FS, SmootherState.empty(), reverse), reverse)
    for x, y in zip(jax.tree.leaves(whole), jax.tree.leaves(chained)):
        np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-4)


# --------------------------------------------------------------------------- on simulated sessions
@pytest.fixture(scope="module")
def session(combined_session):
    d, s, cal = combined_session
    return d, Signals.from_session(s), cal


def test_informed_between_updates(session):
    """The whole pipeline with the smoother runs (finite) and has hinge information where the
    strict updates have none."""
    d, sig, cal = session
    one = jax.jit(estimate_signals)(sig, cal, _params())
    assert np.all(np.isfinite(np.asarray(one.angles)))
    assert float(jnp.mean(one.since_update == 0)) > float(one.update_share)


def test_tilt_rate_condition_rejects_aa_near_the_vertical():
    """Both segments vertical and still but the shank turned in AA by 2 deg (within Eq. 11's 3 deg)
    at 20 deg/s: Case 1a holds in the paper's criteria, not with the tilt-rate condition; a common
    tilt of both segments keeps it; with the option off the gate is exactly 1."""
    n = 200
    z = np.array([0.0, 0.0, 1.0])
    g = units.G * z
    acc = np.tile(g, (n, 1))
    nt = ns = np.array([1.0, 0.0, 0.0])  # hinge: x; m = n x z = -y (the AA axis)
    aa_rate = np.zeros((n, 3))
    aa_rate[:, 1] = np.radians(20.0) * np.sin(np.linspace(0, 4 * np.pi, n))
    zero = np.zeros((n, 3))

    def case1a(tw, sw, **kw):
        args = [jnp.asarray(x, jnp.float32) for x in (acc, acc, tw, sw, g, g, nt, ns)]
        return np.asarray(hinge_criteria(*args, kneejax.Params(**kw), fs=jnp.float32(FS)).case1a)

    assert case1a(zero, aa_rate).mean() == 1.0
    assert case1a(zero, aa_rate, still_tilt_rate_max=np.radians(8.0)).mean() < 0.2
    assert case1a(aa_rate, aa_rate, still_tilt_rate_max=np.radians(8.0)).mean() == 1.0
    np.testing.assert_array_equal(case1a(zero, aa_rate), case1a(zero, aa_rate, still_tilt_rate_max=np.inf))
