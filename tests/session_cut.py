"""A stretch of a session for the live tests: its signals' samples, without the whole session's
trial windows and truth (their indices and samples belong to the whole recording)."""

from __future__ import annotations

import dataclasses

#: the per-sample signals of a :class:`kneejax.session.Session`
SIGNALS = ("thigh_gyr", "shank_gyr", "thigh_acc", "shank_acc", "thigh_quat", "shank_quat", "thigh_mag", "shank_mag")


def cut_signals(session, start: int, n: int, **fields):
    """``session`` with samples ``[start, start + n)`` of its signals, no trials and no truth;
    ``fields`` replaced too (e.g. a ``still`` window in the stretch's own indices)."""
    cut = {k: getattr(session, k)[start:start + n] for k in SIGNALS if getattr(session, k) is not None}
    return dataclasses.replace(session, **cut, trials=None, truth_deg=None, **fields)
