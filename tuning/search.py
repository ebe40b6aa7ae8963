"""The baseline a user would otherwise run: grid or random search on the hard path.

Both score candidates with the same hard-path loss as :mod:`tuning.fit` (one pipeline pass over
the training set per candidate) in the same coordinates (:class:`~tuning.loss.Tunable`): the
grid over the four thresholds (optionally with the stationary rate condition's limit), the random
search over the thresholds and, optionally, the hinge-axis offsets and the rate condition (limit
and window): the same box the gradient fit moves in.
"""

from __future__ import annotations

import dataclasses
import itertools
import time

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .loss import TrainingSet, Tunable, hard_rms


@dataclasses.dataclass
class SearchResult:
    tunable: Tunable
    hard_loss: float
    n_evaluations: int
    seconds: float
    history: list  # best-so-far hard loss after each evaluation


def _run(data, candidates, verbose, print_fn, label):
    t0 = time.perf_counter()
    best, best_loss, history = None, np.inf, []
    n = len(candidates)
    for k, cand in enumerate(candidates):
        val, _ = hard_rms(cand, data)
        if np.isfinite(val) and val < best_loss:
            best, best_loss = cand, val
        history.append(best_loss)
        if verbose and ((k + 1) % max(n // 10, 1) == 0 or k + 1 == n):
            print_fn(f"  {label}: {k + 1}/{n} evaluations, best hard-path RMS {best_loss:.3f} deg", flush=True)
    return SearchResult(best, float(best_loss), n, time.perf_counter() - t0, history)


def grid_search(data: TrainingSet, levels=(-0.6, 0.0, 0.6), still_rate: bool = False, verbose=True, print_fn=print,
                base: Tunable | None = None) -> SearchResult:
    """Full grid over the four thresholds and, with ``still_rate``, the stationary rate condition's
    limit; ``levels`` are values of ``tanh(u)``, i.e. exponents of :data:`~tuning.loss.SPAN` (the
    default 3 levels: factors 0.25, 1, 4 of the paper's values, ``1 - align_min`` likewise, and of
    :data:`~tuning.loss.STILL_RATE_CENTRE`, 2 / 8 / 32 deg/s; 81 evaluations, or 243 with
    ``still_rate``; the paper's thresholds are among them). Window and hinge offsets stay at
    their defaults (a grid over ten dimensions is out of reach: that is what
    :func:`random_search` is for). ``base``: the point whose thresholds the grid replaces (its
    correction variant and offset sharing kept; default the paper's)."""
    base = Tunable.paper() if base is None else base
    u = np.arctanh(np.asarray(levels, np.float64))
    cands = []
    for c in itertools.product(u, repeat=5 if still_rate else 4):
        t = eqx.tree_at(lambda t: t.thresholds, base, jnp.asarray(c[:4], jnp.float32))
        if still_rate:
            t = eqx.tree_at(lambda t: (t.still_rate, t.still_rate_on), t, (jnp.float32(c[4]), jnp.float32(1.0)))
        cands.append(t)
    return _run(data, cands, verbose, print_fn, "grid search")


def random_search(data: TrainingSet, n: int = 100, seed: int = 0, axes_deg: float = 0.0, still_rate: bool = False,
                  verbose=True, print_fn=print, base: Tunable | None = None) -> SearchResult:
    """``n`` candidates in the box the gradient fit moves in: ``tanh(u)`` uniform in (-0.9, 0.9)
    per threshold; if ``axes_deg > 0``, hinge offsets uniform in +-``axes_deg``; with
    ``still_rate``, the rate condition on with ``tanh`` of its limit and of its window uniform in
    (-0.9, 0.9) too (1-63 deg/s, 0.14-1.7 s). ``base`` (default the paper's point) is the first
    candidate; the others keep its correction variant and offset sharing."""
    rng = np.random.default_rng(seed)
    base = Tunable.paper() if base is None else base
    cands = [base]
    for _ in range(n - 1):
        u = np.arctanh(rng.uniform(-0.9, 0.9, 4))
        h = rng.uniform(-axes_deg, axes_deg, (2, 2)) if axes_deg > 0 else np.zeros((2, 2))
        t = eqx.tree_at(lambda t: (t.thresholds, t.hinge_offsets), base, (jnp.asarray(u, jnp.float32), jnp.asarray(h, jnp.float32)))
        if still_rate:
            r, w = np.arctanh(rng.uniform(-0.9, 0.9, 2))
            t = eqx.tree_at(lambda t: (t.still_rate, t.window, t.still_rate_on), t, (jnp.float32(r), jnp.float32(w), jnp.float32(1.0)))
        cands.append(t)
    return _run(data, cands, verbose, print_fn, "random search")
