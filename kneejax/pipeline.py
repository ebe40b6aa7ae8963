"""The estimator: the paper's method as one jit-compiled, vmappable function.

Read in the order of the method::

    signals, calibration, params
      -> hinge criteria (Eqs. 10-13)            kneejax.criteria
      -> corrections at updates (Eqs. 6-8)       kneejax.correction
      -> interpolation between updates (Case 2)  kneejax.correction
      -> R_AT/AS (Eq. 9) -> FE, IE, AA           kneejax.angles

:func:`estimate_signals` is the pure function (jit / vmap / grad through it);
:func:`estimate` is the user entry point: it takes a :class:`~kneejax.session.Session` or
:class:`Signals` (with or without a leading trial axis), compiles once per shape, and returns a
:class:`Result` pytree.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Mapping, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from . import units
from .angles import decompose_xzy_c, knee_rotation_c
from ._xla import stage, stage_token
from .calibration import Calibration, calibrate_windows
from .correction import (
    Case2State,
    aligned_correction_c,
    case2_summary,
    continuous_signs_c,
    heading_correction_c,
    hinge_axes_in_world_c,
    interpolate_corrections_c,
    smoothed_correction_c,
)
from .rotations import c_quat_from_two_vectors, split
from .criteria import hinge_criteria
from .params import Params
from .session import Session


class RESULTS(eqx.Enumeration):
    """Result codes of :func:`estimate` (as ``optimistix.RESULTS``)."""

    successful = ""
    no_updates = (
        "the hinge criteria (Eqs. 10-13) never held: no world-frame correction could be computed, "
        "the angles are the uncorrected Eq. 5"
    )


class Signals(eqx.Module):
    """The per-sample inputs of the estimator (SI units, sensor frames), optionally batched.

    ``valid`` marks real samples; padding (``False``) never triggers an update, so unequal trials
    can share one batch.
    """

    thigh_gyr: Float[Array, "*B N 3"]
    shank_gyr: Float[Array, "*B N 3"]
    thigh_acc: Float[Array, "*B N 3"]
    shank_acc: Float[Array, "*B N 3"]
    thigh_quat: Float[Array, "*B N 4"]
    shank_quat: Float[Array, "*B N 4"]
    valid: Bool[Array, "*B N"]
    fs: Float[Array, "*B"]

    @classmethod
    def from_session(cls, session: Session, start: int = 0, stop: int | None = None) -> "Signals":
        """The samples ``[start, stop)`` of a session, as float32 JAX arrays."""
        idx = np.arange(session.n)[start:stop]
        return _take(_session_fields(session), idx, np.ones(len(idx), bool), session.fs)


class Result(eqx.Module):
    """Output of :func:`estimate` (a leading trial axis on every field when batched).

    Attributes:
        fe, ie, aa: knee angles in degrees (``R_AT/AS = Rx(FE) Rz(IE) Ry(AA)``).
        case1a, case1b: Case 1a / 1b weights per sample (0/1 on the hard path).
        correction_wxyz: ``C_WT/WS`` per sample (unit quaternions, shank world -> thigh world)
            as its four components ``(w, x, y, z)``; :attr:`correction` stacks them.
        since_update: samples since the previous update (before the first: since the start).
        update_share: share of valid samples that are updates.
        longest_gap_s: longest stretch without an update, s.
        calibration_residual: the hinge fit's RMS residual, rad/s.
        result: a :class:`RESULTS` code.
    """

    fe: Float[Array, "*B N"]
    ie: Float[Array, "*B N"]
    aa: Float[Array, "*B N"]
    case1a: Float[Array, "*B N"]
    case1b: Float[Array, "*B N"]
    correction_wxyz: tuple[Float[Array, "*B N"], Float[Array, "*B N"], Float[Array, "*B N"], Float[Array, "*B N"]]
    since_update: Float[Array, "*B N"]
    update_share: Float[Array, "*B"]
    longest_gap_s: Float[Array, "*B"]
    calibration_residual: Float[Array, "*B"]
    result: RESULTS

    @property
    def angles(self) -> Float[Array, "*B N 3"]:
        """``[FE, IE, AA]`` in degrees, stacked (outside the compiled function, see PERFORMANCE)."""
        return jnp.stack([self.fe, self.ie, self.aa], axis=-1)

    @property
    def correction(self) -> Float[Array, "*B N 4"]:
        """``C_WT/WS`` per sample as unit quaternions ``(w, x, y, z)``, stacked outside the compiled
        function: a stacked output inside it makes XLA recompute the Case 2 slerp once per
        component and again for Eq. 9 (about a third of the hard path's time, docs/performance.md)."""
        return jnp.stack(self.correction_wxyz, axis=-1)

    @property
    def update(self) -> Float[Array, "*B N"]:
        """Update weight (Case 1a or 1b)."""
        return self.case1a + self.case1b


class _Updates(NamedTuple):
    """The per-sample outputs of the hinge criteria (Eqs. 10-13) and of Eqs. 6-8."""

    case1a: Float[Array, " N"]
    case1b: Float[Array, " N"]
    measured: tuple  # C_WT/WS at every sample (w, x, y, z), used where the update weight > 0
    thigh_quat: tuple
    shank_quat: tuple
    valid: Float[Array, " N"]

    @property
    def weight(self) -> Float[Array, " N"]:
        return self.case1a + self.case1b

    def trim(self, context: int) -> "_Updates":
        """Without ``context`` samples at either end (the context of a piece, :func:`estimate_long`)."""
        if not context:
            return self
        cut = lambda x: x[context:-context]  # noqa: E731
        return _Updates(*(tuple(map(cut, f)) if isinstance(f, tuple) else cut(f) for f in self))

    def chained(self, ref=None) -> "_Updates":
        """With the measured corrections' signs chained, each in its predecessor's hemisphere
        (:func:`~kneejax.correction.continuous_signs_c`; ``ref``: the last one before a piece)."""
        return self._replace(measured=continuous_signs_c(self.measured, ref))


def _updates(signals: Signals, calibration: Calibration, params: Params) -> _Updates:
    """Hinge criteria (Eqs. 10-13) and the correction measured at every sample (Eqs. 6-8)."""
    valid = signals.valid.astype(signals.thigh_acc.dtype)
    token = stage_token(params)

    def criteria(s, c, params, valid):
        crit = hinge_criteria(s.thigh_acc, s.shank_acc, s.thigh_gyr, s.shank_gyr, c.a0_thigh, c.a0_shank,
                              c.n_thigh, c.n_shank, params, fs=s.fs, valid=valid)
        return crit.case1a * valid, crit.case1b * valid

    # every step with several consumers is a stage: computed once, not in each consumer
    # (kneejax._xla); the per-sample chain runs on component tuples (w, x, y, z): nothing is
    # stacked until the outputs (stacking inside the chain makes XLA recompute it per column)
    case1a, case1b = stage(criteria, signals, calibration, params, valid, token=token)
    thigh_quat, shank_quat = split(signals.thigh_quat), split(signals.shank_quat)
    a, b = stage(hinge_axes_in_world_c, thigh_quat, shank_quat, split(calibration.n_thigh), split(calibration.n_shank),
                 token=token)
    if params.correction == "absolute":
        measured = stage(c_quat_from_two_vectors, a, b, token=token)  # Eqs. 6-8 literally
    elif params.correction == "heading":
        measured = stage(heading_correction_c, a, b, token=token)  # about the shared vertical only
    elif params.correction == "windowed":
        # heading and tilt fitted over a window of updates (docs/corrections.md)
        measured = smoothed_correction_c(stage(aligned_correction_c, a, b, token=token), case1a + case1b,
                                         params.window_s * signals.fs)
    else:  # "paper", and "robust" (the paper's correction with the stationary rate condition)
        measured = stage(aligned_correction_c, a, b, token=token)  # heading first, then Eqs. 6-8 on the rest
    return _Updates(case1a, case1b, measured, thigh_quat, shank_quat, valid)


def _result(u: _Updates, calibration: Calibration, params: Params, fs, before=None, after=None) -> Result:
    """Case 2 between the updates, Eq. 9 and the decomposition; ``before`` / ``after``: the Case 2
    states at the borders of a piece of a longer recording (:class:`~kneejax.correction.Case2State`)."""
    weight = u.weight
    token = stage_token(params)
    corr, tau_p, _ = interpolate_corrections_c(u.measured, weight, before, after, u.valid, token=token)
    q = stage(knee_rotation_c, u.thigh_quat, u.shank_quat, split(calibration.q_at_t), split(calibration.q_as_s),
              None if params.correction == "none" else corr, token=token)
    fe, ie, aa = decompose_xzy_c(q)
    n_valid = jnp.maximum(jnp.sum(u.valid), 1.0)
    share = jnp.sum(weight) / n_valid
    longest = jnp.max(tau_p * u.valid) / fs
    return Result(
        fe=units.rad2deg(fe),
        ie=units.rad2deg(ie),
        aa=units.rad2deg(aa),
        case1a=u.case1a,
        case1b=u.case1b,
        correction_wxyz=tuple(corr),
        since_update=tau_p,
        update_share=share,
        longest_gap_s=longest,
        calibration_residual=calibration.residual_rms,
        result=RESULTS.where(jnp.sum(weight) > 0, RESULTS.successful, RESULTS.no_updates),
    )


def estimate_signals(signals: Signals, calibration: Calibration, params: Params) -> Result:
    """The whole per-sample pipeline for one recording (pure; jit / vmap / grad friendly)."""
    return _result(_updates(signals, calibration, params).chained(), calibration, params, signals.fs)


# plain jax.jit: every leaf of Signals, Calibration and Params is an array (Params' variant is a
# static field), and its dispatch costs ~2 ms less per call than eqx.filter_jit's
_estimate_one = jax.jit(estimate_signals)
_estimate_batch = jax.jit(jax.vmap(estimate_signals, in_axes=(0, None, None)))


def _orientations(session: Session):
    """The session's orientation quaternions, or kneejax's own filter's where it has none."""
    if session.thigh_quat is not None and session.shank_quat is not None:
        return session.thigh_quat, session.shank_quat
    s = with_orientation(session, recompute=True)
    return s.thigh_quat, s.shank_quat


def with_orientation(session: Session, recompute: bool = False) -> Session:
    """The session with orientation quaternions from :func:`kneejax.orientation.estimate_orientation`.

    Only where the session has none, or for both IMUs when ``recompute`` (``estimate
    --orientation recompute``): 9D (heading from the magnetometer) when both IMUs have one, 6D
    otherwise. Each IMU's world frame is its own; the correction aligns them.
    """
    if not recompute and session.thigh_quat is not None and session.shank_quat is not None:
        return session
    from .orientation import estimate_pair

    q_t, q_s = estimate_pair(session.thigh_gyr, session.shank_gyr, session.thigh_acc, session.shank_acc,
                             session.fs, session.thigh_mag, session.shank_mag)
    return dataclasses.replace(session, thigh_quat=q_t, shank_quat=q_s)


def calibrate(session: Session) -> Calibration:
    """Calibration from a session's ``still`` and ``hinge_cal`` windows (Section 2.2, Eqs. 1-4).

    The session may be the recording itself or a separate calibration recording.
    """
    still = session.window("still")
    cal = session.window("hinge_cal")
    thigh_quat, shank_quat = _orientations(session)
    return calibrate_windows(
        session.thigh_acc[still],
        session.shank_acc[still],
        session.thigh_gyr[cal],
        session.shank_gyr[cal],
        thigh_quat[cal],
        shank_quat[cal],
        fs=session.fs,
    )


#: samples per compiled call of :func:`estimate`: a longer recording is processed in pieces of this
#: length (:func:`estimate_long`; 17 min at 128 Hz), a larger batch of trials in groups of at most
#: this many samples (bounded memory; calls of this size also stay in the CPU's caches,
#: docs/performance.md)
PIECE = 1 << 17
#: context each side of a piece, in time constants of each two-sided window in use (exp(-40) ~ 4e-18)
_CONTEXT_TAUS = 40.0
_SIGNAL_FIELDS = ("thigh_gyr", "shank_gyr", "thigh_acc", "shank_acc", "thigh_quat", "shank_quat")


def estimate(
    session: Session | Signals,
    calibration: Calibration | None = None,
    params: Params | None = None,
    piece: int | None = PIECE,
) -> Result:
    """FE, IE, AA (degrees) of a session or of a batch of trials.

    Args:
        session: a :class:`Session` (calibrated from its own windows unless ``calibration`` is
            given) or :class:`Signals`, optionally with a leading trial axis (then the trials are
            vmapped and share one calibration).
        calibration: from :func:`calibrate`; required for :class:`Signals`.
        params: thresholds and variant; the paper's defaults if ``None``.
        piece: a single recording longer than this many samples is processed in pieces by
            :func:`estimate_long`, a batch of trials in groups of at most this many samples
            (bounded memory, the same result); ``None``: always in one call.

    Compiled once per input shape (and correction variant); later calls with the same shapes
    reuse the compiled function.
    """
    params = Params() if params is None else params
    if isinstance(session, Session):
        if calibration is None:
            calibration = calibrate(session)
        session = Signals.from_session(session)
    elif not isinstance(session, Signals):
        hint = ": validate it first, kneejax.validate_session(d)" if isinstance(session, Mapping) else ""
        raise TypeError(f"estimate() takes a Session (kneejax.load_session / validate_session) or Signals, got {type(session).__name__}{hint}")
    elif calibration is None:
        raise ValueError("estimate(Signals, ...) needs a calibration (kneejax.calibrate(session))")
    if session.thigh_gyr.ndim == 3:
        trials, n = session.valid.shape
        group = trials if piece is None else max(1, piece // n)
        if trials <= group:
            return _estimate_batch(session, calibration, params)
        return _estimate_groups(session, calibration, params, group)
    if piece is not None and session.valid.shape[-1] > piece:
        return estimate_long(session, calibration, params, piece)
    return _estimate_one(session, calibration, params)


def _estimate_groups(batch: Signals, calibration: Calibration, params: Params, group: int) -> Result:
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
        parts.append(_estimate_batch(sub, calibration, params))
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs)[:trials], *parts)


def context_samples(params: Params, fs: float) -> int:
    """Samples of context a piece needs at either end for its two-sided windows (:func:`estimate_long`).

    The stationary rate condition (``still_rate_max`` finite, or ``correction="robust"``) and the
    ``"windowed"`` correction each average over a two-sided exponential window of time constant
    ``window_s``; the windows nest, so their reaches add. 0 for the paper's path, whose only
    long-range dependence (Case 2) is carried exactly by :class:`~kneejax.correction.Case2State`.
    """
    windows = int(params.correction == "robust" or bool(np.isfinite(float(params.still_rate_max))))
    windows += int(params.correction == "windowed")
    return int(math.ceil(windows * _CONTEXT_TAUS * float(params.window_s) * fs))


@eqx.filter_jit
def _piece_updates(signals: Signals, calibration: Calibration, params: Params, context: int, ref: tuple):
    """First pass over a piece (with ``context`` samples either side): the criteria and Eqs. 6-8
    on its own samples, their signs chained from ``ref`` (the previous piece's last measured
    correction; zeros for the first piece), its Case 2 summary, and its own last correction."""
    u = _updates(signals, calibration, params).trim(context).chained(ref)
    last = tuple(m[-1] for m in u.measured)
    return (u.case1a, u.case1b, u.measured), case2_summary(u.measured, u.weight, u.valid), last


@eqx.filter_jit
def _piece_result(signals: Signals, updates, calibration: Calibration, params: Params,
                  before: Case2State, after: Case2State) -> Result:
    """Second pass over a piece (no context): Case 2 with the border states, Eq. 9, angles."""
    case1a, case1b, measured = updates
    u = _Updates(case1a, case1b, measured, split(signals.thigh_quat), split(signals.shank_quat),
                 signals.valid.astype(case1a.dtype))
    return _result(u, calibration, params, signals.fs, before, after)


def _session_fields(session: Session) -> dict[str, np.ndarray]:
    """The six signal arrays of a session as float32 host arrays (orientation from kneejax's
    filter where the session has none)."""
    thigh_quat, shank_quat = _orientations(session)
    arrays = (session.thigh_gyr, session.shank_gyr, session.thigh_acc, session.shank_acc, thigh_quat, shank_quat)
    return {k: np.asarray(v, dtype=np.float32) for k, v in zip(_SIGNAL_FIELDS, arrays)}


def _take(fields: dict, idx: np.ndarray, valid: np.ndarray, fs) -> Signals:
    """:class:`Signals` of the samples ``idx`` (any shape) of host arrays, with the given mask."""
    out = {k: jnp.asarray(v[idx]) for k, v in fields.items()}
    return Signals(valid=jnp.asarray(valid), fs=jnp.broadcast_to(jnp.asarray(fs, jnp.float32), idx.shape[:-1]), **out)


def estimate_long(signals: Signals, calibration: Calibration, params: Params | None = None, piece: int = PIECE) -> Result:
    """One long recording in pieces of ``piece`` samples: bounded memory, the result of one call.

    Only Case 2 reaches across the whole recording (the correction between two updates may need
    the next update, however far), and it is a pair of linear recurrences: a first pass runs the
    criteria and Eqs. 6-8 on each piece in order (with :func:`context_samples` of context either side for
    the variants' two-sided windows; the corrections' signs chained on from the previous piece's
    last, :func:`~kneejax.correction.continuous_signs_c`) and its
    :func:`~kneejax.correction.case2_summary` (a few numbers); the summaries are chained on the host into the exact Case 2 states at every border
    (:class:`~kneejax.correction.Case2State`); a second pass runs Case 2 with them, Eq. 9 and the
    decomposition. Two compiled functions, one shape each (the last piece is padded); the memory
    of a call is set by ``piece``; what is kept between the passes is the update weights and the
    measured corrections (6 numbers per sample). The result equals the one-call result to float
    rounding (tests/test_long.py).
    """
    params = Params() if params is None else params
    if signals.thigh_gyr.ndim != 2:
        raise ValueError("estimate_long takes one recording (Signals without a trial axis)")
    host = {}  # host copies of the signals, made only if a piece reaches past an end
    valid = np.asarray(signals.valid)
    n = len(valid)
    fs = float(signals.fs)
    ctx = context_samples(params, fs)

    def piece_at(start, context):
        lo, hi = start - context, start + piece + context
        if lo >= 0 and hi <= n:  # inside the recording: a slice of the arrays as they are
            return jax.tree_util.tree_map(lambda x: x if x.ndim == 0 else x[lo:hi], signals)
        if not host:
            host.update({k: np.asarray(getattr(signals, k)) for k in _SIGNAL_FIELDS})
        raw = np.arange(lo, hi)  # at an end: clipped indices, marked invalid outside
        idx = np.clip(raw, 0, n - 1)
        return _take(host, idx, (raw >= 0) & (raw < n) & valid[idx], signals.fs)

    starts = range(0, n, piece)
    first = []
    ref = tuple(jnp.zeros((), signals.thigh_quat.dtype) for _ in range(4))  # no correction before the first piece
    for start in starts:  # in order: each piece's signs are chained from the previous piece's last correction
        updates, summary, ref = _piece_updates(piece_at(start, ctx), calibration, params, ctx, ref)
        first.append((updates, summary))
    # the summaries chained on the host in NumPy (the same float32 arithmetic, no dispatch per op)
    first = [(upd, jax.tree_util.tree_map(np.asarray, summary)) for upd, summary in first]
    empty = jax.tree_util.tree_map(np.asarray, Case2State.empty(signals.thigh_acc.dtype))
    before = [empty]
    for _, (fwd, _) in first[:-1]:
        before.append(before[-1].then(fwd))
    after = [empty]
    for _, (_, bwd) in first[:0:-1]:
        after.append(after[-1].then(bwd))
    after.reverse()
    # second pass, streamed into the outputs (each piece's intermediates are dropped as it is done)
    per_sample: dict[str, np.ndarray] = {}
    for i, (start, b, a) in enumerate(zip(starts, before, after)):
        r = _piece_result(piece_at(start, 0), first[i][0], calibration, params, b, a)
        first[i] = None
        stop = min(start + piece, n)
        for k in ("fe", "ie", "aa", "case1a", "case1b", "correction", "since_update"):
            x = np.asarray(getattr(r, k))
            if k not in per_sample:
                per_sample[k] = np.empty((n,) + x.shape[1:], x.dtype)
            per_sample[k][start:stop] = x[: stop - start]
        del r

    v = valid.astype(np.float64)
    weight = per_sample["case1a"].astype(np.float64) + per_sample["case1b"]
    share = float(np.sum(weight * v) / max(np.sum(v), 1.0))
    longest = float(np.max(per_sample["since_update"] * v)) / fs
    dtype = per_sample["fe"].dtype
    corr = per_sample.pop("correction")
    return Result(
        **{k: jnp.asarray(x) for k, x in per_sample.items()},
        correction_wxyz=tuple(jnp.asarray(corr[:, i]) for i in range(4)),
        update_share=jnp.asarray(share, dtype),
        longest_gap_s=jnp.asarray(longest, dtype),
        calibration_residual=calibration.residual_rms,
        result=RESULTS.where(jnp.asarray(np.sum(weight) > 0), RESULTS.successful, RESULTS.no_updates),
    )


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
    fields = _session_fields(session)
    idx = windows[:, :1] + np.minimum(np.arange(m)[None, :], lengths[:, None] - 1)
    return _take(fields, idx, np.arange(m)[None, :] < lengths[:, None], session.fs), lengths
