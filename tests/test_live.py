"""The causal estimator (kneejax.live): chunked = scanned = one call, no future sample, bad input flagged."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from session_cut import cut_signals

import kneejax
from kneejax import live as L
from kneejax.aot import compilations
from kneejax.case2 import Case2State, DriftState, extrapolate_corrections_soa, hold_corrections_soa, interpolate_corrections_soa
from kneejax.orientation import OrientationParams
from kneejax.recurrences import CausalWindows, causal_window_state, ew_causal_mean

#: samples of the fixture session used: the last LEAD of its first trial's movement, then its rest
N, LEAD = 200, 150


def first_sample(session) -> int:
    """Where the fixture slice starts in the whole session."""
    return int(session.trials[0][1]) - LEAD


@pytest.fixture(scope="module")
def short(fe_session):
    """(session slice of N samples, its calibration from the whole session)."""
    _, s, cal = fe_session
    start = first_sample(s)
    return cut_signals(s, start, N), cal


#: id -> (variant, whether the estimator runs its own orientation filters, 9D); compiling a step
#: costs most of this file's time, so the second one (the heaviest state) runs chunks of 10 only
CONFIGS = {"paper-quat": ("paper", False), "tracked-vqf": ("tracked", True)}


@pytest.fixture(scope="module")
def estimators(short):
    s, cal = short
    return {key: L.LiveEstimator(cal, kneejax.Params(correction=variant), fs=s.fs,
                                 orientation=OrientationParams() if own else None, magnetometer=own)
            for key, (variant, own) in CONFIGS.items()}


@pytest.fixture(scope="module", params=list(CONFIGS))
def estimator(request, estimators):
    return estimators[request.param]


@pytest.fixture(scope="module")
def fed(short):
    """``fed(estimator, size)``: the fixture slice fed chunk by chunk from Python (memoised:
    the tests share the compiled steps and their results)."""
    s, _ = short
    memo = {}

    def run(estimator, size):
        key = (id(estimator), size)
        if key not in memo:
            memo[key] = L.replay(estimator, s, size, quaternions=estimator.orientation is None)
        return memo[key]

    return run


@pytest.mark.xla_optimized  # the optimisation level users run, where rounding can differ
@pytest.mark.parametrize(("config", "size"), [("paper-quat", 1), ("paper-quat", 10), ("tracked-vqf", 10)])
def test_scan_equals_chunk_by_chunk(estimators, short, config, size):
    """lax.scan of the step over the recording gives the angles of feeding it chunk by chunk
    from Python to 1e-5 deg (:data:`kneejax.live.SAME_ROUNDING`; 1 float32 step of a 130 deg
    angle is 7.6e-6 deg); feeding it again compiles nothing. Both at this optimisation level (not
    the memoised ``fed``, which other tests fill at theirs)."""
    s, _ = short
    estimator = estimators[config]
    own = estimator.orientation is not None
    angles, flags = L.replay(estimator, s, size, quaternions=not own)
    state = estimator.init()
    chunks = L.Chunk.of_session(s, size, quaternions=not own, magnetometer=own)
    picks = [chunks.at(i) for i in range(3)]  # the slicing's own programs, outside the count
    with compilations() as seen:
        for chunk in picks:
            state, _, _ = estimator.step(state, chunk)
    assert seen == []
    _, scanned, scan_flags = estimator.scan(estimator.init(), chunks)
    assert np.all(np.isfinite(angles))
    np.testing.assert_allclose(np.asarray(scanned).reshape(-1, 3), angles, atol=1e-5, rtol=0)
    np.testing.assert_array_equal(np.asarray(scan_flags).reshape(-1), flags)


def test_chunk_size_does_not_change_the_angles(estimators, fed):
    """Chunks of 1 and of 10 samples are one recording (the state carries everything; float rounding)."""
    estimator = estimators["paper-quat"]
    np.testing.assert_allclose(fed(estimator, 1)[0], fed(estimator, 10)[0], atol=2e-3, rtol=0)


def test_no_future_sample(estimator, short, fed):
    """Changing the samples after k changes no angle up to k."""
    s, _ = short
    own = estimator.orientation is not None
    k = N // 2
    later = {f: np.concatenate([getattr(s, f)[:k], getattr(s, f)[k:][::-1]])
             for f in ("thigh_gyr", "shank_gyr", "thigh_acc", "shank_acc", "thigh_quat", "shank_quat")}
    a, _ = fed(estimator, 10)
    b, _ = L.replay(estimator, dataclasses.replace(s, **later), 10, quaternions=not own)
    np.testing.assert_array_equal(a[:k], b[:k])
    assert not np.allclose(a[k:], b[k:])


def test_nonfinite_samples_flagged_not_leaked(estimator, short):
    """NaN samples in a chunk: flagged and NaN there, finite angles everywhere else, a finite state."""
    s, _ = short
    own = estimator.orientation is not None
    bad = [43, 44, 120]
    gyr = s.thigh_gyr.copy()
    gyr[bad[:2], 1] = np.nan
    quat = s.shank_quat.copy()
    quat[bad[2]] = np.nan
    acc = s.shank_acc.copy()
    acc[bad[2], 0] = np.inf
    spoiled = dataclasses.replace(s, thigh_gyr=gyr, shank_quat=quat, shank_acc=acc)
    angles, flags = L.replay(estimator, spoiled, 10, quaternions=not own)
    flagged = (flags & L.FLAGS.nonfinite) > 0
    expected = np.zeros(len(flags), bool)
    expected[bad[:2]] = True
    expected[bad[2]] = True
    np.testing.assert_array_equal(flagged, expected)
    assert np.all(np.isnan(angles[flagged])) and np.all(np.isfinite(angles[~flagged]))
    state, _, _ = estimator.scan(estimator.init(), L.Chunk.of_session(spoiled, 10, quaternions=not own, magnetometer=own))
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(state))


def test_flags_uncorrected_until_the_first_update(estimators, estimator, fed):
    """Before the first update the correction is the identity and the samples say so."""
    _, flags = fed(estimator, 10)
    update = (flags & L.FLAGS.update) > 0
    np.testing.assert_array_equal((flags & L.FLAGS.uncorrected) > 0, np.cumsum(update) == 0)
    if estimator is estimators["paper-quat"]:  # the slice starts in movement, with updates later
        assert update.any() and not update[0]


def test_causal_paper_equals_offline_at_updates(fe_session, short):
    """At a hard update the correction is the measured one: the causal angles equal the offline
    ones there (the paper's criteria read no window)."""
    _, session, cal = fe_session
    s, _ = short
    p = kneejax.Params(correction="paper")
    cut = slice(first_sample(session), first_sample(session) + N)
    offline = kneejax.estimate(session, cal, p)
    angles, flags = L.replay(L.LiveEstimator(cal, p, fs=s.fs), s, 10)
    update = np.asarray(offline.update)[cut] > 0
    np.testing.assert_array_equal(update, (flags & L.FLAGS.update) > 0)
    np.testing.assert_allclose(angles[update], np.asarray(offline.angles)[cut][update], atol=1e-3)


def test_hold_is_the_last_update():
    """Case 2's causal form on hard weights: the last update's correction, its distance, and the
    identity before the first; in two pieces the same as in one; the offline form's forward half."""
    rng = np.random.default_rng(0)
    q = rng.normal(size=(4, 12)).astype(np.float32)
    q /= np.linalg.norm(q, axis=0)
    weight = np.zeros(12, np.float32)
    weight[[3, 4, 9]] = 1.0
    m = tuple(jnp.asarray(c) for c in q)
    hold = jax.jit(hold_corrections_soa)
    corr, tau, _ = hold(m, jnp.asarray(weight), Case2State.empty())
    corr = np.stack([np.asarray(c) for c in corr])
    last = np.maximum.accumulate(np.where(weight > 0, np.arange(12), -1))
    expected = np.where(last >= 0, q[:, np.maximum(last, 0)], np.array([[1.0], [0.0], [0.0], [0.0]]))
    np.testing.assert_allclose(corr, expected, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(tau), np.where(last >= 0, np.arange(12) - last, np.arange(12) + 1))
    first, _, state = hold(tuple(c[:5] for c in m), jnp.asarray(weight[:5]), Case2State.empty())
    second, _, _ = hold(tuple(c[5:] for c in m), jnp.asarray(weight[5:]), state)
    np.testing.assert_allclose(np.concatenate([np.stack(first), np.stack(second)], axis=1), corr, atol=1e-6)
    _, tau_p, _ = jax.jit(interpolate_corrections_soa)(m, jnp.asarray(weight))
    np.testing.assert_array_equal(np.asarray(tau_p), np.asarray(tau))


def test_causal_window_in_chunks():
    """The one-sided window: by hand on a step, the same in chunks as in one call, and
    CausalWindows hands each window its own state in call order."""
    x = jnp.asarray([0.0, 0.0, 1.0, 1.0, 1.0], jnp.float32)
    w = jnp.asarray([1.0, 1.0, 1.0, 0.0, 1.0], jnp.float32)
    lam = np.exp(-1.0 / 2.0)
    (mean,), _ = ew_causal_mean((x,), w, 2.0)
    s, ws, expected = 0.0, 0.0, []
    for xi, wi in zip(np.asarray(x), np.asarray(w)):
        s, ws = lam * s + wi * xi, lam * ws + wi
        expected.append(s / ws)
    np.testing.assert_allclose(np.asarray(mean), expected, rtol=1e-6)
    (head,), state = ew_causal_mean((x[:2],), w[:2], 2.0)
    (tail,), _ = ew_causal_mean((x[2:],), w[2:], 2.0, state)
    np.testing.assert_allclose(np.concatenate([head, tail]), mean, rtol=1e-6)
    windows = CausalWindows((causal_window_state(1), state))
    windows((x[2:],), w[2:], 2.0)
    np.testing.assert_allclose(np.asarray(windows((x[2:],), w[2:], 2.0)[0]), np.asarray(tail), rtol=1e-6)
    with pytest.raises(ValueError, match="2 causal window states given, 0 windows read"):
        CausalWindows((state, state)).states  # noqa: B018


def test_extrapolation_follows_a_linear_drift():
    """Case 2's causal form on a heading drifting at a constant rate: the identity before the first
    update, each update's correction at it, the gaps bridged far closer than a hold; in chunks as
    in one call."""
    fs, rate, n = 10.0, 1e-3, 300  # rad per sample
    t = np.arange(n, dtype=np.float32)
    psi = rate * t
    m = (jnp.asarray(np.cos(psi / 2)), jnp.zeros(n), jnp.zeros(n), jnp.asarray(np.sin(psi / 2)))
    weight = np.zeros(n, np.float32)
    weight[[3, 4, 5, 100, 101, 102, 200, 201, 202]] = 1.0
    run = jax.jit(extrapolate_corrections_soa)
    corr, tau, _ = run(m, jnp.asarray(weight), DriftState.empty(), fs, 30.0)
    heading = 2 * np.arctan2(np.asarray(corr[3]), np.asarray(corr[0]))
    np.testing.assert_allclose(heading[:3], 0.0, atol=1e-7)
    np.testing.assert_allclose(heading[weight > 0], psi[weight > 0], atol=1e-6)
    hold_error = np.abs(psi[290] - psi[202])
    assert np.abs(heading[290] - psi[290]) < 0.2 * hold_error
    head, _, state = run(tuple(c[:150] for c in m), jnp.asarray(weight[:150]), DriftState.empty(), fs, 30.0)
    tail, _, _ = run(tuple(c[150:] for c in m), jnp.asarray(weight[150:]), state, fs, 30.0)
    np.testing.assert_allclose(np.concatenate([np.stack(head), np.stack(tail)], axis=1), np.stack(corr), atol=1e-6)
    assert np.asarray(tau)[290] == 88


def test_a_chunk_without_quaternions_is_refused(estimators, short):
    """Without its own filters the estimator needs the sensors' quaternions: a clear error."""
    s, _ = short
    chunk = L.Chunk.of_session(s, 10, quaternions=False).at(0)
    with pytest.raises(ValueError, match="no thigh_quat, shank_quat"):
        estimators["paper-quat"].step(estimators["paper-quat"].init(), chunk)
