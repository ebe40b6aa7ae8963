"""Batches: padded windows of a session (trials), groups of bounded size, and cohorts of
recordings of assorted lengths in a handful of padded shapes (length buckets), split over devices."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import aot, cache
from .calibration import Calibration
from .estimator import PIECE, Result, Signals, estimate_batch, estimate_one, estimate_signals, session_fields, take
from .long import estimate_long
from .params import Params
from .session import Session
from .shapes import BUCKET_BASE, BUCKET_FACTOR, bucket_length, fine_bucket_length, pad_rows  # noqa: F401 (re-exported)


def estimate_groups(batch: Signals, calibration: Calibration, params: Params, group: int) -> Result:
    """A batch of trials in groups of at most ``group``, one compiled call per group.

    The groups are balanced (500 trials at most 52 each: 10 groups of 50) and cut by slicing; only
    a last, shorter group is padded, with invalid copies of the last trial, so every call has one
    shape: memory bounded by the group, at the speed of one call of the whole batch and faster
    than a ``lax.map`` over the groups (figures in docs/performance.md).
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


def window_index(windows: np.ndarray, length: int) -> np.ndarray:
    """(K, length) sample indices of ``[start, stop)`` windows padded to ``length``: each window's
    samples, then its last sample repeated (the layout of :func:`batch_windows`)."""
    windows = np.asarray(windows, dtype=np.int64)
    return windows[:, :1] + np.minimum(np.arange(length)[None, :], windows[:, 1:] - windows[:, :1] - 1)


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
    idx = window_index(windows, m)
    return take(fields, idx, np.arange(m)[None, :] < lengths[:, None], session.fs), lengths


# --------------------------------------------------------------------------- cohorts of recordings
def group_size(length: int, n_devices: int = 1, budget: int = PIECE) -> int:
    """Recordings of one padded ``length`` per compiled call: about ``budget`` samples (bounded
    memory, as :func:`estimate_groups`), a multiple of ``n_devices`` (each device gets whole
    recordings)."""
    per_call = max(1, budget // length)
    return n_devices * -(-per_call // n_devices)


def padded_fields(session: Session, length: int) -> dict[str, np.ndarray]:
    """A recording's signals as float32 host arrays padded to ``length`` samples (copies of the last
    sample), with ``valid`` (False on the padding) and ``fs``: one row of a cohort's batch."""
    n = session.n
    if n > length:
        raise ValueError(f"{session.source}: {n} samples do not fit a padded length of {length}")
    out = {k: pad_rows(v.astype(np.float32, copy=False), length) for k, v in session_fields(session).items()}
    out["valid"] = np.arange(length) < n
    out["fs"] = np.float32(session.fs)
    return out


@functools.partial(jax.jit, static_argnums=1)
def pad_signals(signals: Signals, length: int) -> Signals:
    """One recording's :class:`Signals` padded to ``length`` samples: copies of its last sample,
    not ``valid``. Jitted (a small program per pair of lengths): on the device, without a round
    trip through host memory (docs/performance.md)."""
    n = signals.valid.shape[-1]

    def pad(x):
        if x.ndim == 0 or x.shape[0] != n:
            return x
        tail = jnp.zeros_like(x[:1]) if x.dtype == jnp.bool_ else x[-1:]
        return jnp.concatenate([x, jnp.broadcast_to(tail, (length - n,) + x.shape[1:])])

    return jax.tree_util.tree_map(pad, signals)


@functools.partial(jax.jit, static_argnums=1)
def cut_result(result: Result, n: int) -> Result:
    """A one-recording :class:`Result` of a padded call, its per-sample fields cut back to their first ``n`` samples."""
    length = result.fe.shape[0]
    return jax.tree_util.tree_map(lambda x: x[:n] if x.ndim and x.shape[0] == length else x, result)


def estimate_bucketed(signals: Signals, calibration: Calibration, params: Params, most: int | None = PIECE) -> Result:
    """One recording's estimate (:func:`kneejax.estimator.estimate_one`) padded to its
    :func:`fine_bucket_length` and cut back: recordings of any length in a bucket call one compiled
    program. Padding never triggers an update and Case 2 holds the last correction over it, so the
    angles equal the unpadded call's to float rounding (tests/test_batching.py). Traced inputs (the
    caller's own ``jit`` / ``grad``, which compiles for their shape anyway) are not padded, nor
    past ``most`` samples (the caller's bound on a call's memory)."""
    n = signals.valid.shape[-1]
    length = fine_bucket_length(n)
    if length == n or (most is not None and length > most) or any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves((signals, calibration, params))):
        return estimate_one(signals, calibration, params)
    return cut_result(estimate_one(pad_signals(signals, length), calibration, params), n)


def recording_sharding():
    """``(NamedSharding, device count)``: a cohort's batch split over all JAX devices along its
    first (recording) axis, on a 1-D mesh; the rest of each array stays whole on its device."""
    devices = np.asarray(jax.devices())
    return NamedSharding(Mesh(devices, ("recording",)), PartitionSpec("recording")), len(devices)


#: the estimator over a batch of recordings, each with its own calibration (Params shared)
estimate_recordings = aot.persistent(jax.jit(jax.vmap(estimate_signals, in_axes=(0, 0, None))), "estimate_recordings")


def _stack_rows(rows: list, size: int):
    """Stack ``rows`` (pytrees of host arrays) into one batch of ``size``, repeating the last row."""
    rows = list(rows) + [rows[-1]] * (size - len(rows))
    return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *rows)


def estimate_padded(rows: list[dict], calibrations: list[Calibration], params: Params, size: int,
                    lengths: list[int]) -> list[Result]:
    """Recordings padded to one length (:func:`padded_fields`) in one vmapped call of ``size`` rows,
    split over the devices (:func:`recording_sharding`); each recording's :class:`Result`, cut back
    to its own ``lengths[i]`` samples.

    Rows beyond ``len(rows)`` repeat the last recording with no valid samples. Padding never
    triggers an update and Case 2 holds the last correction over it, so each recording's angles
    equal its unpadded estimate to float rounding (tests/test_batching.py).
    """
    k = len(rows)
    batch = _stack_rows(rows, size)
    batch["valid"] &= (np.arange(size) < k)[:, None]
    signals = Signals(**{k: jnp.asarray(v) for k, v in batch.items()})
    cal = _stack_rows([jax.tree_util.tree_map(np.asarray, c) for c in calibrations], size)
    sharding, n_devices = recording_sharding()
    if n_devices > 1:
        signals, cal = jax.device_put((signals, cal), sharding)
    result = jax.tree_util.tree_map(np.asarray, estimate_recordings(signals, cal, params))
    out = []
    for i, n in enumerate(lengths):
        one = jax.tree_util.tree_map(lambda x: x[i], result)
        out.append(jax.tree_util.tree_map(lambda x: jnp.asarray(x[:n] if x.ndim else x), one))
    return out


def estimate_cohort(sessions: list[Session], calibrations, params: Params | None = None,
                    base: int = BUCKET_BASE, factor: int = BUCKET_FACTOR) -> list[Result]:
    """FE, IE, AA of many recordings of assorted lengths, each with its own calibration.

    Recordings are padded to a handful of lengths (:func:`bucket_length`) and estimated in
    vmapped calls of :func:`group_size` recordings per length, split over all devices, so a
    cohort compiles one shape per length bucket, not one per recording; a recording longer than
    :data:`PIECE` goes through :func:`kneejax.long.estimate_long` on its own. Each result equals
    ``kneejax.estimate(session, calibration, params)`` to float rounding.

    Args:
        sessions: recordings with orientations (:func:`kneejax.api.with_orientation`).
        calibrations: one :class:`Calibration` per recording, or one for all.
        params: shared by all recordings; the paper's defaults if ``None``.
    """
    cache.ensure()
    params = Params.default() if params is None else params
    if isinstance(calibrations, Calibration):
        calibrations = [calibrations] * len(sessions)
    if len(calibrations) != len(sessions):
        raise ValueError(f"{len(sessions)} sessions but {len(calibrations)} calibrations")
    _, n_devices = recording_sharding()
    results: list = [None] * len(sessions)
    buckets: dict[int, list[int]] = {}
    for i, s in enumerate(sessions):
        if s.n > PIECE:
            results[i] = estimate_long(Signals.from_session(s), calibrations[i], params)
        else:
            buckets.setdefault(bucket_length(s.n, base, factor), []).append(i)
    for length, members in sorted(buckets.items()):
        size = group_size(length, n_devices)
        for start in range(0, len(members), size):
            idx = members[start:start + size]
            rows = [padded_fields(sessions[i], length) for i in idx]
            done = estimate_padded(rows, [calibrations[i] for i in idx], params, size, [sessions[i].n for i in idx])
            for i, r in zip(idx, done):
                results[i] = r
    return results
