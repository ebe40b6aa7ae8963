"""Does the knee act as a hinge where the paper's criteria say so? The agreement of its updates.

Every update of the ``"paper"`` correction (Case 1a, Eqs. 10-11; Case 1b, Eqs. 12-13) measures
``C_WT/WS`` from the two hinge axes (Eqs. 6-8) on the premise that the knee is a hinge at that
moment, i.e. that its IE and AA are those of the standing pose. The world frames drift apart
slowly (a filter's heading, tenths of a degree per second at most), so for a hinge two updates
less than a second apart measure the same correction to within that drift and the axes' noise.
A human knee's IE and AA come with its flexion (screw-home, valgus in landing: docs/human.md),
and its walking has updates in mid-stance (Case 1a) and in the swing (Case 1b) a few tenths of a
second apart at flexions 40 deg apart: they measure corrections that differ by the IE and AA
between those poses, several degrees, and the paper's correction then carries that IE / AA
into the angles (simulated walking with ideal sensors: IE 6.7 deg RMS where no correction gives
0.08; docs/corrections.md).

:func:`update_agreement` measures it from an estimate: the corrections at the middles of
consecutive runs of update samples at most :data:`WINDOW_S` apart, the angle between each such
pair, and their root mean square. The still period and the flexion-only ``hinge_cal`` window are
left out: the first is where the frames are defined, the second is the hinge by protocol; what is
judged is the recording's own movement. Host arrays in and out; quaternions ``(w, x, y, z)``, degrees, seconds.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .rotations import quat_angle, quat_conj, quat_mul

__all__ = ["AGREEMENT_DEG", "MIN_PAIRS", "WINDOW_S", "UpdateAgreement", "recording_agreement", "update_agreement"]

#: two updates at most this far apart (s) are compared: the frames cannot drift apart by more than
#: a few tenths of a degree in that time, and a stride's mid-stance and swing are within it
WINDOW_S = 1.0
#: the RMS angle (deg) between such pairs above which the updates do not agree: the knee analog's
#: hinge scenarios give 0.02-1.1 (noise, filter drift), simulated people 1.1-10, the analog's
#: false updates (IE or AA moved with the leg vertical) 1.7-13 (docs/corrections.md)
AGREEMENT_DEG = 1.5
#: fewer pairs than this are no evidence either way (the updates are taken to agree)
MIN_PAIRS = 3


class UpdateAgreement(NamedTuple):
    """The agreement of one recording's updates (:func:`update_agreement`).

    ``rms_deg``: RMS angle between the corrections of consecutive update runs at most
    :data:`WINDOW_S` apart, deg (NaN where there are no pairs); ``pairs``: how many pairs.
    """

    rms_deg: float
    pairs: int

    @property
    def agrees(self) -> bool:
        """Whether the updates agree as a hinge's do (too few pairs: taken to agree)."""
        return self.pairs < MIN_PAIRS or not self.rms_deg > AGREEMENT_DEG


def update_agreement(correction, update, fs: float, exclude=(), window_s: float = WINDOW_S) -> UpdateAgreement:
    """The agreement of an estimate's updates with one another.

    Args:
        correction: ``(N, 4)`` ``C_WT/WS`` per sample, unit quaternions ``(w, x, y, z)``
            (:attr:`kneejax.Result.correction`; at an update sample it is that update's measurement).
        update: ``(N,)`` update weights (:attr:`kneejax.Result.update`; > 0.5 is an update).
        fs: sample rate, Hz.
        exclude: ``[start, stop)`` sample windows left out (``None`` entries are skipped): the
            still period and the ``hinge_cal`` window.
        window_s: the largest gap between two compared runs, s.
    """
    up = np.asarray(update, np.float64) > 0.5
    for w in exclude:
        if w is not None:
            up[int(w[0]):int(w[1])] = False
    idx = np.flatnonzero(up)
    if idx.size < 2:
        return UpdateAgreement(float("nan"), 0)
    breaks = np.flatnonzero(np.diff(idx) > 1)
    starts, stops = np.r_[idx[0], idx[breaks + 1]], np.r_[idx[breaks], idx[-1]]
    q = np.asarray(correction, np.float64)[(starts + stops) // 2]
    near = (starts[1:] - stops[:-1]) / float(fs) <= window_s
    if not near.any():
        return UpdateAgreement(float("nan"), 0)
    angle = np.degrees(np.asarray(quat_angle(quat_mul(quat_conj(q[:-1][near]), q[1:][near])), np.float64))
    return UpdateAgreement(float(np.sqrt(np.mean(angle**2))), int(near.sum()))


def recording_agreement(session, result) -> UpdateAgreement:
    """:func:`update_agreement` of one recording's estimate (``session``: its ``fs``, ``still`` and
    ``hinge_cal``, left out; ``result``: a :class:`kneejax.Result` of the whole recording)."""
    return update_agreement(np.asarray(result.correction), np.asarray(result.update), float(session.fs),
                            exclude=(session.still, session.hinge_cal))
