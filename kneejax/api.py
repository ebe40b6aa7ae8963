"""The user entry points: orientations, calibration and estimation of a session or a batch of trials."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .angles import knee_signs
from .batching import PIECE, estimate_bucketed, estimate_groups
from .calibration import Calibration, calibrate_windows, undetermined
from .corrections import from_name, name_of
from .estimator import RESULTS, Result, Signals, estimate_batch
from .hinge_agreement import UpdateAgreement, recording_agreement
from .long import estimate_long
from .movement_calibration import MIN_RATE, calibrate_movement
from .orientation import estimate_pair
from .params import Params
from .rotations import normalize, rodrigues
from .session import Session
from .windows import no_flexion_error


def with_orientation(session: Session, recompute: bool = False) -> Session:
    """The session with orientation quaternions from kneejax's filter (:func:`kneejax.orientation.estimate_pair`).

    Only where the session has none, or for both IMUs when ``recompute`` (``estimate
    --orientation recompute``): 9D (heading from the magnetometer, east-north-up) when both IMUs
    have one, 6D otherwise. Each IMU's world frame is its own; the correction aligns them.

    The filter runs once per session object (:meth:`Session.once`): :func:`calibrate` and
    :func:`estimate` both call this, and a second call with the same session (as
    ``estimate(session, calibrate(session))``) reuses the first one's quaternions. A
    :class:`Session` is treated as immutable (change it with ``dataclasses.replace``, which gives
    a new object, not by writing into its arrays).
    """
    if not recompute and session.thigh_quat is not None and session.shank_quat is not None:
        return session
    return session.once("with_orientation", lambda: _oriented(session))


def _oriented(session: Session) -> Session:
    q_t, q_s = estimate_pair(session)
    return dataclasses.replace(session, thigh_quat=q_t, shank_quat=q_s)


#: ``method`` of :func:`calibrate`
CALIBRATION_METHODS = ("auto", "paper", "movement")


def calibrate(session: Session, method: str = "auto", **options) -> Calibration:
    """Calibration of a session (Section 2.2, Eqs. 1-4).

    ``method``: ``"paper"``: the still window and the flexion-only ``hinge_cal`` window (the
    paper's calibration); ``"movement"``: the still window and all of the recording's movement
    (:func:`kneejax.movement_calibration.calibrate_movement`, ``options`` passed on: ``tilt``,
    ``vertical_weight``, ``axes``; where only the thigh's axis is the sagittal one the shank's then
    from :func:`stand_referenced_shank`); ``"auto"`` (default): ``"paper"`` where the session has a
    ``hinge_cal`` window, else ``"movement"``, and ``"movement"`` too where that window leaves the
    axes undetermined (:func:`kneejax.calibration.undetermined`: a squat taken for a flexion-only
    movement). The session may be the recording itself or a
    separate calibration recording; orientations from kneejax's filter where it has none
    (:func:`with_orientation`).
    """
    if method not in CALIBRATION_METHODS:
        raise ValueError(f"calibration method must be one of {CALIBRATION_METHODS}, got {method!r}")
    session = with_orientation(session)
    if method == "movement" or (method == "auto" and getattr(session, "hinge_cal", None) is None):
        return _from_movement(session, options)
    if session.hinge_cal is None:  # "paper" asked for, and the recording has no flexion-only movement
        raise no_flexion_error(session.source)
    still = session.window("still")
    window = session.window("hinge_cal")
    cal = calibrate_windows(
        session.thigh_acc[still],
        session.shank_acc[still],
        session.thigh_gyr[window],
        session.shank_gyr[window],
        session.thigh_quat[window],
        session.shank_quat[window],
        fs=session.fs,
        thigh_gyr_still=session.thigh_gyr[still],
        shank_gyr_still=session.shank_gyr[still],
    )
    if method == "auto" and undetermined(cal, session.thigh_gyr[window], session.shank_gyr[window]):
        return _from_movement(session, options)
    return cal


def _from_movement(session: Session, options: dict) -> Calibration:
    """The movement calibration of :func:`calibrate` (the shank's axis stand-referenced where only
    the thigh's is the sagittal one)."""
    cal, fit = calibrate_movement(session, with_fit=True, **options)
    return stand_referenced_shank(session, cal) if float(fit.sagittal) == 1 else cal


#: the correction of a calibration from ordinary movement: :func:`default_correction` gives it, and
#: :func:`stand_referenced_shank` measures the movement's IE with it (updates only where the person
#: stands, so the knee's IE in movement is not taken for frame misalignment)
MOVEMENT_CORRECTION = "tracked"


def default_correction(calibration: Calibration) -> str:
    """The correction a session gets where none is asked for (``kneejax estimate`` without
    ``--correction`` or ``--params``), from where its calibration came from.

    ``"paper"`` for the paper's calibration (a flexion-only ``hinge_cal`` window: the paper's
    protocol and its method, Eqs. 6-13, unchanged). :data:`MOVEMENT_CORRECTION` (``"tracked"``:
    updates only where the person stands still, the hinge information of the movement tracking the
    frames' drift in between) for a calibration from ordinary movement (``calibration.movement``):
    such a recording is people walking, landing or cutting, where Eqs. 10-13 hold for moments while
    the knee turns in IE/AA, so the paper's updates take the knee's own IE/AA for frame misalignment,
    and bouts run for tens of seconds between stands, which ``"tracked"`` bridges with the
    movement's hinge information (the figures: docs/corrections.md).
    :class:`Params` keeps ``"paper"`` as its default: this choice is made where the calibration is known.
    """
    return MOVEMENT_CORRECTION if float(calibration.movement) > 0 else "paper"


#: the correction a paper calibration gets where the paper's updates do not agree as a hinge's
#: (:func:`estimate_default`): updates only where the person stands still, in the standing pose
NOT_A_HINGE_CORRECTION = "standing"


class DefaultEstimate(NamedTuple):
    """:func:`estimate_default`'s outcome: ``result`` and the ``params`` it was made with (their
    correction the one chosen), and ``agreement``, the paper's updates' agreement
    (:func:`kneejax.hinge_agreement.update_agreement`; ``None`` where the calibration's default is
    not ``"paper"``, so that nothing was judged)."""

    result: Result
    params: Params
    agreement: UpdateAgreement | None


def judge(session: Session, result, params: Params) -> tuple[Params, UpdateAgreement | None]:
    """The thresholds a recording is to be estimated with, given its estimate ``result`` with
    ``params``: where their correction is ``"paper"``, the paper's updates judged
    (:func:`kneejax.hinge_agreement.recording_agreement`) and, where they do not agree as a
    hinge's, ``params`` with :data:`NOT_A_HINGE_CORRECTION`; otherwise ``params`` itself (the same
    object: nothing to estimate again) and no agreement."""
    if name_of(params.correction) != "paper":
        return params, None
    agreement = recording_agreement(session, result)
    if agreement.agrees:
        return params, agreement
    return dataclasses.replace(params, correction=from_name(NOT_A_HINGE_CORRECTION)), agreement


def hinge_test_params(calibration: Calibration, params: Params) -> Params | None:
    """The thresholds of the estimate whose paper's updates tell whether a recording's knee acts as a
    hinge (:func:`kneejax.hinge_agreement.recording_agreement`), for an estimate with ``params``.

    The uncertainty of a flexion-only calibration depends on it whatever correction runs
    (:func:`kneejax.uncertainty.judged`: the axes of a knee whose IE / AA come with its flexion are
    a person's, not a hinge's). ``None`` for a calibration from ordinary movement (its model does
    not depend on it); ``params`` itself where its correction is the paper's (its own estimate
    tells); else ``params`` with the paper's correction (one more estimate)."""
    if float(np.asarray(calibration.movement)) > 0:
        return None
    if name_of(params.correction) == "paper":
        return params
    return dataclasses.replace(params, correction=from_name("paper"))


def hinge_test(session: Session, calibration: Calibration, result, params: Params, run=None) -> UpdateAgreement | None:
    """The paper's updates' agreement of a recording estimated with a *named* correction
    (``result`` with ``params``), for its uncertainty (:func:`hinge_test_params`); the correction is
    not changed. ``run(session, calibration, params) -> Result`` (default :func:`estimate`) makes
    the paper's estimate where ``params``' correction is another."""
    test = hinge_test_params(calibration, params)
    if test is None:
        return None
    return recording_agreement(session, result if test is params else (estimate if run is None else run)(session, calibration, test))


def estimate_default(session: Session, calibration: Calibration, params: Params | None = None, run=None) -> DefaultEstimate:
    """The estimate ``kneejax estimate`` makes where no correction is named.

    ``params``: the thresholds with :func:`default_correction`'s correction (default: the paper's
    thresholds with it). Where that is ``"paper"`` (the paper's calibration), it stays where the
    paper's updates in the recording's movement agree as a hinge's do
    (:mod:`kneejax.hinge_agreement`: updates less than a second apart measure the same correction);
    where they do not, the knee's IE / AA came with its flexion at those updates, and the recording
    is estimated again with :data:`NOT_A_HINGE_CORRECTION` (:func:`judge`; simulated people with
    a flexion-only movement, consumer sensors: walking IE 6.95 -> 0.72 deg RMS, cutting 6.80 ->
    1.29, stairs 8.21 -> 1.37; the knee analog's hinge scenarios keep ``"paper"``:
    docs/corrections.md). ``run(session, calibration, params) -> Result`` of the whole recording
    (default :func:`estimate`) makes both estimates.
    """
    run = estimate if run is None else run
    params = Params(correction=default_correction(calibration)) if params is None else params
    result = run(session, calibration, params)
    chosen, agreement = judge(session, result, params)
    if chosen is params:
        return DefaultEstimate(result, params, agreement)
    return DefaultEstimate(run(session, calibration, chosen), chosen, agreement)


def stand_referenced_shank(session: Session, calibration: Calibration) -> Calibration:
    """The shank's hinge axis turned about its superior axis by the movement's mean IE.

    A hinge axis fitted on movement is, in the shank's frame, the knee's flexion axis in the
    movement's mean pose: ``K^T X = Ry(-AA) Rz(-IE) X`` for ``K = Rx(FE) Rz(IE) Ry(AA)`` (Eq. 9's
    decomposition), i.e. the standing pose's axis turned by the mean IE about the superior axis ``Z``.
    :data:`MOVEMENT_CORRECTION` anchors the world frames where the person stands (IE = 0 by the
    truth's convention), so its IE over the moving samples (either segment turning faster than
    :data:`~kneejax.movement_calibration.MIN_RATE`) measures that turn; the axis is turned back by it.
    One pass: a second hardly moves the axes (docs/calibration.md).
    """
    r = estimate(session, calibration, Params(correction=MOVEMENT_CORRECTION))
    gyr = np.stack([np.asarray(session.thigh_gyr), np.asarray(session.shank_gyr)])
    moving = np.any(np.linalg.norm(gyr, axis=-1) > MIN_RATE, axis=0)
    ie = np.asarray(r.ie, np.float64)[moving]
    ie = ie[np.isfinite(ie)]
    if ie.size == 0:
        return calibration
    turn = rodrigues(normalize(calibration.a0_shank), jnp.asarray(np.radians(np.mean(ie)), jnp.float32))
    return eqx.tree_at(lambda c: c.n_shank, calibration, turn @ calibration.n_shank)


def estimate(
    session: Any,  # a Session or Signals; anything else is a TypeError that says what to do
    calibration: Calibration | None = None,
    params: Params | None = None,
    piece: int | None = PIECE,
    throw: bool = False,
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
        throw: raise (``equinox``'s runtime error, as optimistix's ``throw=True``) unless every
            recording or trial is :attr:`RESULTS.successful`; by default the codes are returned
            in ``result.result``, one per trial when batched.

    Compiled once per padded length (and correction variant): a single recording is padded to
    its :func:`kneejax.shapes.fine_bucket_length` (8 lengths per doubling) and cut back, so a recording
    of another length in the same bucket reuses the compiled function; a batch of trials compiles
    once per shape.
    """
    params = Params.default() if params is None else params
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
    result = _estimate(session, calibration, params, piece)
    if throw:
        result = result.result.error_if(result, result.result != RESULTS.successful)
    return result


def _estimate(signals: Signals, calibration: Calibration, params: Params, piece: int | None) -> Result:
    if signals.thigh_gyr.ndim == 3:
        trials, n = signals.valid.shape
        group = trials if piece is None else max(1, piece // n)
        if trials <= group:
            return estimate_batch(signals, calibration, params)
        return estimate_groups(signals, calibration, params, group)
    if piece is not None and signals.valid.shape[-1] > piece:
        return estimate_long(signals, calibration, params, piece)
    return estimate_bucketed(signals, calibration, params, most=piece)


def for_knee(result, knee: str):
    """``result`` with IE and AA signed for a ``"right"`` or ``"left"`` knee (:func:`kneejax.angles.knee_signs`)."""
    _, s_ie, s_aa = knee_signs(knee)
    return eqx.tree_at(lambda r: (r.ie, r.aa), result, (s_ie * result.ie, s_aa * result.aa))
