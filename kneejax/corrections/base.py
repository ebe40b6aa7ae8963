"""The interface of the world-frame corrections ``C_WT/WS`` measured at every sample (Eqs. 6-8).

``C_WT/WS`` maps vectors from the shank IMU's world frame ``F_WS`` into the thigh IMU's world frame
``F_WT``. At an update sample (the knee acts as a hinge, :mod:`kneejax.criteria`) the two world
frames are re-aligned by a rotation that carries the shank's hinge axis ``a = R_WS/S n_S`` onto
the thigh's ``b = R_WT/T n_T``; Case 2 (:mod:`kneejax.case2`) interpolates between updates. A
variant says how that rotation is formed from ``a`` and ``b``; one variant per module of this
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
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .. import soa
from ..case2 import border_states, case2_summary, continuous_signs_soa, interpolate_corrections_soa
from ..soa import split

#: a vector or quaternion as a tuple of its components (``kneejax.soa``), each of shape (N,)
Soa = tuple


class AbstractCorrection(eqx.Module):
    """How ``C_WT/WS`` is measured from the hinge axes in the two world frames.

    Class attributes:
        name: the variant's name (``Params.correction``, ``--correction``).
        applied: False for Eq. 5 (the estimator then leaves the orientations uncorrected).
        windows: how many two-sided exponential windows (time constant ``Params.window_s``) the
            variant reads, nested; a piece of a long recording needs that much context
            (:func:`kneejax.long.context_samples`).
    """

    name: ClassVar[str]
    applied: ClassVar[bool] = True
    windows: ClassVar[int] = 0

    def measure_signals(self, a: Soa, b: Soa, weight: Float[Array, " N"], signals, calibration, params, token) -> Soa:
        """What the variant measures at every sample, given everything the estimator has.

        The default is :meth:`measure` (a correction quaternion per sample, interpolated by Case 2
        between updates). A variant that also reads the angular rates (``signals``: the
        estimator's ``Signals``; ``calibration``; ``params``) overrides this and :meth:`interpolate`
        (:class:`~kneejax.corrections.smoother.Smoother`).
        """
        return self.measure(a, b, weight, params.window_s * signals.fs, token)

    def chain(self, measured: Soa, ref=None) -> Soa:
        """The measured corrections with their signs chained (:func:`kneejax.case2.continuous_signs_soa`,
        for Case 2's averages); ``ref``: the last measured correction before these."""
        return continuous_signs_soa(measured, ref)

    def interpolate(self, measured: Soa, weight: Float[Array, " N"], valid, fs, params, before=None, after=None,
                    token=None) -> tuple[Soa, Float[Array, " N"]]:
        """``C_WT/WS`` at every sample and the samples since the last update: Case 2 between the
        updates (:func:`kneejax.case2.interpolate_corrections_soa`; ``before`` / ``after``: its
        :class:`~kneejax.case2.Case2State` at the borders of a piece of a longer recording)."""
        corr, tau_p, _ = interpolate_corrections_soa(measured, weight, before, after, valid, token=token)
        return corr, tau_p

    # -- a long recording in pieces (kneejax.long.estimate_long) ----------------------------------
    def piece_summary(self, measured: Soa, weight: Float[Array, " N"], valid: Float[Array, " N"]):
        """What the first pass over a piece keeps for :meth:`borders` besides its measurements (inside
        jit): its Case 2 summary (:func:`kneejax.case2.case2_summary`)."""
        return case2_summary(measured, weight, valid)

    def borders(self, pieces: list, params, fs, dtype) -> tuple[list, list]:
        """The exact states at every border of a recording in pieces, as :meth:`interpolate` takes them.

        ``pieces``: per piece in order ``((case1a, case1b, measured, valid), summary)`` from the first
        pass (:meth:`piece_summary`). Returns ``(before, after)``, one state per piece: the Case 2
        states chained from the summaries (:func:`kneejax.case2.border_states`).
        """
        return border_states([summary for _, summary in pieces], dtype)

    @abc.abstractmethod
    def measure(self, a: Soa, b: Soa, weight: Float[Array, " N"], tau_samples: Float[Array, ""], token) -> Soa:
        """``C_WT/WS`` (unit quaternion components ``(w, x, y, z)``) at every sample.

        Args:
            a: ``R_WS/S n_S``, the shank hinge axis in the shank world frame, components (N,).
            b: ``R_WT/T n_T``, the thigh hinge axis in the thigh world frame, components (N,).
            weight: update weight per sample in [0, 1] (Case 1a + Case 1b), 0 on padding.
            tau_samples: the window time constant ``Params.window_s * fs``, samples.
            token: the pipeline's stage token (:func:`kneejax._xla.stage`).
        """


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
