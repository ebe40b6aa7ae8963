"""Live knee angles: a causal estimator fed chunk by chunk, one compiled program per chunk size.

The offline estimator (:func:`kneejax.estimator.estimate_signals`) reads the whole recording: Case 2
slerps towards the *next* update, the stationary rate conditions and the ``windowed`` /
``smoother`` / ``tracked`` variants average over two-sided windows, and the smoother runs a
backward filter. :class:`LiveEstimator` reads no later sample::

    live = LiveEstimator(calibration, params, fs=128.0)       # calibration from an earlier recording
                                                              # (or kneejax.live_calibration: the session's own)
    state = live.init()
    for chunk in stream:                                      # Chunk of N samples, any N
        state, angles, flags = live.step(state, chunk)        # angles (N, 3) deg [FE, IE, AA]

What changes against the offline estimate (docs/corrections.md, "Live"):

* the stationary rate conditions' windows are one-sided (the past half of the offline window);
* each variant's causal form (:meth:`~kneejax.corrections.base.AbstractCorrection.causal`): the
  per-sample corrections (``paper``, ``absolute``, ``heading``, ``robust``, ``standing``) go on
  from the last update along the drift learnt from the earlier gaps
  (:func:`kneejax.case2.extrapolate_corrections_soa`), where offline Case 2 draws the line to
  the next update; ``windowed`` does that with its one-sided window mean; the ``smoother`` is its
  forward Kalman filter (no backward pass); ``tracked`` is the smoother's forward track with the
  last stand's residual held;
* before the first update the correction is the identity (:data:`FLAGS` ``uncorrected``), where
  the offline one holds the first update backwards.

The state (:class:`LiveState`) is a pytree of fixed shape: the two orientation filters' (the VQF
port, :func:`kneejax.orientation.filter_samples`, where the sensors give no quaternions), the
criteria's windows', the variant's. :meth:`LiveEstimator.step` is one ``jax.jit`` program per
chunk size (JAX's cache keys it by shape: no trace after the first call of a size), and
``jax.lax.scan`` of it over a recording in chunks (:meth:`LiveEstimator.scan`) gives what feeding
the chunks one by one gives.

Bad input: a sample with any non-finite value is flagged (``FLAGS.nonfinite``), its angles are
NaN, and it enters no state (the orientation filters skip it, its update weight and window
weight are 0), so nothing of it reaches the later samples.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from . import aot, units
from .angles import decompose_xzy_soa, knee_rotation_soa
from .calibration import Calibration
from .corrections import hinge_axes_in_world_soa
from .criteria import hinge_criteria
from .estimator import Signals
from .orientation import OrientationParams, filter_samples, filter_state
from .params import Params
from .recurrences import CausalWindows, causal_window_state
from .session import Session
from .soa import split

#: windows of the stationary rate conditions (rate, tilt rate, quiet standing), one channel each
_CRITERIA_WINDOWS = 3


class FLAGS:
    """Bits of the per-sample ``flags`` of :meth:`LiveEstimator.step`."""

    #: a value of the sample is NaN or inf: its angles are NaN, it entered no state
    nonfinite = 1
    #: no update has been seen yet: the correction is the identity (Eq. 5)
    uncorrected = 2
    #: the sample is an update (Case 1a or 1b weight > 0)
    update = 4
    # a stream's samples (kneejax.stream_pairing, kneejax.lsl): what the input streams lacked
    #: the thigh stream had no sample for this time (its values are NaN)
    thigh_missing = 8
    #: the shank stream had no sample for this time (its values are NaN)
    shank_missing = 16
    #: a stream was silent for the stall time or longer here
    stalled = 32
    #: the first sample of a stream opened anew (it was lost and found again)
    reconnect = 64
    #: a stream's measured rate differs from its declared one
    rate = 128
    #: a stream's channels cannot be read (wrong channel count, labels or units; its values are NaN)
    channels = 256
    #: no calibration yet (kneejax.live_calibration: the stand or the movement being collected): no angles
    calibrating = 512

    @classmethod
    def names(cls, flags: int) -> list[str]:
        """The names of the bits set in ``flags``."""
        return [name for name, bit in vars(cls).items() if isinstance(bit, int) and not name.startswith("_") and flags & bit]


class Chunk(NamedTuple):
    """``N`` samples of both IMUs (SI units, sensor frames), as :class:`~kneejax.estimator.Signals` has them.

    ``thigh_quat`` / ``shank_quat`` (N, 4): sensor -> world, scalar-first, where the sensors give
    them; ``None`` where :class:`LiveEstimator` runs its own orientation filters (then
    ``thigh_mag`` / ``shank_mag`` (N, 3), any unit, give the 9D filter; ``None``: 6D).
    """

    thigh_gyr: Float[Array, "N 3"]
    shank_gyr: Float[Array, "N 3"]
    thigh_acc: Float[Array, "N 3"]
    shank_acc: Float[Array, "N 3"]
    thigh_quat: Float[Array, "N 4"] | None = None
    shank_quat: Float[Array, "N 4"] | None = None
    thigh_mag: Float[Array, "N 3"] | None = None
    shank_mag: Float[Array, "N 3"] | None = None

    @classmethod
    def of_session(cls, session: Session, size: int, quaternions: bool = True, magnetometer: bool = True,
                   pad_to: int | None = None) -> Chunk:
        """The session's samples as float32 chunks of ``size`` samples, stacked on a leading axis
        (``(n // size, size, ...)``; the samples after the last whole chunk are left out);
        ``quaternions`` / ``magnetometer``: whether the session's (where it has them) are included;
        ``pad_to``: that many chunks, every sample of the session in them and NaN after (flagged,
        they enter no state)."""
        n = session.n // size * size if pad_to is None else session.n
        chunks = n // size if pad_to is None else pad_to

        def field(name):
            x = getattr(session, name)
            if x is None or (name.endswith("quat") and not quaternions) or (name.endswith("mag") and not magnetometer):
                return None
            x = np.asarray(x[:min(n, chunks * size)], np.float32)
            x = np.concatenate([x, np.full((chunks * size - len(x),) + x.shape[1:], np.nan, np.float32)])
            return jnp.asarray(x.reshape((chunks, size) + x.shape[1:]))

        return cls(*(field(name) for name in cls._fields))

    def at(self, i: int) -> Chunk:
        """Chunk ``i`` of a stack of chunks (:meth:`of_session`)."""
        return Chunk(*(None if x is None else x[i] for x in self))


class LiveState(NamedTuple):
    """What the samples so far leave for the next chunk (fixed shapes: one compiled program per chunk size).

    ``orientation``: the thigh's and the shank's filter states, ``(2, S)`` (``(2, 0)`` where the
    sensors give quaternions); ``criteria``: the stationary rate conditions' one-sided windows;
    ``correction``: the variant's causal state
    (:meth:`~kneejax.corrections.base.AbstractCorrection.causal_state`); ``updates``: the update
    weight seen so far; ``samples``: samples so far.
    """

    orientation: Float[Array, "2 S"]
    criteria: tuple
    correction: object
    updates: Float[Array, ""]
    samples: Int[Array, ""]


class LiveEstimator(eqx.Module):
    """The causal knee-angle estimator (module docstring).

    Attributes:
        calibration: given up front (from an earlier recording, ``--calibration``).
        params: thresholds and the correction variant (its causal form is used).
        fs: sample rate, Hz.
        orientation: the orientation filters' settings where the sensors give no quaternions
            (the VQF port runs inside the step); ``None``: the chunks carry quaternions.
        magnetometer: static; with ``orientation``, whether the chunks carry magnetometers (9D).
    """

    calibration: Calibration
    params: Params
    fs: Float[Array, ""]
    orientation: OrientationParams | None = None
    magnetometer: bool = eqx.field(default=False, static=True)

    def __init__(self, calibration: Calibration, params: Params | None = None, fs: float = 100.0,
                 orientation: OrientationParams | None = None, magnetometer: bool = False):
        self.calibration = calibration
        self.params = Params.default() if params is None else params
        self.fs = jnp.asarray(fs, jnp.float32)
        self.orientation = orientation
        self.magnetometer = magnetometer

    def init(self, dtype=jnp.float32) -> LiveState:
        """The state before the first sample."""
        if self.orientation is None:
            filters = jnp.zeros((2, 0), dtype)
        else:
            one = filter_state(self.fs, self.orientation, dtype)
            filters = jnp.stack([one, one])
        return LiveState(
            orientation=filters,
            criteria=tuple(causal_window_state(1, dtype) for _ in range(_CRITERIA_WINDOWS)),
            correction=self.params.correction.causal_state(dtype),
            updates=jnp.zeros((), dtype),
            samples=jnp.zeros((), jnp.int32),
        )

    def step(self, state: LiveState, chunk: Chunk) -> tuple[LiveState, Float[Array, "N 3"], Int[Array, " N"]]:
        """The angles of a chunk (degrees, ``(N, 3)`` [FE, IE, AA]) and its flags (:class:`FLAGS`),
        with the state after it; one compiled program per chunk size (:func:`step`).
        ``ValueError`` for a chunk without the fields this estimator reads."""
        self.check(chunk)
        return step(self, state, chunk)

    def scan(self, state: LiveState, chunks: Chunk) -> tuple[LiveState, Float[Array, "C N 3"], Int[Array, "C N"]]:
        """:meth:`step` over a stack of chunks (:meth:`Chunk.of_session`) in one ``jax.lax.scan``."""
        self.check(chunks)
        return scan(self, state, chunks)

    def check(self, chunk: Chunk) -> None:
        """``ValueError`` naming the missing field: quaternions where the estimator runs no
        orientation filter, magnetometers where it runs the 9D one."""
        need = (("thigh_quat", "shank_quat") if self.orientation is None else ()) + (
            ("thigh_mag", "shank_mag") if self.orientation is not None and self.magnetometer else ())
        missing = [name for name in need if getattr(chunk, name) is None]
        if missing:
            how = "LiveEstimator(orientation=OrientationParams()) runs the VQF port" if self.orientation is None else \
                "magnetometer=False runs the 6D filter"
            raise ValueError(f"live chunk: no {', '.join(missing)} ({how})")


def _finite(chunk: Chunk) -> Bool[Array, " N"]:
    """True where every value of a sample is finite."""
    ok = [jnp.all(jnp.isfinite(x), axis=-1) for x in chunk if x is not None]
    return jnp.all(jnp.stack(ok), axis=0)


def _clean(x, ok, fill):
    """``x`` with the rows of the samples not ``ok`` replaced by ``fill`` (a row)."""
    return None if x is None else jnp.where(ok[:, None], x, jnp.asarray(fill, x.dtype))


def _orientations(live: LiveEstimator, state: LiveState, chunk: Chunk, ok):
    """The chunk's quaternions (thigh, shank) and the filters' states after it."""
    if live.orientation is None:
        ident = (1.0, 0.0, 0.0, 0.0)
        return _clean(chunk.thigh_quat, ok, ident), _clean(chunk.shank_quat, ok, ident), state.orientation
    keep = ok.astype(chunk.thigh_gyr.dtype)
    gyr = jnp.stack([chunk.thigh_gyr, chunk.shank_gyr])
    acc = jnp.stack([chunk.thigh_acc, chunk.shank_acc])
    mag = jnp.stack([chunk.thigh_mag, chunk.shank_mag]) if live.magnetometer else None
    # both IMUs in one loop (vmapped): half the sequential steps of two
    run = lambda s, g, a, m: filter_samples(s, g, a, m, live.fs, live.orientation, keep=keep)  # noqa: E731
    filters, quats = jax.vmap(run, in_axes=(0, 0, 0, None if mag is None else 0))(state.orientation, gyr, acc, mag)
    return quats[0], quats[1], filters


def _step(live: LiveEstimator, state: LiveState, chunk: Chunk):
    """:meth:`LiveEstimator.step`, traced: criteria (one-sided windows), the variant's causal form,
    Eq. 9, the decomposition; bad samples cleaned out of every state first."""
    cal, params = live.calibration, live.params
    ok = _finite(chunk)
    valid = ok.astype(chunk.thigh_gyr.dtype)
    zero = (0.0, 0.0, 0.0)
    gyr_t, gyr_s = _clean(chunk.thigh_gyr, ok, zero), _clean(chunk.shank_gyr, ok, zero)
    acc_t, acc_s = _clean(chunk.thigh_acc, ok, cal.a0_thigh), _clean(chunk.shank_acc, ok, cal.a0_shank)
    quat_t, quat_s, filters = _orientations(live, state, chunk._replace(thigh_gyr=gyr_t, shank_gyr=gyr_s,
                                                                       thigh_acc=acc_t, shank_acc=acc_s), ok)
    signals = Signals(thigh_gyr=gyr_t, shank_gyr=gyr_s, thigh_acc=acc_t, shank_acc=acc_s, thigh_quat=quat_t,
                      shank_quat=quat_s, valid=ok, fs=live.fs)
    windows = CausalWindows(state.criteria)
    crit = hinge_criteria(acc_t, acc_s, gyr_t, gyr_s, cal.a0_thigh, cal.a0_shank, cal.n_thigh, cal.n_shank, params,
                          fs=live.fs, valid=valid, w0_thigh=cal.w0_thigh, w0_shank=cal.w0_shank, window=windows)
    weight = (crit.case1a + crit.case1b) * valid
    thigh_q, shank_q = split(quat_t), split(quat_s)
    a, b = hinge_axes_in_world_soa(thigh_q, shank_q, split(cal.n_thigh), split(cal.n_shank))
    variant = params.correction
    corr_state, corr, _ = variant.causal(state.correction, signals, cal, params, a, b, weight)
    q = knee_rotation_soa(thigh_q, shank_q, split(cal.q_at_t), split(cal.q_as_s), corr if variant.applied else None)
    nan = jnp.asarray(jnp.nan, q[0].dtype)
    angles = jnp.stack([jnp.where(ok, units.rad2deg(x), nan) for x in decompose_xzy_soa(q)], axis=-1)
    updates = state.updates + jnp.cumsum(weight)
    flags = (jnp.where(ok, 0, FLAGS.nonfinite) + jnp.where((updates > 0) | (not variant.applied), 0, FLAGS.uncorrected)
             + jnp.where(weight > 0, FLAGS.update, 0)).astype(jnp.int32)
    after = LiveState(filters, windows.states, corr_state, updates[-1], state.samples + ok.shape[0])
    return after, angles, flags


#: XLA's options for the live programs: its classic CPU emitters, with which the step compiled on
#: its own and the step inside :func:`scan` round alike (a recording's angles within 4e-6 deg of
#: each other, where the fusion emitters leave 3.4e-5 deg: a few float32 steps of a 130 deg angle;
#: docs/corrections.md, "Live"): :data:`kneejax.aot.CLASSIC_EMITTERS`.
SAME_ROUNDING = aot.CLASSIC_EMITTERS

#: the compiled step: jax.jit caches one program per chunk size (and variant class / static fields)
step = aot.jit(_step, SAME_ROUNDING)


def bound_step(live: LiveEstimator):
    """``(state, chunk) -> (state, angles, flags)`` with ``live``'s calibration and parameters
    compiled in as constants: one program per estimator (and chunk size), where :func:`step`
    shares one across calibrations; a call passes only the state and the chunk, which halves a
    small chunk's dispatch (docs/corrections.md, "Live"). What a live stream runs
    (:class:`kneejax.stream_pairing.StreamEstimator`); the same angles as :meth:`LiveEstimator.step`."""
    return aot.jit(functools.partial(_step, live), SAME_ROUNDING)


def _scan(live: LiveEstimator, state: LiveState, chunks: Chunk):
    def body(s, chunk):
        s, angles, flags = _step(live, s, chunk)
        return s, (angles, flags)

    state, (angles, flags) = jax.lax.scan(body, state, chunks)
    return state, angles, flags


scan = aot.jit(_scan, SAME_ROUNDING)


def replay(live: LiveEstimator, session: Session, size: int, quaternions: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """A session fed to ``live`` chunk by chunk from Python, as a stream would (the samples after
    the last whole chunk left out): ``(angles (n, 3) deg, flags (n,))``."""
    chunks = Chunk.of_session(session, size, quaternions=quaternions, magnetometer=live.magnetometer)
    state = live.init()
    angles, flags = [], []
    for i in range(chunks.thigh_gyr.shape[0]):
        state, a, f = live.step(state, chunks.at(i))
        angles.append(np.asarray(a))
        flags.append(np.asarray(f))
    return np.concatenate(angles), np.concatenate(flags)
