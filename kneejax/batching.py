"""Batches of trials: padded windows of a session, and groups of bounded size."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .calibration import Calibration
from .estimator import Result, Signals, estimate_batch, session_fields, take
from .params import Params
from .session import Session

#: samples per compiled call of :func:`kneejax.estimate`: a longer recording is processed in pieces of this
#: length (:func:`kneejax.long.estimate_long`; 17 min at 128 Hz), a larger batch of trials in groups of at most
#: this many samples (bounded memory; calls of this size also stay in the CPU's caches,
#: docs/performance.md)
PIECE = 1 << 17


def estimate_groups(batch: Signals, calibration: Calibration, params: Params, group: int) -> Result:
    """A batch of trials in groups of at most ``group``, one compiled call per group.

    The groups are balanced (500 trials at most 52 each: 10 groups of 50) and cut by slicing; only
    a last, shorter group is padded, with invalid copies of the last trial, so every call has one
    shape. As fast as one call of the whole batch (within the benchmark's noise) with memory
    bounded by the group, and twice as fast as a ``lax.map`` over the groups (docs/performance.md).
    """
    trials = batch.valid.shape[0]
    n_groups = -(-trials // group)
    size = -(-trials // n_groups)
    parts = []
    for start in range(0, trials, size):
        sub = jax.tree_util.tree_map(lambda x: x[start:start + size], batch)
        short = size - sub.valid.shape[0]
        if short:
            sub = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], short, axis=0)]), sub)
            sub = dataclasses.replace(sub, valid=sub.valid & (jnp.arange(size) < size - short)[:, None])
        parts.append(estimate_batch(sub, calibration, params))
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs)[:trials], *parts)


def batch_windows(session: Session, windows: np.ndarray, length: int | None = None) -> tuple[Signals, np.ndarray]:
    """Cut ``[start, stop)`` windows of a session into one padded batch of :class:`Signals`.

    Padding repeats the window's last sample and is marked invalid. Returns the batch and the
    window lengths.
    """
    windows = np.asarray(windows, dtype=np.int64)
    lengths = windows[:, 1] - windows[:, 0]
    m = int(lengths.max()) if length is None else int(length)
    if m < lengths.max():
        raise ValueError(f"length {m} is shorter than the longest window ({lengths.max()})")
    fields = session_fields(session)
    idx = windows[:, :1] + np.minimum(np.arange(m)[None, :], lengths[:, None] - 1)
    return take(fields, idx, np.arange(m)[None, :] < lengths[:, None], session.fs), lengths
