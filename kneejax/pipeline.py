"""The estimator: the paper's method as one jit-compiled, vmappable function.

Read in the order of the method::

    signals, calibration, params
      -> hinge criteria (Eqs. 10-13)            kneejax.criteria
      -> corrections at updates (Eqs. 6-8)       kneejax.correction
      -> interpolation between updates (Case 2)  kneejax.correction
      -> R_AT/AS (Eq. 9) -> FE, IE, AA           kneejax.angles

:func:`estimate_signals` is the pure function (jit / vmap / grad through it);
:func:`estimate` is the user entry point: it takes a :class:`~kneejax.session.Session` or
:class:`Signals` (with or without a leading trial axis), compiles once per shape, and returns a
:class:`Result` pytree.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from . import units
from .angles import decompose_xzy_c, knee_rotation_c
from .calibration import Calibration, calibrate_windows
from .correction import aligned_correction_c, heading_correction_c, hinge_axes_in_world_c, interpolate_corrections_c, smoothed_correction_c
from .rotations import c_quat_from_two_vectors, split
from .criteria import hinge_criteria
from .params import Params
from .session import Session


class RESULTS(eqx.Enumeration):
    """Result codes of :func:`estimate` (as ``optimistix.RESULTS``)."""

    successful = ""
    no_updates = (
        "the hinge criteria (Eqs. 10-13) never held: no world-frame correction could be computed, "
        "the angles are the uncorrected Eq. 5"
    )


class Signals(eqx.Module):
    """The per-sample inputs of the estimator (SI units, sensor frames), optionally batched.

    ``valid`` marks real samples; padding (``False``) never triggers an update, so unequal trials
    can share one batch.
    """

    thigh_gyr: Float[Array, "*B N 3"]
    shank_gyr: Float[Array, "*B N 3"]
    thigh_acc: Float[Array, "*B N 3"]
    shank_acc: Float[Array, "*B N 3"]
    thigh_quat: Float[Array, "*B N 4"]
    shank_quat: Float[Array, "*B N 4"]
    valid: Bool[Array, "*B N"]
    fs: Float[Array, "*B"]

    @classmethod
    def from_session(cls, session: Session, start: int = 0, stop: int | None = None) -> "Signals":
        """The samples ``[start, stop)`` of a session, as float32 JAX arrays."""
        s = slice(start, stop)
        f = lambda a: jnp.asarray(np.asarray(a[s], dtype=np.float32))  # noqa: E731
        thigh_quat, shank_quat = _orientations(session)
        n = len(session.thigh_gyr[s])
        return cls(
            thigh_gyr=f(session.thigh_gyr),
            shank_gyr=f(session.shank_gyr),
            thigh_acc=f(session.thigh_acc),
            shank_acc=f(session.shank_acc),
            thigh_quat=f(thigh_quat),
            shank_quat=f(shank_quat),
            valid=jnp.ones((n,), dtype=bool),
            fs=jnp.asarray(session.fs, dtype=jnp.float32),
        )


class Result(eqx.Module):
    """Output of :func:`estimate` (a leading trial axis on every field when batched).

    Attributes:
        fe, ie, aa: knee angles in degrees (``R_AT/AS = Rx(FE) Rz(IE) Ry(AA)``).
        case1a, case1b: Case 1a / 1b weights per sample (0/1 on the hard path).
        correction: ``C_WT/WS`` per sample (unit quaternions, shank world -> thigh world).
        since_update: samples since the previous update (before the first: since the start).
        update_share: share of valid samples that are updates.
        longest_gap_s: longest stretch without an update, s.
        calibration_residual: the hinge fit's RMS residual, rad/s.
        result: a :class:`RESULTS` code.
    """

    fe: Float[Array, "*B N"]
    ie: Float[Array, "*B N"]
    aa: Float[Array, "*B N"]
    case1a: Float[Array, "*B N"]
    case1b: Float[Array, "*B N"]
    correction: Float[Array, "*B N 4"]
    since_update: Float[Array, "*B N"]
    update_share: Float[Array, "*B"]
    longest_gap_s: Float[Array, "*B"]
    calibration_residual: Float[Array, "*B"]
    result: RESULTS

    @property
    def angles(self) -> Float[Array, "*B N 3"]:
        """``[FE, IE, AA]`` in degrees, stacked (outside the compiled function, see PERFORMANCE)."""
        return jnp.stack([self.fe, self.ie, self.aa], axis=-1)

    @property
    def update(self) -> Float[Array, "*B N"]:
        """Update weight (Case 1a or 1b)."""
        return self.case1a + self.case1b


def estimate_signals(signals: Signals, calibration: Calibration, params: Params) -> Result:
    """The whole per-sample pipeline for one recording (pure; jit / vmap / grad friendly)."""
    crit = hinge_criteria(
        signals.thigh_acc,
        signals.shank_acc,
        signals.thigh_gyr,
        signals.shank_gyr,
        calibration.a0_thigh,
        calibration.a0_shank,
        calibration.n_thigh,
        calibration.n_shank,
        params,
        fs=signals.fs,
    )
    valid = signals.valid.astype(crit.case1a.dtype)
    case1a = crit.case1a * valid
    case1b = crit.case1b * valid
    weight = case1a + case1b
    # the per-sample chain on component tuples (w, x, y, z): nothing is stacked until the outputs
    # (stacking inside the chain makes XLA recompute it per column; see docs/performance.md)
    thigh_quat, shank_quat = split(signals.thigh_quat), split(signals.shank_quat)
    a, b = hinge_axes_in_world_c(thigh_quat, shank_quat, split(calibration.n_thigh), split(calibration.n_shank))
    if params.correction == "absolute":
        measured = c_quat_from_two_vectors(a, b)  # Eqs. 6-8 literally
    elif params.correction == "heading":
        measured = heading_correction_c(a, b)  # about the shared vertical only
    elif params.correction == "windowed":
        # heading and tilt fitted over a window of updates (docs/corrections.md)
        measured = smoothed_correction_c(aligned_correction_c(a, b), weight, params.window_s * signals.fs)
    else:  # "paper", and "robust" (the paper's correction with the stationary rate condition)
        measured = aligned_correction_c(a, b)  # heading first, then Eqs. 6-8 on the rest
    corr, tau_p, _ = interpolate_corrections_c(measured, weight)
    q = knee_rotation_c(thigh_quat, shank_quat, split(calibration.q_at_t), split(calibration.q_as_s),
                        None if params.correction == "none" else corr)
    fe, ie, aa = decompose_xzy_c(q)
    n_valid = jnp.maximum(jnp.sum(valid), 1.0)
    share = jnp.sum(weight) / n_valid
    longest = jnp.max(tau_p * valid) / signals.fs
    return Result(
        fe=units.rad2deg(fe),
        ie=units.rad2deg(ie),
        aa=units.rad2deg(aa),
        case1a=case1a,
        case1b=case1b,
        correction=jnp.stack(corr, axis=-1),
        since_update=tau_p,
        update_share=share,
        longest_gap_s=longest,
        calibration_residual=calibration.residual_rms,
        result=RESULTS.where(jnp.sum(weight) > 0, RESULTS.successful, RESULTS.no_updates),
    )


_estimate_one = eqx.filter_jit(estimate_signals)
_estimate_batch = eqx.filter_jit(eqx.filter_vmap(estimate_signals, in_axes=(0, None, None)))


def _orientations(session: Session):
    """The session's orientation quaternions, or kneejax's own filter's where it has none."""
    if session.thigh_quat is not None and session.shank_quat is not None:
        return session.thigh_quat, session.shank_quat
    s = with_orientation(session, recompute=True)
    return s.thigh_quat, s.shank_quat


def with_orientation(session: Session, recompute: bool = False) -> Session:
    """The session with orientation quaternions from :func:`kneejax.orientation.estimate_orientation`.

    Only where the session has none, or for both IMUs when ``recompute`` (``estimate
    --orientation recompute``): 9D (heading from the magnetometer) when both IMUs have one, 6D
    otherwise. Each IMU's world frame is its own; the correction aligns them.
    """
    if not recompute and session.thigh_quat is not None and session.shank_quat is not None:
        return session
    from .orientation import estimate_pair

    q_t, q_s = estimate_pair(session.thigh_gyr, session.shank_gyr, session.thigh_acc, session.shank_acc,
                             session.fs, session.thigh_mag, session.shank_mag)
    return dataclasses.replace(session, thigh_quat=q_t, shank_quat=q_s)


def calibrate(session: Session) -> Calibration:
    """Calibration from a session's ``still`` and ``hinge_cal`` windows (Section 2.2, Eqs. 1-4).

    The session may be the recording itself or a separate calibration recording.
    """
    still = session.window("still")
    cal = session.window("hinge_cal")
    thigh_quat, shank_quat = _orientations(session)
    return calibrate_windows(
        session.thigh_acc[still],
        session.shank_acc[still],
        session.thigh_gyr[cal],
        session.shank_gyr[cal],
        thigh_quat[cal],
        shank_quat[cal],
    )


def estimate(
    session: Session | Signals,
    calibration: Calibration | None = None,
    params: Params | None = None,
) -> Result:
    """FE, IE, AA (degrees) of a session or of a batch of trials.

    Args:
        session: a :class:`Session` (calibrated from its own windows unless ``calibration`` is
            given) or :class:`Signals`, optionally with a leading trial axis (then the trials are
            vmapped and share one calibration).
        calibration: from :func:`calibrate`; required for :class:`Signals`.
        params: thresholds and variant; the paper's defaults if ``None``.

    Compiled once per input shape (and correction variant); later calls with the same shapes
    reuse the compiled function.
    """
    params = Params() if params is None else params
    if isinstance(session, Session):
        if calibration is None:
            calibration = calibrate(session)
        session = Signals.from_session(session)
    elif calibration is None:
        raise ValueError("estimate(Signals, ...) needs a calibration (kneejax.calibrate(session))")
    fn = _estimate_batch if session.thigh_gyr.ndim == 3 else _estimate_one
    return fn(session, calibration, params)


def batch_windows(session: Session, windows: np.ndarray, length: int | None = None) -> tuple[Signals, np.ndarray]:
    """Cut ``[start, stop)`` windows of a session into one padded batch of :class:`Signals`.

    Padding repeats the window's last sample and is marked invalid. Returns the batch and the
    window lengths.
    """
    windows = np.asarray(windows, dtype=np.int64)
    lengths = windows[:, 1] - windows[:, 0]
    m = int(lengths.max()) if length is None else int(length)
    if m < lengths.max():
        raise ValueError(f"length {m} is shorter than the longest window ({lengths.max()})")
    thigh_quat, shank_quat = _orientations(session)
    fields = {
        "thigh_gyr": session.thigh_gyr,
        "shank_gyr": session.shank_gyr,
        "thigh_acc": session.thigh_acc,
        "shank_acc": session.shank_acc,
        "thigh_quat": thigh_quat,
        "shank_quat": shank_quat,
    }
    idx = windows[:, :1] + np.minimum(np.arange(m)[None, :], lengths[:, None] - 1)
    out = {k: jnp.asarray(np.asarray(v, dtype=np.float32)[idx]) for k, v in fields.items()}
    valid = jnp.asarray(np.arange(m)[None, :] < lengths[:, None])
    fs = jnp.full((len(windows),), session.fs, dtype=jnp.float32)
    return Signals(valid=valid, fs=fs, **out), lengths
