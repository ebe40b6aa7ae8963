"""The ``"tracked"`` correction: stands anchor the world frames, the hinge in movement tracks their drift.

Two facts of human recordings, measured in docs/corrections.md:

* the paper's updates during movement (Eqs. 10-11 in mid-stance, Eqs. 12-13 in the swing) read
  the knee's IE / AA at that moment as frame misalignment, and a walking knee's mean IE differs
  from the standing pose's by several degrees; updates while the person stands still
  (``"standing"``) measure the frames alone, but leave the bouts between stands to Case 2 (tens
  of seconds, through which a 6D filter's heading drifts);
* the hinge information during movement (:func:`kneejax.corrections.smoother.hinge_quality_soa`)
  is there at almost every stride, and its *changes* follow the drift of the frames, while its
  *level* carries the movement's mean IE / AA.

So the correction is ``C_WT/WS = R H``:

* ``H``: the ``"smoother"``'s posterior heading (a random walk, the heading of Eqs. 6-8 measured
  per sample) from the movement's hinge information alone (no strict updates): continuous, it
  follows the drift, offset by the movement's mean IE. Heading only: orientation filters that
  find the vertical from gravity drift apart about it, not in tilt, and the small constant tilt
  between their frames is measured at the stands (``R``); a tilt tracked through movement would
  also take FE for misalignment where the hinge axes are off (docs/corrections.md);
* ``R``: the ``"standing"`` correction measured in the frames ``H`` has already aligned, i.e.
  Eqs. 6-8 from ``H a`` to ``b`` at the stand updates (Case 1a while the person stands still), and
  Case 2 between them. At a stand ``R H`` is exactly the stand's correction; between two stands
  ``R`` moves linearly from one stand's residual offset to the next one's, so the bout's level is
  removed and its drift kept.

**Special cases** (tests/test_tracked.py): with a constant ``H`` (the movement's information made
negligible) it is ``"standing"``, since the slerp of Case 2 is invariant under a common right
factor; without stand updates (``R`` the identity) it is the ``"smoother"`` on the movement's
heading information alone. Its criteria are ``"standing"``'s (quiet stands, no Case 1b, the
stationary tilt-rate condition on at :data:`kneejax.params.STAND_TILT_RATE`, so AA moved with
the leg near the vertical is no update). Everything is differentiable in its smoother's noise and
weight parameters (:attr:`Tracked.smoother`) and the thresholds (``kneejax tune --correction tracked``).

Long recordings: ``H``'s border states are the smoother's (:func:`~kneejax.corrections.smoother.filter_borders`);
``R``'s Case 2 summaries need ``H``, so :meth:`Tracked.borders` runs one more pass over the
stored measurements (``H`` per piece, then the residuals' signs chained and summarised); a piece's
border state is a :class:`TrackedBorder`.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .. import soa
from ..case2 import (
    Case2State,
    border_states,
    case2_summary,
    continuous_signs_soa,
    hold_corrections_soa,
    interpolate_corrections_soa,
)
from .base import AbstractCorrection, Case2Border, Soa, Stationary
from .paper import aligned_correction_soa
from .smoother import (
    N_CHANNELS,
    CausalSmootherState,
    Smoother,
    SmootherBorder,
    causal_measurements,
    filter_borders,
    filtered_soa,
    measurements_soa,
    smooth_soa,
)

#: the measurement's channels: the smoother's (its hinge information only), then ``a`` and ``b``
#: (the hinge axes in the two world frames)
SOFT = slice(0, N_CHANNELS)
AXES_A = slice(N_CHANNELS, N_CHANNELS + 3)
AXES_B = slice(N_CHANNELS + 3, N_CHANNELS + 6)


class TrackedBorder(NamedTuple):
    """:class:`Tracked`'s states at the borders of a piece.

    ``track``: the smoother's filter states of ``H``; ``residual``: Case 2's of ``R``; ``ref``: the
    last residual correction before the piece ``(w, x, y, z)`` (its signs are chained from it;
    zeros: none).
    """

    track: SmootherBorder
    residual: Case2Border
    ref: Soa


class Hold(NamedTuple):
    """The causal state of a correction held between updates (Case 2's plain causal form).

    ``case2``: Case 2's forward state (:class:`~kneejax.case2.Case2State`); ``ref``: the last
    measured correction ``(w, x, y, z)``, signs chained (the next one's sign reference; zeros: none).
    """

    case2: Case2State
    ref: Soa

    @classmethod
    def empty(cls, dtype=jnp.float32) -> Hold:
        """Before a recording's first sample: no update, no sign reference."""
        return cls(Case2State.empty(dtype), tuple(jnp.zeros((), dtype) for _ in range(4)))

    def then(self, measured: Soa, weight, valid) -> tuple[Hold, Soa, Float[Array, " N"]]:
        """The state after a chunk of measured corrections (their signs chained on from :attr:`ref`,
        :func:`~kneejax.case2.continuous_signs_soa`), the correction held at every sample of it and
        the samples since the last update."""
        measured = continuous_signs_soa(measured, self.ref)
        corr, tau_p, case2 = hold_corrections_soa(measured, weight, self.case2, valid)
        return Hold(case2, tuple(m[-1] for m in measured)), corr, tau_p


class TrackedState(NamedTuple):
    """The causal state of :class:`Tracked`: the track's (forward filter and windows) and the held
    residual's (its signs chained there)."""

    track: CausalSmootherState
    residual: Hold


def residual_measurements_soa(h, a, b, ref=None):
    """Eqs. 6-8 (heading first, :func:`~kneejax.corrections.paper.aligned_correction_soa`) from
    ``H a`` onto ``b`` at every sample, signs chained from ``ref`` (:func:`kneejax.case2.continuous_signs_soa`)."""
    return continuous_signs_soa(aligned_correction_soa(soa.quat_rotate(h, a), b), ref)


class Tracked(AbstractCorrection[TrackedBorder]):
    """``R H``: the smoother's movement-only track ``H``, anchored at the stands by ``R`` (module docstring).

    Attributes:
        smoother: the track's noise settings (its heading channels only: ``heading_rw``,
            ``hinge_sd``, ``residual``; the track has no strict updates and no tilt); its own
            criteria options are not read.
        stationary: the criteria options: :meth:`~kneejax.corrections.base.Stationary.standing`.
    """

    smoother: Smoother = eqx.field(default_factory=Smoother)
    stationary: Stationary = eqx.field(default_factory=Stationary.standing)

    tracks_drift: ClassVar[bool] = True
    windows: ClassVar[int] = Smoother.windows

    def settings(self):
        return self.smoother.settings()

    def with_settings(self, **values):
        return dataclasses.replace(self, smoother=self.smoother.with_settings(**values))

    def time_constants(self):
        return self.smoother.time_constants()  # its track is the smoother's heading channels

    def with_min_time_constant(self, seconds):
        return dataclasses.replace(self, smoother=self.smoother.with_min_time_constant(seconds))

    def measure(self, signals, calibration, params, a, b, weight):
        soft = measurements_soa(a, b, jnp.zeros_like(weight), signals, calibration, params, self.smoother)
        return tuple(soft) + tuple(a) + tuple(b)  # its tilt channels are not used: H is a heading

    def chain(self, measured, ref=None):
        return measured  # the residuals are chained once H is known (interpolate)

    def interpolate(self, measured, weight, valid, fs, params, border=None):
        track, residual, ref = (None, None, None) if border is None else border
        before, after = (None, None) if residual is None else residual
        h, since = smooth_soa(measured[SOFT], self.smoother, fs, track, tilt=False)
        r_meas = residual_measurements_soa(h, measured[AXES_A], measured[AXES_B], ref)
        r, tau_p, _ = interpolate_corrections_soa(r_meas, weight, before, after, valid)
        return soa.quat_mul(r, h), jnp.minimum(tau_p, since)

    def piece_summary(self, measured, weight, valid):
        return None  # both parts' border states come from the stored measurements (borders)

    def causal_state(self, dtype=jnp.float32) -> TrackedState:
        return TrackedState(CausalSmootherState.empty(dtype), Hold.empty(dtype))

    def causal(self, state: TrackedState, signals, calibration, params, a, b, weight):
        """``R H`` with ``H`` the track's forward filter (no backward pass) and ``R`` the last stand's
        residual held (Case 2's causal form): between stands the track alone follows the drift."""
        soft, windows = causal_measurements(state.track, a, b, jnp.zeros_like(weight), signals, calibration, params,
                                            self.smoother)
        h, since, filt = filtered_soa(soft, self.smoother, signals.fs, state.track.filter, tilt=False)
        r_meas = aligned_correction_soa(soa.quat_rotate(h, a), b)
        residual, r, tau_p = state.residual.then(r_meas, weight, signals.valid.astype(weight.dtype))
        return TrackedState(CausalSmootherState(filt, windows), residual), soa.quat_mul(r, h), jnp.minimum(tau_p, since)

    def borders(self, pieces, params, fs, dtype):
        tracks = filter_borders([p.measured[SOFT] for p in pieces], self.smoother, fs, dtype, tilt=False)
        summaries, refs = [], [tuple(jnp.zeros((), dtype) for _ in range(4))]  # zeros: no sign reference
        for p, track in zip(pieces, tracks):
            summary, last = _residual_summary(p.measured, p.weight, p.valid, self.smoother, jnp.asarray(fs, dtype), track, refs[-1])
            summaries.append(summary)
            refs.append(last)
        residuals = [Case2Border(*b) for b in zip(*border_states(summaries, dtype))]
        return [TrackedBorder(*b) for b in zip(tracks, residuals, refs[:-1])]


@eqx.filter_jit
def _residual_summary(measured, weight, valid, smoother: Smoother, fs, track: SmootherBorder, ref):
    """One piece's residual corrections (``H`` smoothed with its border states): their Case 2
    summary and the last one (the next piece's sign reference)."""
    h, _ = smooth_soa(measured[SOFT], smoother, fs, track, tilt=False)
    r_meas = residual_measurements_soa(h, measured[AXES_A], measured[AXES_B], ref)
    return case2_summary(r_meas, weight, valid), tuple(c[-1] for c in r_meas)
