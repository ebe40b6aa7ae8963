"""Long recordings in pieces: the exact Case 2 states at the borders, and the whole pipeline
(every variant's pieces against one call: tests/test_variant_suite.py)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import kneejax
from kneejax.case2 import Case2State, case2_summary, interpolate_corrections_soa
from kneejax.estimator import Signals
from kneejax.long import context_samples, estimate_long


def _pieces_interpolation(measured, weight, valid, cuts):
    """Case 2 over pieces ``[cuts[i], cuts[i+1])``: summaries first, chained, then each piece."""
    bounds = list(zip(cuts[:-1], cuts[1:]))
    part = lambda x, a, b: x[a:b]  # noqa: E731
    summary, interpolate = jax.jit(case2_summary), jax.jit(interpolate_corrections_soa)
    sums = [summary(tuple(part(m, a, b) for m in measured), weight[a:b], valid[a:b]) for a, b in bounds]
    before = [Case2State.empty()]
    for fwd, _ in sums[:-1]:
        before.append(before[-1].then(fwd))
    after = [Case2State.empty()]
    for _, bwd in sums[:0:-1]:
        after.append(after[-1].then(bwd))
    after.reverse()
    outs = [interpolate(tuple(part(m, a, b) for m in measured), weight[a:b], bf, af, valid[a:b])
            for (a, b), bf, af in zip(bounds, before, after)]
    return tuple(jnp.concatenate([o[0][i] for o in outs]) for i in range(4)), jnp.concatenate([o[1] for o in outs])


@pytest.mark.parametrize("soft", [False, True])
def test_case2_in_pieces_equals_one_pass(soft):
    """Hard (0/1, long gaps across borders, none in a whole piece) and soft weights; padding at the end."""
    rng = np.random.default_rng(3)
    n = 300
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.sign(q[:, :1])
    if soft:
        w = rng.uniform(0.0, 0.3, n)
    else:
        w = np.zeros(n)
        w[[5, 6, 40, 41, 42, 250]] = 1.0  # no update at all in [60, 240): a gap across three pieces
    valid = np.ones(n)
    valid[-20:] = 0.0
    w = w * valid
    measured = tuple(jnp.asarray(q[:, i], jnp.float32) for i in range(4))
    w, valid = jnp.asarray(w, jnp.float32), jnp.asarray(valid, jnp.float32)
    c1, tau1, _ = jax.jit(interpolate_corrections_soa)(measured, w, valid=valid)
    c2, tau2 = _pieces_interpolation(measured, w, valid, [0, 60, 120, 180, 240, n])
    np.testing.assert_allclose(np.stack(c1, -1), np.stack(c2, -1), atol=2e-6)
    np.testing.assert_allclose(tau1, tau2, atol=1e-3)


def test_context_only_where_a_two_sided_window_is_used():
    assert context_samples(kneejax.Params(), 128.0) == 0
    assert context_samples(kneejax.Params(correction="absolute"), 128.0) == 0
    one = context_samples(kneejax.Params(correction="robust"), 128.0)
    assert one == 40 * 64
    assert context_samples(kneejax.Params(still_rate_max=0.2, correction="windowed"), 128.0) == 2 * one


def test_soft_path_in_pieces_equals_one_call(combined_session):
    _, s, cal = combined_session
    sig = Signals.from_session(s)
    params = kneejax.Params(temperature=0.05)
    one = kneejax.estimate(sig, cal, params, piece=None)
    long = estimate_long(sig, cal, params, piece=2048)
    np.testing.assert_allclose(np.asarray(long.fe), np.asarray(one.fe), atol=2e-3)
    np.testing.assert_allclose(np.asarray(long.update), np.asarray(one.update), atol=1e-5)


def test_estimate_long_rejects_a_batch(combined_session):
    _, s, cal = combined_session
    sig = Signals.from_session(s)
    batch = jax.tree_util.tree_map(lambda x: x[None], sig)
    with pytest.raises(ValueError, match="one recording"):
        estimate_long(batch, cal)


def test_large_batch_in_groups_equals_one_call(combined_session):
    _, s, cal = combined_session
    batch, lengths = kneejax.batch_windows(s, s.trials)
    trials, n = batch.valid.shape
    assert trials == 3
    one = kneejax.estimate(batch, cal, piece=None)
    grouped = kneejax.estimate(batch, cal, piece=2 * n)  # groups of 2: the second padded
    for k in ("fe", "ie", "aa", "update", "since_update", "update_share", "longest_gap_s"):
        np.testing.assert_array_equal(np.asarray(getattr(grouped, k)), np.asarray(getattr(one, k)))
    assert grouped.fe.shape == (trials, n)
