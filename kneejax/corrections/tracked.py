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
  also take FE for misalignment where the hinge axes are off (0.4-0.8 deg of FE on the analog);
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
the leg near the vertical is no update). Everything is differentiable in the smoother's noise and
weight parameters and the thresholds (``kneejax tune --correction tracked``).

Long recordings: ``H``'s border states are the smoother's (:func:`~kneejax.corrections.smoother.filter_borders`);
``R``'s Case 2 summaries need ``H``, so :meth:`Tracked.borders` runs one more pass over the
stored measurements (``H`` per piece, then the residuals' signs chained and summarised).
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from .. import soa
from ..case2 import border_states, case2_summary, continuous_signs_soa, interpolate_corrections_soa
from .base import AbstractCorrection
from .paper import aligned_correction_soa
from .smoother import N_CHANNELS, Smoother, filter_borders, measurements_soa, smooth_soa

#: the measurement's channels: the smoother's (its hinge information only), then ``a`` and ``b``
#: (the hinge axes in the two world frames)
SOFT = slice(0, N_CHANNELS)
AXES_A = slice(N_CHANNELS, N_CHANNELS + 3)
AXES_B = slice(N_CHANNELS + 3, N_CHANNELS + 6)


def residual_measurements_soa(h, a, b, ref=None):
    """Eqs. 6-8 (heading first, :func:`~kneejax.corrections.paper.aligned_correction_soa`) from
    ``H a`` onto ``b`` at every sample, signs chained from ``ref`` (:func:`kneejax.case2.continuous_signs_soa`)."""
    return continuous_signs_soa(aligned_correction_soa(soa.quat_rotate(h, a), b), ref)


class Tracked(AbstractCorrection):
    """``R H``: the smoother's movement-only track ``H``, anchored at the stands by ``R`` (module docstring)."""

    name: ClassVar[str] = "tracked"
    windows: ClassVar[int] = Smoother.windows

    def measure(self, a, b, weight, tau_samples, token):
        raise TypeError("the tracked correction needs the angular rates: it measures through measure_signals")

    def measure_signals(self, a, b, weight, signals, calibration, params, token):
        soft = measurements_soa(a, b, jnp.zeros_like(weight), signals, calibration, params)
        return tuple(soft) + tuple(a) + tuple(b)  # its tilt channels are not used: H is a heading

    def chain(self, measured, ref=None):
        return measured  # the residuals are chained once H is known (interpolate)

    def interpolate(self, measured, weight, valid, fs, params, before=None, after=None, token=None):
        (h_before, c_before, ref), (h_after, c_after) = before or (None, None, None), after or (None, None)
        h, since = smooth_soa(measured[SOFT], params, fs, h_before, h_after, token=token, tilt=False)
        r_meas = residual_measurements_soa(h, measured[AXES_A], measured[AXES_B], ref)
        r, tau_p, _ = interpolate_corrections_soa(r_meas, weight, c_before, c_after, valid, token=token)
        return soa.quat_mul(r, h), jnp.minimum(tau_p, since)

    def piece_summary(self, measured, weight, valid):
        return None  # both parts' border states come from the stored measurements (borders)

    def borders(self, pieces, params, fs, dtype):
        h_before, h_after = filter_borders([m[SOFT] for (_, _, m, _), _ in pieces], params, fs, dtype, tilt=False)
        summaries, refs = [], [tuple(jnp.zeros((), dtype) for _ in range(4))]  # zeros: no sign reference
        for ((c1a, c1b, m, valid), _), hb, ha in zip(pieces, h_before, h_after):
            summary, last = _residual_summary(m, c1a + c1b, valid, params, jnp.asarray(fs, dtype), hb, ha, refs[-1])
            summaries.append(summary)
            refs.append(last)
        c_before, c_after = border_states(summaries, dtype)
        return list(zip(h_before, c_before, refs[:-1])), list(zip(h_after, c_after))


@eqx.filter_jit
def _residual_summary(measured, weight, valid, params, fs, h_before, h_after, ref):
    """One piece's residual corrections (``H`` smoothed with its border states): their Case 2
    summary and the last one (the next piece's sign reference)."""
    h, _ = smooth_soa(measured[SOFT], params, fs, h_before, h_after, tilt=False)
    r_meas = residual_measurements_soa(h, measured[AXES_A], measured[AXES_B], ref)
    return case2_summary(r_meas, weight, valid), tuple(c[-1] for c in r_meas)
