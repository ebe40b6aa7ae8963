"""The interface of the world-frame corrections ``C_WT/WS`` measured at every sample (Eqs. 6-8).

``C_WT/WS`` maps vectors from the shank IMU's world frame ``F_WS`` into the thigh IMU's world frame
``F_WT``. At an update sample (the knee acts as a hinge, :mod:`kneejax.criteria`) the two world
frames are re-aligned by a rotation that carries the shank's hinge axis ``a = R_WS/S n_S`` onto
the thigh's ``b = R_WT/T n_T``; Case 2 (:mod:`kneejax.case2`) interpolates between updates. A
variant says how that rotation is formed and interpolated; one variant per module of this
package, as diffrax has one solver per file on one base class:

* :class:`~kneejax.corrections.paper.Paper` (default): heading first, then Eqs. 6-8 on the rest;
* :class:`~kneejax.corrections.absolute.Absolute`: Eqs. 6-8 literally;
* :class:`~kneejax.corrections.heading.Heading`: the heading rotation alone;
* :class:`~kneejax.corrections.windowed.Windowed`: heading and tilt fitted over a window of updates;
* :class:`~kneejax.corrections.smoother.Smoother`: a random-walk smoother of heading and tilt over
  the whole recording, measured at every sample with a noise set by how well the hinge holds;
* :class:`~kneejax.corrections.tracked.Tracked`: stand updates anchor the world frames, the
  smoother's movement-only track follows their drift in between;
* :class:`~kneejax.corrections.none.NoCorrection`: Eq. 5 (nothing applied).

A variant is an ``equinox.Module``: its numeric settings are pytree leaves (``jit`` sees them as
values, ``grad`` differentiates them), its class and static fields are part of the compiled
function's key. Every variant carries the criteria options it switches on (:class:`Stationary`).
"""

from __future__ import annotations

import abc
import dataclasses
from typing import ClassVar, Generic, NamedTuple, TypeVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .. import soa, units
from ..case2 import (
    Case2State,
    DriftState,
    border_states,
    case2_summary,
    continuous_signs_soa,
    extrapolate_corrections_soa,
    interpolate_corrections_soa,
)
from ..soa import split

#: a vector or quaternion as a tuple of its components (``kneejax.soa``), each of shape (N,)
Soa = tuple

#: the stationary rate condition's limit of ``"robust"`` (rad/s, window-averaged)
ROBUST_STILL_RATE = float(units.deg2rad(8.0))
#: the tilt-rate limit of the ``"smoother"``: below the turn of AA moved with the leg near the
#: vertical (the ``vertical_aa`` scenario), above a still knee's (the rates: docs/corrections.md)
ROBUST_TILT_RATE = float(units.deg2rad(2.0))
#: the quiet-standing limit of the stand-anchored variants (rad/s, the faster segment's rate less
#: the stand's bias, window-averaged): above standing still, below mid-stance of walking (the
#: rates: docs/corrections.md)
STANDING_GYR = float(units.deg2rad(15.0))
#: the tilt-rate limit of the stand-anchored variants: room for a gyroscope's bias to drift from the
#: one the still window measured, and still rejects ``vertical_aa``'s AA movement (docs/corrections.md)
STAND_TILT_RATE = float(units.deg2rad(3.0))


def _f(x) -> Float[Array, ""]:
    return jnp.asarray(x, dtype=jnp.float32)


def _off() -> Float[Array, ""]:
    return _f(float("inf"))


class Stationary(eqx.Module):
    """The criteria options a variant switches on (:func:`kneejax.criteria.hinge_criteria`).

    Each limit (rad/s) is the one the variant uses for a stationary rate condition of Case 1a
    where :class:`~kneejax.params.Params` leaves its own (``still_rate_max``,
    ``still_tilt_rate_max``, ``still_gyr_max``) at ``inf``; ``inf`` here too leaves it off.

    Attributes:
        rate: the relative turn about the vertical (the rate condition), rad/s.
        tilt_rate: the relative turn about the axis of AA in the still pose, rad/s.
        gyr: the faster segment's rate (quiet standing), rad/s.
        rotating_case: static; whether Case 1b (Eqs. 12-13) updates.
    """

    rate: Float[Array, ""] = eqx.field(default_factory=_off, converter=_f)
    tilt_rate: Float[Array, ""] = eqx.field(default_factory=_off, converter=_f)
    gyr: Float[Array, ""] = eqx.field(default_factory=_off, converter=_f)
    rotating_case: bool = eqx.field(default=True, static=True)

    @classmethod
    def robust(cls) -> Stationary:
        """The paper's criteria with the rate condition on at :data:`ROBUST_STILL_RATE`."""
        return cls(rate=ROBUST_STILL_RATE)

    @classmethod
    def standing(cls) -> Stationary:
        """Updates only while the person stands still: the rate condition, the tilt-rate condition
        at :data:`STAND_TILT_RATE`, quiet standing at :data:`STANDING_GYR`, no Case 1b."""
        return cls(rate=ROBUST_STILL_RATE, tilt_rate=STAND_TILT_RATE, gyr=STANDING_GYR, rotating_case=False)


class Piece(NamedTuple):
    """What the first pass over a piece of a long recording keeps (:func:`kneejax.long.estimate_long`).

    ``case1a``, ``case1b``, ``valid``: (N,) per sample of the piece's own samples; ``measured``: what
    the variant measured there (:meth:`AbstractCorrection.measure`, signs chained);
    ``summary``: :meth:`AbstractCorrection.piece_summary`.
    """

    case1a: Float[Array, " N"]
    case1b: Float[Array, " N"]
    measured: Soa
    valid: Float[Array, " N"]
    summary: object

    @property
    def weight(self) -> Float[Array, " N"]:
        return self.case1a + self.case1b


class Case2Border(NamedTuple):
    """Case 2's states at the two borders of a piece (:class:`~kneejax.case2.Case2State`)."""

    before: Case2State
    after: Case2State


_Border = TypeVar("_Border")


class AbstractCorrection(eqx.Module, Generic[_Border]):
    """How ``C_WT/WS`` is measured at every sample and interpolated between updates.

    ``_Border`` is the variant's state at the borders of a piece of a long recording: what
    :meth:`interpolate` needs to give a piece the values of one call over the whole recording.

    Attributes:
        stationary: the criteria options the variant switches on.

    Class attributes:
        applied: False for Eq. 5 (the estimator then leaves the orientations uncorrected).
        tracks_drift: whether the correction follows the frames' drift between updates from the
            hinge information (not Case 2's straight line across a gap).
        heading_exact: whether world frames that differ by a heading only are corrected exactly
            (at every update sample).
        windows: how many two-sided exponential windows (time constant ``Params.window_s``) the
            variant reads, nested; a piece of a long recording needs that much context
            (:func:`kneejax.long.context_samples`).
    """

    stationary: eqx.AbstractVar[Stationary]

    applied: ClassVar[bool] = True
    tracks_drift: ClassVar[bool] = False
    heading_exact: ClassVar[bool] = True
    windows: ClassVar[int] = 0

    @abc.abstractmethod
    def measure(self, signals, calibration, params, a: Soa, b: Soa, weight: Float[Array, " N"]) -> Soa:
        """What the variant measures at every sample (component arrays of shape (N,)).

        Args:
            signals: the estimator's :class:`~kneejax.estimator.Signals` (SI units, sensor frames).
            calibration: the :class:`~kneejax.calibration.Calibration`.
            params: the :class:`~kneejax.params.Params` (thresholds, ``window_s``).
            a: ``R_WS/S n_S``, the shank hinge axis in the shank world frame, components (N,).
            b: ``R_WT/T n_T``, the thigh hinge axis in the thigh world frame, components (N,).
            weight: update weight per sample in [0, 1] (Case 1a + Case 1b), 0 on padding.
        """

    def settings(self) -> dict[str, Float[Array, ""]]:
        """The variant's own numeric settings by name (SI units): what ``kneejax tune`` fits and
        PARAMS.json holds under the variant's name. None by default."""
        return {}

    def with_settings(self, **values) -> AbstractCorrection:
        """The variant with some of its own settings (:meth:`settings`) replaced; ``ValueError``
        for a name it does not have."""
        unknown = set(values) - set(self.settings())
        if unknown:
            raise ValueError(f"unknown setting(s) {sorted(unknown)} of the correction; known: {sorted(self.settings())}")
        return dataclasses.replace(self, **values) if values else self

    def time_constants(self) -> tuple[Float[Array, ""], ...]:
        """The time constants (s) with which the correction follows the hinge between updates
        (:meth:`kneejax.corrections.Smoother.time_constants`); none, ``()``, where it tracks
        nothing between updates (the default)."""
        return ()

    def with_min_time_constant(self, seconds: float) -> AbstractCorrection:
        """The variant with its own settings (:meth:`settings`) changed so that the correction
        follows the hinge no faster than with time constant ``seconds`` (s): how ``kneejax tune``
        keeps a fitted drift track a drift track (:attr:`tuning.Tunable.min_time_constant_s`).
        The variant itself where it tracks nothing between updates (the default)."""
        return self

    def chain(self, measured: Soa, ref: Soa | None = None) -> Soa:
        """The measurements with their quaternion signs chained (:func:`kneejax.case2.continuous_signs_soa`,
        for Case 2's averages); ``ref``: the last measured correction before these."""
        return continuous_signs_soa(measured, ref)

    @abc.abstractmethod
    def interpolate(self, measured: Soa, weight: Float[Array, " N"], valid: Float[Array, " N"], fs: Float[Array, ""],
                    params, border: _Border | None = None) -> tuple[Soa, Float[Array, " N"]]:
        """``C_WT/WS`` at every sample (``(w, x, y, z)``) and the samples since the last update.

        ``fs``: Hz. ``border``: the variant's states at the borders of a piece of a longer
        recording (:meth:`borders`); ``None`` for a whole recording.
        """

    @abc.abstractmethod
    def piece_summary(self, measured: Soa, weight: Float[Array, " N"], valid: Float[Array, " N"]):
        """What the first pass over a piece keeps for :meth:`borders` besides its measurements (inside jit)."""

    @abc.abstractmethod
    def borders(self, pieces: list[Piece], params, fs, dtype) -> list[_Border]:
        """The exact border state of every piece of a recording, from the first pass (in order)."""

    @abc.abstractmethod
    def causal_state(self, dtype=jnp.float32):
        """The state of :meth:`causal` before a recording's first sample (a pytree of scalars)."""

    @abc.abstractmethod
    def causal(self, state, signals, calibration, params, a: Soa, b: Soa,
               weight: Float[Array, " N"]) -> tuple[object, Soa, Float[Array, " N"]]:
        """The causal form (:mod:`kneejax.live`): ``C_WT/WS`` on a chunk of samples from those samples
        and ``state`` (what the earlier samples left) alone, no later sample read.

        Arguments as :meth:`measure`'s, ``signals`` the chunk's. Returns ``(state after the chunk,
        correction (w, x, y, z) per sample, samples since the last update or informed sample)``.
        Fed chunk by chunk, a recording gives what one call on all of it gives.
        """


class AbstractCase2Correction(AbstractCorrection[Case2Border]):
    """A per-sample correction interpolated by Case 2 (:func:`kneejax.case2.interpolate_corrections_soa`)
    between the updates; its border state is Case 2's, chained from each piece's summary."""

    def interpolate(self, measured, weight, valid, fs, params, border=None):
        before, after = (None, None) if border is None else border
        corr, tau_p, _ = interpolate_corrections_soa(measured, weight, before, after, valid)
        return corr, tau_p

    def piece_summary(self, measured, weight, valid):
        return case2_summary(measured, weight, valid)

    def borders(self, pieces, params, fs, dtype):
        return [Case2Border(*b) for b in zip(*border_states([p.summary for p in pieces], dtype))]

    def causal_state(self, dtype=jnp.float32) -> DriftState:
        return DriftState.empty(dtype)

    def causal(self, state: DriftState, signals, calibration, params, a, b, weight):
        """The last update's correction carried on along the drift learnt from the earlier gaps
        (Case 2's causal form, :func:`~kneejax.case2.extrapolate_corrections_soa`), for variants
        whose measurement reads no window (:attr:`windows` 0; the others override this)."""
        return self.extrapolate(state, self.measure(signals, calibration, params, a, b, weight), weight, signals.fs, params)

    @staticmethod
    def extrapolate(state: DriftState, measured: Soa, weight, fs, params) -> tuple[DriftState, Soa, Float[Array, " N"]]:
        """:func:`~kneejax.case2.extrapolate_corrections_soa` as :meth:`causal` returns it (``max_gap_s``: ``params``')."""
        corr, tau_p, after = extrapolate_corrections_soa(measured, weight, state, fs, params.max_gap_s)
        return after, corr, tau_p


def hinge_axes_in_world(
    thigh_quat: Float[Array, "N 4"],
    shank_quat: Float[Array, "N 4"],
    n_thigh: Float[Array, "3"],
    n_shank: Float[Array, "3"],
) -> tuple[Float[Array, "N 3"], Float[Array, "N 3"]]:
    """``(R_WS/S n_S, R_WT/T n_T)``: the shank hinge axis in ``F_WS`` and the thigh's in ``F_WT``."""
    a, b = hinge_axes_in_world_soa(split(thigh_quat), split(shank_quat), split(n_thigh), split(n_shank))
    return jnp.stack(a, axis=-1), jnp.stack(b, axis=-1)


def hinge_axes_in_world_soa(thigh_quat, shank_quat, n_thigh, n_shank):
    """:func:`hinge_axes_in_world` on component tuples (the estimator's hot path)."""
    return soa.quat_rotate(shank_quat, n_shank), soa.quat_rotate(thigh_quat, n_thigh)
