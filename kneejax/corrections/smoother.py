"""The ``"smoother"`` correction: a random-walk smoother of the world-frame correction over the whole recording.

The paper re-aligns the world frames only where Eqs. 10-13 hold and interpolates in between
(Case 2). During walking they rarely hold (the stationary case needs the leg still, Eq. 13 a
rotation within 8 deg of the hinge, which a thigh IMU wobbling on soft tissue never gives), and
Case 2 then bridges tens of seconds of heading drift. This variant keeps using the hinge between
the strict updates, weighted by how well it holds.

**Model.** ``C_WT/WS = T(theta) Rz(psi)``: a heading ``psi`` about the shared vertical and a small
tilt ``T`` (the form every measured ``"paper"`` correction has, :mod:`kneejax.corrections.paper`:
the heading alignment ``H``, then the minimal rotation ``R(H a -> b)``, whose axis is horizontal).
Each part is a random walk (:attr:`Smoother.heading_rw`, :attr:`~Smoother.tilt_rw`, rad/sqrt(s)),
measured at every sample by the per-sample correction of Eqs. 6-8 (heading first):

* at an update of Eqs. 10-13 (weight ``u``) with information ``u / update_sd^2``;
* between updates with information ``q (1 - u) / (hinge_sd^2 fs)`` (per sample; so that
  one second of samples at quality 1 measures the heading to ``hinge_sd`` at any rate),
  the tilt ``tilt_share`` of that. The quality ``q`` in [0, 1] is how well the knee acts
  as a hinge: both segments turn (the soft Eq. 12, ``min(|w_T|, |w_S|) >= rate_min``) and the
  angular rates fit a hinge, ``q = motion / (1 + (r / residual)^2)``, with ``r`` Seel's
  hinge residual ``| |w_T x n_T| - |w_S x n_S| |`` over ``|w_T| + |w_S|`` (each two-sided
  window-averaged over ``window_s``; the rates low-passed first at :data:`LOWPASS_HZ`: a skin-mounted
  IMU's wobble at about 10 Hz is no knee rotation). IE or AA rotation makes ``r`` large.
* The heading's information is scaled by ``n_a n_b``, the product of the two hinge axes'
  horizontal lengths (a vertical hinge axis has no heading).

The heading is smoothed as the unit vector ``(cos psi, sin psi)`` (a circular mean: no unwrapping,
any heading offset), the tilt as the quaternion ``(w, x, y)`` of ``R(H a -> b)`` (``w >= 0``); both
are linear in the measurements, so one **two-filter smoother** in information form gives the
posterior mean at every sample: a forward and a backward Kalman filter, fused without counting the
sample's own measurement twice. The information of a random walk obeys
``I_t = I_{t-1} / (1 + q I_{t-1}) + w_t``, a Moebius map of ``I``, i.e. linear in ``(n, d)`` with
``I = n / d``, so it runs as one associative scan of 2x2 products (:func:`information`); the
information vector ``y = I m`` then obeys ``y_t = y_{t-1} / (1 + q I_{t-1}) + w_t z_t``, a linear
recurrence with a scalar coefficient (:func:`kneejax.recurrences.linear_recurrences`, the Case 2
machinery). All of it is differentiable in the weights and the noise parameters (``kneejax tune``).

**Special case.** With exact updates (``update_sd -> 0``) and no information in between
the posterior mean of a random walk is the straight line between neighbouring updates and is held
before the first and after the last: the paper's Case 2 (up to slerp vs the normalised linear
blend of the embedded heading and tilt).

**What it must not swallow.** Real IE / AA change the measured heading and tilt, so the prior keeps
the drift slow: the smoother's time constant for the between-update information is
``hinge_sd / heading_rw`` (3.5 s by default), and it passes a sinusoid of
frequency ``f`` into the correction by ``1 / (1 + (2 pi f tau)^2)``: 0.2% at a 1 Hz gait cycle.
Where IE / AA are moved without a hinge rotation, ``r`` is large and the weight small; a still
knee (no turn) has ``q = 0`` and is left to Case 1a, whose stationary rate conditions
(:mod:`kneejax.criteria`, the turn about the vertical and the tilt-rate condition) this variant
switches on.

Long recordings (:func:`kneejax.long.estimate_long`): :class:`SmootherState` is a filter's state at
a border (:class:`SmootherBorder` the pair of them); the forward state after a piece follows from the state before it and the piece's
measurements, the backward one likewise from the end, so the pieces are filtered once forwards and
once backwards on their stored measurements, and each piece is then smoothed with the exact
states at its borders (:func:`border_states`).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .. import soa, units
from .._xla import stage
from ..recurrences import CausalWindows, causal_window_state, ew_two_sided_mean, linear_recurrences
from ..soa import split
from .base import ROBUST_STILL_RATE, ROBUST_TILT_RATE, AbstractCorrection, Stationary, _f
from .heading import heading_soa

#: the angular rates are low-passed (two-sided exponential window) at about this before the hinge
#: residual: soft-tissue wobble of skin-mounted IMUs sits at about 10 Hz, knee motion below 4 Hz
LOWPASS_HZ = 4.0
#: the soft Eq. 12 gate's relative temperature (sigmoid of (rate - rate_min) / (0.2 rate_min))
MOTION_TEMPERATURE = 0.2
#: a sample "has correction information" where its quality or update weight is at least this
#: (diagnostics only: Result.since_update, coverage)
INFORMED = 0.5
#: channels of the measurement: heading (cos, sin), tilt quaternion (w, x, y), the heading's and the
#: tilt's information per sample, and whether the sample is informed (0/1)
N_CHANNELS = 8


class SmootherState(NamedTuple):
    """One direction's filter state at a border between pieces (information form).

    ``info``: (heading, tilt) information; ``y``: the information vectors, heading (2) and tilt
    (3); ``since``: samples since (until, backwards) the last informed sample.
    """

    info: tuple
    y: tuple
    since: Float[Array, ""]

    @classmethod
    def empty(cls, dtype=jnp.float32) -> SmootherState:
        """No information: the state before a recording's first sample (after its last)."""
        z = jnp.zeros((), dtype)
        return cls((z, z), ((z, z), (z, z, z)), z)


class SmootherBorder(NamedTuple):
    """The two filters' states at the borders of a piece: the forward one entering it, the
    backward one entering it from its end."""

    before: SmootherState
    after: SmootherState


def information(w: Float[Array, " N"], q, init=None, reverse: bool = False):
    """Filtered information of a random walk (variance ``q`` per sample) measured with information ``w_t``.

    ``I_t = I_{t-1} / (1 + q I_{t-1}) + w_t`` with ``I_{-1} = init`` (default 0), run from the end
    when ``reverse``. The step is ``[n, d] -> M_t [n, d]`` with ``I = n / d`` and
    ``M_t = [[1 + w_t q, w_t], [q, 1]]``; the running products come from one associative scan, each
    normalised by its entry sum (all entries are >= 0: no cancellation, no overflow).

    Returns ``(I, I_prev)``: ``I_prev_t`` is the information of the neighbour before ``t`` (after,
    when ``reverse``), ``init`` at the end.
    """
    one = jnp.ones_like(w)
    qv = q * one
    m = (one + w * qv, w, qv, one)

    def compose(a, b):  # b follows a: B @ A
        a00, a01, a10, a11 = a
        b00, b01, b10, b11 = b
        c = (b00 * a00 + b01 * a10, b00 * a01 + b01 * a11, b10 * a00 + b11 * a10, b10 * a01 + b11 * a11)
        inv = 1.0 / (c[0] + c[1] + c[2] + c[3])
        return tuple(x * inv for x in c)

    p00, p01, p10, p11 = jax.lax.associative_scan(compose, m, reverse=reverse)
    i0 = jnp.zeros((), w.dtype) if init is None else jnp.asarray(init, w.dtype)
    info = (p00 * i0 + p01) / (p10 * i0 + p11)
    edge = jnp.reshape(i0, (1,))
    prev = jnp.concatenate([info[1:], edge]) if reverse else jnp.concatenate([edge, info[:-1]])
    return info, prev


def measurements_soa(a, b, weight, signals, calibration, params, noise: Smoother, mean=ew_two_sided_mean):
    """The smoother's measurement at every sample (:data:`N_CHANNELS` component arrays).

    ``a``, ``b``: the hinge axes in the world frames (:func:`~kneejax.corrections.base.hinge_axes_in_world_soa`);
    ``weight``: the update weight of Eqs. 10-13 (0 on padding); ``params``: ``rate_min`` and
    ``window_s`` of the hinge quality; ``noise``: the smoother's settings; ``mean``: the hinge
    quality's windows (:func:`hinge_quality_soa`). See the module docstring.
    """
    fs = signals.fs
    valid = signals.valid.astype(a[0].dtype)
    # the heading H and the remaining tilt R(H a -> b) of the "paper" correction, as the embedded
    # heading (cos psi, sin psi) and the tilt quaternion (its z component is 0: a horizontal axis)
    ax, ay, az = a
    cw, cz = heading_soa(a, b)
    c2, s2, cs = cw * cw, cz * cz, cw * cz
    ha = ((c2 - s2) * ax - 2.0 * cs * ay, 2.0 * cs * ax + (c2 - s2) * ay, az)
    rw, rx, ry, _ = soa.quat_from_two_vectors(ha, b)
    horizontal = soa.safe_norm(a[:2]) * soa.safe_norm(b[:2])
    quality = hinge_quality_soa(split(signals.thigh_gyr), split(signals.shank_gyr), split(calibration.n_thigh),
                                split(calibration.n_shank), params, noise.residual, fs, valid, mean)
    soft = quality * (1.0 - weight) * valid / (noise.hinge_sd ** 2 * fs)
    strict = weight / noise.update_sd ** 2
    w_heading = horizontal * (strict + soft)
    w_tilt = strict + noise.tilt_share * soft
    informed = jax.lax.stop_gradient(((weight >= INFORMED) | (quality * valid >= INFORMED)).astype(a[0].dtype))
    return (c2 - s2, 2.0 * cs, rw, rx, ry, w_heading, w_tilt, informed)


def hinge_quality_soa(thigh_gyr, shank_gyr, n_thigh, n_shank, params, residual_scale, fs, valid, mean=ew_two_sided_mean):
    """How well the knee acts as a hinge at each sample, in [0, 1] (component tuples; rad/s, sensor frames).

    ``motion / (1 + (r / residual_scale)^2)`` (:attr:`Smoother.residual`, dimensionless): ``motion`` the soft Eq. 12 (both rates at
    least ``rate_min``), ``r`` Seel's hinge residual ``| |w_T x n_T| - |w_S x n_S| |`` over
    ``|w_T| + |w_S|``, each window-averaged (time constant ``window_s``), on rates low-passed at
    :data:`LOWPASS_HZ`. ``mean``: the windows, called as :func:`~kneejax.recurrences.ew_two_sided_mean`
    (the default; the causal form passes one-sided ones, :class:`~kneejax.recurrences.CausalWindows`):
    the low-pass (both segments' rates), then the residual's.
    """
    lp = fs / (2.0 * jnp.pi * LOWPASS_HZ)
    rates = mean(tuple(thigh_gyr) + tuple(shank_gyr), valid, lp)
    tw, sw = rates[:3], rates[3:]
    rate_t, rate_s = soa.safe_norm(tw), soa.safe_norm(sw)
    residual = jnp.abs(soa.safe_norm(soa.cross(tw, n_thigh)) - soa.safe_norm(soa.cross(sw, n_shank)))
    tau = params.window_s * fs
    r_mean, rate_mean = mean((residual, rate_t + rate_s), valid, tau)
    relative = r_mean / jnp.maximum(rate_mean, 1e-6)
    scale = params.rate_min * MOTION_TEMPERATURE
    motion = jax.nn.sigmoid((rate_t - params.rate_min) / scale) * jax.nn.sigmoid((rate_s - params.rate_min) / scale)
    return motion / (1.0 + (relative / residual_scale) ** 2)


def _filter(measured, noise: Smoother, fs, reverse, state: SmootherState | None, tilt: bool = True):
    """One direction's filter: per group (heading, tilt) the information and the information vectors.

    ``tilt=False``: the tilt group is not filtered (no information: zeros), for corrections whose
    track is a heading only (:mod:`kneejax.corrections.tracked`)."""
    groups = ((measured[0:2], measured[5], noise.heading_rw), (measured[2:5], measured[6], noise.tilt_rw))
    infos, ys = [], []
    for k, (z, w, rw) in enumerate(groups[: 2 if tilt else 1]):
        q = rw * rw / fs
        info, prev = information(w, q, None if state is None else state.info[k], reverse)
        coef = 1.0 / (1.0 + q * prev)
        y, _ = linear_recurrences(coef, tuple(w * c for c in z), reverse=reverse, init=None if state is None else state.y[k])
        infos.append(info)
        ys.append(y)
    if not tilt:
        zero = jnp.zeros_like(measured[6])
        infos.append(zero)
        ys.append((zero, zero, zero))
    informed = measured[7]
    since, _ = linear_recurrences(1.0 - informed, (1.0 - informed,), reverse=reverse,
                                  init=None if state is None else (state.since,))
    return infos, ys, since[0]


def _state_at(infos, ys, since, i) -> SmootherState:
    return SmootherState(tuple(x[i] for x in infos), tuple(tuple(c[i] for c in y) for y in ys), since[i])


def piece_state(measured, noise: Smoother, fs, state: SmootherState | None = None, reverse: bool = False,
                tilt: bool = True) -> SmootherState:
    """The forward filter's state after these samples, entered in ``state`` (or, ``reverse``, the
    backward filter's before them, entered from their end): chained over the pieces of a long
    recording, in order and in reverse, they give the exact states at every border
    (:func:`kneejax.long.estimate_long`); ``tilt``: as :func:`smooth_soa`."""
    return _state_at(*_filter(measured, noise, fs, reverse, state, tilt), 0 if reverse else -1)


_piece_state = eqx.filter_jit(piece_state)


def filter_borders(measured: list, noise: Smoother, fs, dtype, tilt: bool = True) -> list[SmootherBorder]:
    """The two filters' exact states at every border of a recording in pieces: the forward filter
    run over the pieces' stored measurements (``measured``, one per piece, in order), the backward
    one in reverse (each piece's own samples; its context does not enter, as in one call);
    ``tilt``: as :func:`smooth_soa`."""
    fs = jnp.asarray(fs, dtype)
    before = [SmootherState.empty(dtype)]
    for m in measured[:-1]:
        before.append(_piece_state(m, noise, fs, before[-1], False, tilt))
    after = [SmootherState.empty(dtype)]
    for m in measured[:0:-1]:
        after.append(_piece_state(m, noise, fs, after[-1], True, tilt))
    after.reverse()
    return [SmootherBorder(*b) for b in zip(before, after)]


def smooth_soa(measured, noise: Smoother, fs, border: SmootherBorder | None = None, tilt: bool = True):
    """``C_WT/WS`` at every sample (posterior mean of heading and tilt) and the samples since the last
    informed sample; ``border``: the filter states at the borders of a piece.
    ``tilt=False`` (static): the heading alone, ``C = Rz(psi)`` (the tilt channels are ignored)."""
    before, after = (None, None) if border is None else border
    fi, fy, since = _filter(measured, noise, fs, False, before, tilt)
    bi, by, _ = _filter(measured, noise, fs, True, after, tilt)
    means = []
    for k, (z, w) in enumerate(((measured[0:2], measured[5]), (measured[2:5], measured[6]))[: 2 if tilt else 1]):
        # fused without counting the sample's own measurement twice (it is in both filters)
        info = fi[k] + bi[k] - w
        ok = info > 0
        inv = 1.0 / jnp.where(ok, info, 1.0)
        means.append(tuple(jnp.where(ok, (f + b_ - w * c) * inv, 0.0) for c, f, b_ in zip(z, fy[k], by[k])))
    if not tilt:
        one, zero = jnp.ones_like(measured[6]), jnp.zeros_like(measured[6])
        means.append((one, zero, zero))
    corr = stage(compose_soa, means[0], means[1])
    return corr, since


def filtered_soa(measured, noise: Smoother, fs, state: SmootherState, tilt: bool = True):
    """The causal form of :func:`smooth_soa`: the forward filter's mean (no backward pass), entered
    in ``state``. Returns ``(correction, samples since the last informed sample, state after)``;
    ``tilt``: as :func:`smooth_soa`."""
    infos, ys, since = _filter(measured, noise, fs, False, state, tilt)
    means = []
    for info, y in list(zip(infos, ys))[: 2 if tilt else 1]:
        ok = info > 0
        inv = 1.0 / jnp.where(ok, info, 1.0)
        means.append(tuple(jnp.where(ok, c * inv, 0.0) for c in y))
    if not tilt:
        one, zero = jnp.ones_like(measured[6]), jnp.zeros_like(measured[6])
        means.append((one, zero, zero))
    return stage(compose_soa, means[0], means[1]), since, _state_at(infos, ys, since, -1)


#: the hinge quality's windows (:func:`hinge_quality_soa`): channels of each, in call order
QUALITY_WINDOWS = (6, 2)


class CausalSmootherState(NamedTuple):
    """The causal state of :class:`Smoother` (and of :class:`~kneejax.corrections.tracked.Tracked`'s
    track): the forward filter's and the hinge quality's one-sided windows'."""

    filter: SmootherState
    windows: tuple

    @classmethod
    def empty(cls, dtype=jnp.float32) -> CausalSmootherState:
        return cls(SmootherState.empty(dtype), tuple(causal_window_state(c, dtype) for c in QUALITY_WINDOWS))


def causal_measurements(state: CausalSmootherState, a, b, weight, signals, calibration, params, noise: Smoother):
    """:func:`measurements_soa` with the hinge quality's windows one-sided, their states carried:
    ``(measurements, windows' states after)``."""
    windows = CausalWindows(state.windows)
    measured = measurements_soa(a, b, weight, signals, calibration, params, noise, windows)
    return measured, windows.states


def compose_soa(heading, tilt):
    """``C = T Rz(psi)`` from a heading vector ``(cos psi, sin psi)`` (any length; 0: no heading) and a
    tilt quaternion ``(w, x, y)`` (any length; 0: none), component tuples."""
    one, zero = jnp.ones_like(heading[0]), jnp.zeros_like(heading[0])
    hw, hz = heading_soa((one, zero, zero), (heading[0], heading[1], zero))
    tw, tx, ty = soa.quat_normalize(tilt + (zero,))[:3]
    return soa.quat_mul((tw, tx, ty, zero), (hw, zero, zero, hz))


#: the smoother's own settings (:meth:`Smoother.settings`), in the order ``kneejax tune`` fits them
SETTINGS = ("heading_rw", "tilt_rw", "update_sd", "hinge_sd", "residual", "tilt_share")
#: the shortest time constant (:meth:`Smoother.time_constants`) that ``kneejax tune`` gives the
#: smoother by default, s (``--min-time-constant``): a faster track follows the hinge model sample by
#: sample and takes the IE / AA of a 1 Hz gait cycle into the world-frame correction by more than
#: ``1 / (1 + (2 pi f tau)^2)`` = 2.5%; the world frames' drift is slower than that
MIN_TIME_CONSTANT_S = 1.0


def _stationary() -> Stationary:
    return Stationary(rate=ROBUST_STILL_RATE, tilt_rate=ROBUST_TILT_RATE)


class Smoother(AbstractCorrection[SmootherBorder]):
    """A random-walk smoother of heading and tilt, measured at every sample with a noise set by the
    update weights of Eqs. 10-13 and by how well the hinge holds in between (module docstring).
    Switches the stationary rate and tilt-rate conditions on (:data:`~kneejax.corrections.base.ROBUST_STILL_RATE`,
    :data:`~kneejax.corrections.base.ROBUST_TILT_RATE`).

    Attributes:
        heading_rw: random walk of the heading between the world frames, rad/sqrt(s) (its
            variance grows by the square per second).
        tilt_rw: random walk of the tilt between the world frames, rad/sqrt(s).
        update_sd: measurement noise at an update of Eqs. 10-13 (per sample), rad.
        hinge_sd: measurement noise density of the heading between updates where the hinge holds
            well (quality 1), rad sqrt(s): one second of such samples measures the heading to
            this; the noise grows as the quality falls.
        residual: scale of the relative hinge residual in the quality ``1 / (1 + (r / residual)^2)``
            (dimensionless; ``r`` = Seel's residual over the rates).
        tilt_share: share of the between-update information that the tilt receives (the
            heading receives all of it).
        stationary: the criteria options it switches on.
    """

    heading_rw: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.1), converter=_f)
    tilt_rw: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.05), converter=_f)
    update_sd: Float[Array, ""] = eqx.field(default_factory=lambda: _f(units.deg2rad(0.5)), converter=_f)
    hinge_sd: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.35), converter=_f)
    residual: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.3), converter=_f)
    tilt_share: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.1), converter=_f)
    stationary: Stationary = eqx.field(default_factory=_stationary)

    tracks_drift: ClassVar[bool] = True
    # the hinge quality's windows: the low-pass, then the residual's window, nested
    windows: ClassVar[int] = 2

    def settings(self):
        return {k: getattr(self, k) for k in SETTINGS}

    def time_constants(self) -> tuple[Float[Array, ""], Float[Array, ""]]:
        """The smoother's time constants for the between-update information at quality 1, s:
        heading ``hinge_sd / heading_rw``, tilt ``hinge_sd / (sqrt(tilt_share) tilt_rw)`` (a
        random walk measured with noise density ``sd`` follows it with ``sd / rw``; the tilt's
        density is ``hinge_sd / sqrt(tilt_share)``)."""
        return self.hinge_sd / self.heading_rw, self.hinge_sd / (jnp.sqrt(self.tilt_share) * self.tilt_rw)

    def with_min_time_constant(self, seconds: float) -> Smoother:
        """The random walks capped so that both :meth:`time_constants` are at least ``seconds``
        (a static float; 0 or less: unchanged). A fit on one recording otherwise reaches 0.04 s, a
        walk at the top of its range and ``hinge_sd`` at the bottom (docs/tuning.md)."""
        if seconds <= 0:
            return self
        cap = self.hinge_sd / seconds
        return dataclasses.replace(self, heading_rw=jnp.minimum(self.heading_rw, cap),
                                   tilt_rw=jnp.minimum(self.tilt_rw, cap / jnp.sqrt(self.tilt_share)))

    def measure(self, signals, calibration, params, a, b, weight):
        return measurements_soa(a, b, weight, signals, calibration, params, self)

    def chain(self, measured, ref=None):
        return measured  # the heading is embedded as (cos, sin), the tilt has w >= 0: no sign to chain

    def interpolate(self, measured, weight, valid, fs, params, border=None):
        return smooth_soa(measured, self, fs, border)

    def piece_summary(self, measured, weight, valid):
        return None  # the filters' border states come from the stored measurements (borders)

    def borders(self, pieces, params, fs, dtype):
        return filter_borders([p.measured for p in pieces], self, fs, dtype)

    def causal_state(self, dtype=jnp.float32) -> CausalSmootherState:
        return CausalSmootherState.empty(dtype)

    def causal(self, state: CausalSmootherState, signals, calibration, params, a, b, weight):
        """The forward Kalman filter alone (the two-filter smoother without its backward pass), on
        measurements whose hinge quality reads one-sided windows."""
        measured, windows = causal_measurements(state, a, b, weight, signals, calibration, params, self)
        corr, since, filt = filtered_soa(measured, self, signals.fs, state.filter)
        return CausalSmootherState(filt, windows), corr, since
