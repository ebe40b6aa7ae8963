"""The user entry points: orientations, calibration and estimation of a session or a batch of trials."""

from __future__ import annotations

import dataclasses
from typing import Mapping

import equinox as eqx

from .angles import knee_signs
from .batching import PIECE, estimate_groups
from .calibration import Calibration, calibrate_windows
from .estimator import Result, Signals, estimate_batch, estimate_one
from .long import estimate_long
from .movement_calibration import calibrate_movement
from .orientation import estimate_pair
from .params import Params
from .session import Session


def with_orientation(session: Session, recompute: bool = False) -> Session:
    """The session with orientation quaternions from :func:`kneejax.orientation.estimate_orientation`.

    Only where the session has none, or for both IMUs when ``recompute`` (``estimate
    --orientation recompute``): 9D (heading from the magnetometer) when both IMUs have one, 6D
    otherwise. Each IMU's world frame is its own; the correction aligns them.
    """
    if not recompute and session.thigh_quat is not None and session.shank_quat is not None:
        return session
    q_t, q_s = estimate_pair(session.thigh_gyr, session.shank_gyr, session.thigh_acc, session.shank_acc,
                             session.fs, session.thigh_mag, session.shank_mag)
    return dataclasses.replace(session, thigh_quat=q_t, shank_quat=q_s)


#: ``method`` of :func:`calibrate`
CALIBRATION_METHODS = ("auto", "paper", "movement")


def calibrate(session: Session, method: str = "auto", **options) -> Calibration:
    """Calibration of a session (Section 2.2, Eqs. 1-4).

    ``method``: ``"paper"``: the still window and the flexion-only ``hinge_cal`` window (the
    paper's calibration); ``"movement"``: the still window and all of the recording's movement
    (:func:`kneejax.movement_calibration.calibrate_movement`, ``options`` passed on: ``tilt``,
    ``vertical_weight``); ``"auto"`` (default): ``"paper"`` where the session has a ``hinge_cal``
    window, else ``"movement"``. The session may be the recording itself or a separate
    calibration recording; orientations from kneejax's filter where it has none
    (:func:`with_orientation`).
    """
    if method not in CALIBRATION_METHODS:
        raise ValueError(f"calibration method must be one of {CALIBRATION_METHODS}, got {method!r}")
    session = with_orientation(session)
    if method == "movement" or (method == "auto" and getattr(session, "hinge_cal", None) is None):
        return calibrate_movement(session, **options)
    still = session.window("still")
    cal = session.window("hinge_cal")
    return calibrate_windows(
        session.thigh_acc[still],
        session.shank_acc[still],
        session.thigh_gyr[cal],
        session.shank_gyr[cal],
        session.thigh_quat[cal],
        session.shank_quat[cal],
        fs=session.fs,
    )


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
        session = with_orientation(session)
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
            return estimate_batch(session, calibration, params)
        return estimate_groups(session, calibration, params, group)
    if piece is not None and session.valid.shape[-1] > piece:
        return estimate_long(session, calibration, params, piece)
    return estimate_one(session, calibration, params)


def for_knee(result, knee: str):
    """``result`` with IE and AA signed for a ``"right"`` or ``"left"`` knee (:func:`kneejax.angles.knee_signs`)."""
    _, s_ie, s_aa = knee_signs(knee)
    return eqx.tree_at(lambda r: (r.ie, r.aa), result, (s_ie * result.ie, s_aa * result.aa))
