"""Calibration: the anatomical frames of each segment (Section 2.2, Eqs. 1-4) and the hinge axes' signs.

* Superior axis ``Z``: the direction of the mean specific force in the still period (segments
  vertical), in each sensor frame (:func:`kneejax.frames.superior_axis`).
* Hinge axis ``X = n``: :func:`kneejax.hinge_fit.fit_hinge_axes` on the flexion-only movement.
* Signs: the fit fixes each axis only up to sign. The *relative* sign comes from the shared
  vertical: the two world frames differ by a heading (plus drift), so the vertical components of
  ``R_WT/T n_T`` and ``R_WS/S n_S`` agree during the calibration movement when the signs match and
  are opposite when they do not -- true for any heading offset, 180 deg included. That needs the
  hinge to leave the horizontal: where its RMS elevation stays under :data:`VERTICAL_MIN_DEG` (a
  squat, a landing: a movement in the sagittal plane), the vertical components are the axes' own
  errors and their agreement says nothing. There the wrong relative sign is a turn of the shank's
  frame by half a turn about the vertical, which changes FE from the sum of the two segments'
  inclinations to their difference (:func:`flexion_contrast`): the sign with the larger mean
  flexion is taken, as :mod:`kneejax.movement_calibration` does for a hinge near the horizontal
  (a person's thigh and shank incline in the knee-flexing sense together). The *overall* sign
  makes flexion positive: FE during the calibration movement (which flexes away from the still
  pose) must be positive on average; flipping both axes flips FE and AA and leaves IE.
* Eqs. 1-4: ``Y = Z x X`` (normalised), ``Z = X x Y``; the DCM ``R_A/S`` has rows ``X, Y, Z``.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from . import aot
from .angles import decompose_xzy, knee_rotation
from .corrections import aligned_correction, hinge_axes_in_world
from .frames import anatomical_frame
from .hinge_constraint import rms_rate, undetermined_axes
from .hinge_fit import (  # noqa: F401
    FIT_RESULTS,
    FIT_SAMPLES,
    _fit_inputs,
    _fit_window,
    rate_from_quaternions,
)
from .rotations import matrix_to_quat, quat_rotate
from .session import Session, SessionError
from .uncertainty import PAPER_MODEL, prior_cov

#: below this identifiability the calibration movement does not identify the hinge axes, and below
#: this sign agreement their relative sign is uncertain: :meth:`Calibration.warnings`, and the
#: estimate's result code ``ill_conditioned`` (:class:`kneejax.estimator.RESULTS`)
MIN_IDENTIFIABILITY = 0.02
MIN_SIGN_AGREEMENT = 0.5
#: the hinge axes' RMS elevation (deg) over the calibration movement under which their vertical
#: components are the fitted axes' own errors and do not tell the relative sign; the flexion
#: contrast tells it instead (:func:`flexion_contrast`; docs/calibration.md has the figures)
VERTICAL_MIN_DEG = 2.0


class Calibration(eqx.Module):
    """Everything the estimator needs from the calibration, as a pytree of arrays.

    Attributes:
        a0_thigh, a0_shank: mean specific force in the still period, m/s^2, sensor frames
            (Eq. 11's ``a(0)``; its direction is the superior axis ``Z``).
        n_thigh, n_shank: unit hinge axes in the sensor frames, signs resolved (``X`` of Eqs. 1-4).
        residual_rms: Seel fit residual, rad/s.
        identifiability: conditioning of the fit in [0, 1]; near 0 the movement did not identify
            the axes.
        sign_agreement: the evidence in [0, 1] for the relative sign of the hinge axes: the
            correlation of their vertical components in their world frames after the sign fix, or,
            where the hinge stayed within :data:`VERTICAL_MIN_DEG` of the horizontal, the
            magnitude of :func:`flexion_contrast` (near 1: the relative sign is certain; near 0: it
            could not be observed).
        hinge_aided: 1 where the gravity-aided robust fit was used (the gyro-only fit left a
            residual above :data:`GYRO_ONLY_MAX_RELATIVE_RESIDUAL` of the rate), else 0.
        vertical_rms: RMS mismatch of the hinge axis' vertical component seen from the two
            segments (unitless, about rad); a few hundredths for a sound fit.
        gyro_only_relative_residual: the gyro-only fit's RMS residual over the RMS rate.
        fit_result: the hinge fit's :class:`~kneejax.hinge_fit.FIT_RESULTS` code: ``successful``,
            ``not_converged`` (no start converged within the step limit) or ``nonfinite`` (no start
            gave a finite cost: the axes are not usable).

        axis_cov: (4, 4) covariance of the hinge axes' displacement towards the anatomical
            ``(Y_T, Z_T, Y_S, Z_S)``, rad^2, against anatomical axes (:mod:`kneejax.uncertainty`):
            the movement fit's scatter and model error (:mod:`kneejax.movement_calibration`), or
            the paper's flexion-only fit's (:data:`kneejax.uncertainty.PAPER_MODEL`); zeros: not estimated.
        movement: 1 where the axes come from ordinary movement
            (:func:`kneejax.movement_calibration.calibrate_movement`), 0 for the flexion-only window.
        w0_thigh, w0_shank: mean angular rate in the still period, rad/s, sensor frames: each
            gyroscope's bias at the stand (a still segment turns at well under 1 deg/s, a consumer
            gyroscope reads 1-2 deg/s). The stationary rate conditions (extensions of Eqs. 10-11,
            :mod:`kneejax.criteria`) subtract it; the paper's Eqs. 10-13 read the rates as measured.
            Zeros: not measured.

    A batch from :func:`calibrate_windows_batch` / :func:`calibrate_many` has a leading axis on
    every field; :func:`unstack` splits it into single calibrations.
    """

    a0_thigh: Float[ArrayLike, "3"]
    a0_shank: Float[ArrayLike, "3"]
    n_thigh: Float[ArrayLike, "3"]
    n_shank: Float[ArrayLike, "3"]
    residual_rms: Float[ArrayLike, ""] = eqx.field(default_factory=lambda: jnp.zeros(()))
    identifiability: Float[ArrayLike, ""] = eqx.field(default_factory=lambda: jnp.ones(()))
    sign_agreement: Float[ArrayLike, ""] = eqx.field(default_factory=lambda: jnp.ones(()))
    hinge_aided: Float[ArrayLike, ""] = eqx.field(default_factory=lambda: jnp.zeros(()))
    vertical_rms: Float[ArrayLike, ""] = eqx.field(default_factory=lambda: jnp.zeros(()))
    gyro_only_relative_residual: Float[ArrayLike, ""] = eqx.field(default_factory=lambda: jnp.zeros(()))
    fit_result: FIT_RESULTS = eqx.field(default_factory=lambda: FIT_RESULTS.successful)
    axis_cov: Float[ArrayLike, "4 4"] = eqx.field(default_factory=lambda: jnp.zeros((4, 4)))
    movement: Float[ArrayLike, ""] = eqx.field(default_factory=lambda: jnp.zeros(()))
    w0_thigh: Float[ArrayLike, "3"] = eqx.field(default_factory=lambda: jnp.zeros(3))
    w0_shank: Float[ArrayLike, "3"] = eqx.field(default_factory=lambda: jnp.zeros(3))

    @property
    def q_at_t(self) -> Float[Array, "4"]:
        """``q_AT/T``: thigh sensor -> thigh anatomical coordinates (Eq. 4)."""
        return matrix_to_quat(anatomical_frame(self.a0_thigh, self.n_thigh))

    @property
    def q_as_s(self) -> Float[Array, "4"]:
        """``q_AS/S``: shank sensor -> shank anatomical coordinates (Eq. 3)."""
        return matrix_to_quat(anatomical_frame(self.a0_shank, self.n_shank))

    def warnings(self) -> list[str]:
        """Plain-language problems with this calibration (empty when it looks sound); unbatched only."""
        out = []
        if FIT_RESULTS[self.fit_result]:  # the message; empty for successful (no JAX op on the host)
            out.append(FIT_RESULTS[self.fit_result])
        if float(self.identifiability) < MIN_IDENTIFIABILITY:
            out.append(
                f"hinge-axis fit poorly conditioned (identifiability {float(self.identifiability):.3g}): "
                "the calibration movement does not identify the axes (the thigh must also turn about "
                "axes other than the hinge)"
            )
        if abs(float(self.sign_agreement)) < MIN_SIGN_AGREEMENT:
            out.append(
                f"relative sign of the hinge axes uncertain (evidence {float(self.sign_agreement):.2f}): the hinge "
                "axis stayed nearly horizontal during the calibration movement, and the thigh and shank did not "
                "incline together enough for the flexion to tell"
            )
        return out


def _vertical_components(n_thigh, n_shank, thigh_quat, shank_quat, mask) -> tuple[Float[Array, " N"], Float[Array, " N"], Float[Array, " N"]]:
    """``(z_T, z_S, m)``: the vertical components of ``R_WT/T n_T`` and ``R_WS/S n_S`` per sample
    (unitless: the sines of the axes' elevations) and the sample weights (``mask``, default ones)."""
    m = jnp.ones(jnp.shape(thigh_quat)[0]) if mask is None else mask
    return quat_rotate(thigh_quat, n_thigh)[:, 2], quat_rotate(shank_quat, n_shank)[:, 2], m


def relative_sign(
    n_thigh: Float[ArrayLike, "3"],
    n_shank: Float[ArrayLike, "3"],
    thigh_quat: Float[ArrayLike, "N 4"],
    shank_quat: Float[ArrayLike, "N 4"],
    mask: Float[ArrayLike, " N"] | None = None,
) -> Float[Array, ""]:
    """Correlation of the vertical components of ``R_WT/T n_T`` and ``R_WS/S n_S`` over a movement.

    Both world frames share the vertical, so for the right relative sign the two vertical
    components are equal at every sample (correlation +1) whatever the heading offset; for the
    wrong one they are opposite (-1). Near 0 the axes stayed horizontal and the sign is unobservable;
    so it is where they stay within the axes' own errors of it (:func:`hinge_elevation_rms`).
    """
    z_t, z_s, m = _vertical_components(n_thigh, n_shank, thigh_quat, shank_quat, mask)
    z_t, z_s = z_t * m, z_s * m
    return jnp.sum(z_t * z_s) / jnp.maximum(jnp.sqrt(jnp.sum(z_t * z_t) * jnp.sum(z_s * z_s)), 1e-12)


def hinge_elevation_rms(
    n_thigh: Float[ArrayLike, "3"],
    n_shank: Float[ArrayLike, "3"],
    thigh_quat: Float[ArrayLike, "N 4"],
    shank_quat: Float[ArrayLike, "N 4"],
    mask: Float[ArrayLike, " N"] | None = None,
) -> Float[Array, ""]:
    """RMS over a movement and both segments of the hinge axes' elevation above the horizontal of
    their world frames, rad: how far the hinge left the horizontal (:func:`relative_sign` needs it)."""
    z_t, z_s, m = _vertical_components(n_thigh, n_shank, thigh_quat, shank_quat, mask)
    mean_square = jnp.sum(m * (z_t * z_t + z_s * z_s)) / jnp.maximum(2.0 * jnp.sum(m), 1.0)
    return jnp.arcsin(jnp.sqrt(jnp.clip(mean_square, 0.0, 1.0)))


def mean_flexion(
    calibration: Calibration,
    thigh_quat: Float[ArrayLike, "N 4"],
    shank_quat: Float[ArrayLike, "N 4"],
    mask: Float[ArrayLike, " N"] | None = None,
) -> Float[Array, ""]:
    """Mean FE (rad) over a flexion-only movement with these axes.

    Uses a per-sample correction (the knee is a hinge throughout that movement;
    :func:`~kneejax.corrections.aligned_correction`, well-conditioned at any heading offset) and
    Eq. 9.
    """
    m = jnp.ones(jnp.shape(thigh_quat)[0]) if mask is None else mask
    c = aligned_correction(*hinge_axes_in_world(thigh_quat, shank_quat, calibration.n_thigh, calibration.n_shank))
    fe, _, _ = decompose_xzy(knee_rotation(thigh_quat, shank_quat, calibration.q_at_t, calibration.q_as_s, c))
    return jnp.sum(fe * m) / jnp.maximum(jnp.sum(m), 1.0)


def mean_flexion_sign(
    calibration: Calibration,
    thigh_quat: Float[ArrayLike, "N 4"],
    shank_quat: Float[ArrayLike, "N 4"],
    mask: Float[ArrayLike, " N"] | None = None,
) -> Float[Array, ""]:
    """+1 if the mean FE over a flexion-only movement is >= 0 with these axes, else -1 (:func:`mean_flexion`)."""
    return jnp.where(mean_flexion(calibration, thigh_quat, shank_quat, mask) >= 0, 1.0, -1.0)


def flexion_contrast(
    calibration: Calibration,
    thigh_quat: Float[ArrayLike, "N 4"],
    shank_quat: Float[ArrayLike, "N 4"],
    mask: Float[ArrayLike, " N"] | None = None,
) -> Float[Array, ""]:
    """``(|FE+| - |FE-|) / (|FE+| + |FE-|)`` in [-1, 1]: the mean flexion (:func:`mean_flexion`)
    with these axes (``FE+``) against that with the shank's axis negated (``FE-``).

    For a hinge that stays horizontal the two relative signs differ by half a turn of the shank's
    frame about the vertical, which a heading offset absorbs; what is left is that FE is the sum of
    the segments' inclinations (in the sagittal plane, each in the knee-flexing sense) with the
    right sign and their difference with the wrong one. Positive: these axes' relative sign gives
    the larger flexion, the right one where thigh and shank incline together, as a person's do in a
    squat, a landing or a swing. Where one segment is held (a seated knee extension, a rig) it can
    point the wrong way; such a movement does not identify that segment's axis, which
    :attr:`Calibration.identifiability` flags.
    """
    fe_pos = jnp.abs(mean_flexion(calibration, thigh_quat, shank_quat, mask))
    flipped = eqx.tree_at(lambda c: c.n_shank, calibration, -calibration.n_shank)
    fe_neg = jnp.abs(mean_flexion(flipped, thigh_quat, shank_quat, mask))
    return (fe_pos - fe_neg) / jnp.maximum(fe_pos + fe_neg, 1e-9)


def undetermined(calibration: Calibration, thigh_gyr: Float[ArrayLike, "N 3"], shank_gyr: Float[ArrayLike, "N 3"]) -> bool:
    """Whether a flexion-only movement left the paper calibration's hinge axes undetermined
    (:func:`kneejax.hinge_constraint.undetermined_axes` of its fit): a squat taken for one.

    Args:
        calibration: a paper calibration (:func:`calibrate_windows`).
        thigh_gyr, shank_gyr: the rates of its calibration movement, rad/s, sensor frames.
    """
    rate = rms_rate(jnp.asarray(thigh_gyr, jnp.float32), jnp.asarray(shank_gyr, jnp.float32), float(max(len(thigh_gyr), 1)))
    return bool(undetermined_axes(calibration.residual_rms, calibration.identifiability, rate))


def _calibrate_window(a0_t, a0_s, gyr_t, gyr_s, gyr_t_lp, gyr_s_lp, q_t, q_s, mask, has_q, mode) -> Calibration:
    """The calibration from fixed-length inputs (:func:`kneejax.hinge_fit._fit_inputs`); traceable."""
    fit = _fit_window(gyr_t, gyr_s, gyr_t_lp, gyr_s_lp, q_t, q_s, mask, has_q, mode)
    unsigned = Calibration(a0_thigh=a0_t, a0_shank=a0_s, n_thigh=fit.n_thigh, n_shank=fit.n_shank)
    # the relative sign from the shared vertical where the hinge left the horizontal, else from the flexion
    vertical = hinge_elevation_rms(fit.n_thigh, fit.n_shank, q_t, q_s, mask) >= jnp.radians(VERTICAL_MIN_DEG)
    evidence = jnp.where(vertical, relative_sign(fit.n_thigh, fit.n_shank, q_t, q_s, mask),
                         flexion_contrast(unsigned, q_t, q_s, mask))
    rel = jnp.where(evidence >= 0, 1.0, -1.0)
    cal = Calibration(
        a0_thigh=a0_t,
        a0_shank=a0_s,
        n_thigh=fit.n_thigh,
        n_shank=rel * fit.n_shank,
        residual_rms=fit.residual_rms,
        identifiability=fit.identifiability,
        sign_agreement=jnp.abs(evidence),
        hinge_aided=fit.aided,
        vertical_rms=fit.vertical_rms,
        gyro_only_relative_residual=fit.gyro_only_relative_residual,
        fit_result=fit.result,
        # a flexion-only movement: the hinge fit's own axis error (kneejax.uncertainty.PAPER_MODEL)
        axis_cov=jnp.asarray(prior_cov(PAPER_MODEL), jnp.float32),
    )
    s = mean_flexion_sign(cal, q_t, q_s, mask)
    return eqx.tree_at(lambda c: (c.n_thigh, c.n_shank), cal, (s * cal.n_thigh, s * cal.n_shank))


_calibrate_fixed = aot.persistent_jit(_calibrate_window, "calibrate_window", aot.CLASSIC_EMITTERS, once=aot.RUN_ONCE)
_calibrate_batch = aot.persistent_jit(jax.vmap(_calibrate_window), "calibrate_windows_batch", aot.CLASSIC_EMITTERS)


def _still_mean(x_still) -> np.ndarray:
    """Mean of a still period's samples (float64 sum, float32 result): specific force (m/s^2) or
    angular rate (rad/s)."""
    return np.mean(np.asarray(x_still, np.float64), axis=0).astype(np.float32)


def with_still_rates(calibration: Calibration, thigh_gyr_still, shank_gyr_still) -> Calibration:
    """``calibration`` with its still period's mean angular rates (``w0_thigh``, ``w0_shank``, rad/s,
    sensor frames; ``(N, 3)`` samples each, or ``None``: left as they are). A batch takes one
    ``(N_i, 3)`` array per recording (a sequence) and gets ``(B, 3)`` rates."""
    if thigh_gyr_still is None or shank_gyr_still is None:
        return calibration

    def mean(x):
        return jnp.asarray(np.stack([_still_mean(w) for w in x]) if isinstance(x, (list, tuple)) else _still_mean(x))

    return eqx.tree_at(lambda c: (c.w0_thigh, c.w0_shank), calibration, (mean(thigh_gyr_still), mean(shank_gyr_still)))


def with_own_stand(session: Session, calibration: Calibration) -> Calibration:
    """``calibration`` with ``session``'s own stand's gyroscope biases (``w0_thigh``, ``w0_shank``,
    rad/s: the mean rates over its still window, which every session has): for a calibration
    fitted on another recording (``estimate --calibration``) or on this one's movement
    (:mod:`kneejax.movement_calibration`).

    The stationary rate conditions subtract the bias at the stand (:mod:`kneejax.criteria`), and a
    MEMS gyroscope's bias changes by tenths of a deg/s to deg/s between power-ups, so the bias
    measured in another recording is not this one's. The axes stay the calibration's.
    """
    still = session.window("still")
    return with_still_rates(calibration, session.thigh_gyr[still], session.shank_gyr[still])


def calibrate_windows(
    thigh_acc_still: Float[ArrayLike, "N 3"],
    shank_acc_still: Float[ArrayLike, "N 3"],
    thigh_gyr_cal: Float[ArrayLike, "M 3"],
    shank_gyr_cal: Float[ArrayLike, "M 3"],
    thigh_quat_cal: Float[ArrayLike, "M 4"],
    shank_quat_cal: Float[ArrayLike, "M 4"],
    *,
    fs: float | None = None,
    hinge_method: str = "auto",
    thigh_gyr_still: Float[ArrayLike, "N 3"] | None = None,
    shank_gyr_still: Float[ArrayLike, "N 3"] | None = None,
) -> Calibration:
    """Calibration from the still-period accelerations and the flexion-only movement.

    Superior axes from the still period, hinge axes by :func:`kneejax.hinge_fit.fit_hinge_axes`
    (Seel et al. 2014's gyro fit, or the gravity-aided robust fit where the gyro fit does not
    explain the rates), relative sign from the shared vertical, overall sign from positive flexion
    (see the module docstring). ``fs`` (Hz) sets the aided fit's low-pass; ``None`` infers it from
    the orientations (:func:`kneejax.hinge_fit.rate_from_quaternions`). ``hinge_method``: see
    :func:`kneejax.hinge_fit.fit_hinge_axes`. ``thigh_gyr_still``, ``shank_gyr_still`` (rad/s, the still
    period's rates): their means are the gyroscopes' biases at the stand (``w0_*``; ``None``: zeros).
    The movement is brought to :data:`FIT_SAMPLES` samples, so this compiles once per process
    whatever the window lengths. A poor calibration is said in :meth:`Calibration.warnings`.
    """
    inputs = _fit_inputs(thigh_gyr_cal, shank_gyr_cal, thigh_quat_cal, shank_quat_cal, fs, hinge_method)
    cal = _calibrate_fixed(_still_mean(thigh_acc_still), _still_mean(shank_acc_still), *inputs)
    return with_still_rates(cal, thigh_gyr_still, shank_gyr_still)


def _batch_size(n: int) -> int:
    """``n`` rounded up to a power of two: a cohort of any size compiles a handful of batch shapes."""
    return 1 << max(n - 1, 0).bit_length()


def calibrate_windows_batch(
    thigh_acc_still: Sequence[Float[ArrayLike, "_ 3"]],
    shank_acc_still: Sequence[Float[ArrayLike, "_ 3"]],
    thigh_gyr_cal: Sequence[Float[ArrayLike, "_ 3"]],
    shank_gyr_cal: Sequence[Float[ArrayLike, "_ 3"]],
    thigh_quat_cal: Sequence[Float[ArrayLike, "_ 4"]],
    shank_quat_cal: Sequence[Float[ArrayLike, "_ 4"]],
    fs: float | Sequence[float | None] | None = None,
    hinge_method: str = "auto",
    thigh_gyr_still: Sequence[Float[ArrayLike, "_ 3"]] | None = None,
    shank_gyr_still: Sequence[Float[ArrayLike, "_ 3"]] | None = None,
) -> Calibration:
    """Many recordings' calibrations in one vmapped, jitted call; equal to :func:`calibrate_windows` on each.

    Each argument is a sequence with one array per recording (windows of any lengths, as for
    :func:`calibrate_windows`); ``fs`` is one rate for all or one per recording (Hz, ``None``:
    inferred from the orientations). Every recording's movement is brought to :data:`FIT_SAMPLES`
    samples on the host and the batch is padded (by repeating the first recording) to a power of
    two, so cohorts compile one program per power of two, never one per recording.

    Returns:
        A :class:`Calibration` whose every field has a leading axis of the number of recordings,
        in order (``jax.tree.map(lambda x: x[i], cal)`` or :func:`unstack` for one of them; it can
        also go straight into a vmapped estimate). Each recording's problems are in
        ``unstack(cal)[i].warnings()``.
    """
    n = len(thigh_gyr_cal)
    still_rates = [x for x in (thigh_gyr_still, shank_gyr_still) if x is not None]
    lengths = {len(x) for x in (thigh_acc_still, shank_acc_still, shank_gyr_cal, thigh_quat_cal, shank_quat_cal, *still_rates)}
    if lengths != {n} or n == 0:
        raise ValueError(f"calibrate_windows_batch: every argument needs one array per recording, got lengths {sorted(lengths | {n})}")
    rates = list(fs) if isinstance(fs, Sequence) else [fs] * n
    if len(rates) != n:
        raise ValueError(f"calibrate_windows_batch: fs: {len(rates)} rates for {n} recordings")
    rows = [
        (_still_mean(thigh_acc_still[i]), _still_mean(shank_acc_still[i]))
        + _fit_inputs(thigh_gyr_cal[i], shank_gyr_cal[i], thigh_quat_cal[i], shank_quat_cal[i], rates[i], hinge_method)
        for i in range(n)
    ]
    rows += [rows[0]] * (_batch_size(n) - n)
    stacked = [np.stack(col) for col in zip(*rows)]
    return with_still_rates(jax.tree.map(lambda x: x[:n], _calibrate_batch(*stacked)),
                            None if thigh_gyr_still is None else list(thigh_gyr_still),
                            None if shank_gyr_still is None else list(shank_gyr_still))


def calibrate_many(sessions: Sequence[Session], hinge_method: str = "auto") -> Calibration:
    """The calibrations of many sessions (their ``still`` and ``hinge_cal`` windows) in one call.

    Equal to ``kneejax.calibrate`` on each session, batched as :func:`calibrate_windows_batch`
    (leading axis: the sessions, in order). The sessions need orientations (``thigh_quat``,
    ``shank_quat``); ``kneejax.with_orientation`` computes them where a recording has none.
    """
    for s in sessions:
        for field in ("thigh_quat", "shank_quat"):
            if getattr(s, field) is None:
                raise SessionError(
                    f"{s.source}: field '{field}': missing; calibrate_many needs the orientations "
                    "(kneejax.with_orientation(session) computes them)"
                )
    still = [s.window("still") for s in sessions]
    cal = [s.window("hinge_cal") for s in sessions]
    return calibrate_windows_batch(
        [s.thigh_acc[w] for s, w in zip(sessions, still)],
        [s.shank_acc[w] for s, w in zip(sessions, still)],
        [s.thigh_gyr[w] for s, w in zip(sessions, cal)],
        [s.shank_gyr[w] for s, w in zip(sessions, cal)],
        [s.thigh_quat[w] for s, w in zip(sessions, cal)],
        [s.shank_quat[w] for s, w in zip(sessions, cal)],
        fs=[s.fs for s in sessions],
        hinge_method=hinge_method,
        thigh_gyr_still=[s.thigh_gyr[w] for s, w in zip(sessions, still)],
        shank_gyr_still=[s.shank_gyr[w] for s, w in zip(sessions, still)],
    )


def unstack(calibration: Calibration) -> list[Calibration]:
    """The single calibrations of a batched one (leading axis on every field), in order."""
    n = calibration.n_thigh.shape[0]
    return [jax.tree.map(lambda x, i=i: x[i], calibration) for i in range(n)]


def _rotate(v, axis, angle):
    """Rodrigues: ``v`` turned by ``angle`` about unit ``axis`` (exact norm, smooth at angle 0)."""
    c, s = jnp.cos(angle)[..., None], jnp.sin(angle)[..., None]
    return v * c + jnp.cross(axis, v) * s + axis * jnp.sum(axis * v, axis=-1, keepdims=True) * (1.0 - c)


def adjust_calibration(calibration: Calibration, hinge_offsets, superior_offsets, knee_sign=1.0) -> Calibration:
    """Turn the hinge axes about anatomical Y then Z, and the superior axes about the hinge.

    ``hinge_offsets`` (2, 2) and ``superior_offsets`` (2,) in rad, for (thigh, shank). The frames
    are those of Eqs. 1-4 from the calibration itself, so the same offsets mean the same anatomical
    correction whatever the IMU's mounting. Zero offsets return the axes unchanged.

    ``knee_sign``: +1 for a right knee, -1 for a left one (a scalar, or one per calibration of a
    batch). The offsets are a right knee's; a left knee is its mirror image through the sagittal
    plane (``M = diag(-1, 1, 1)`` in the anatomical frame, whose X points to the body's left on
    either leg), and a rotation mirrored is ``M R(r) M = R(-M r)``: turns about Y and Z change
    sign, turns about X (the superior offsets) do not.
    """
    hinge_offsets = jnp.asarray(hinge_offsets)
    sign = jnp.asarray(knee_sign, hinge_offsets.dtype)
    superior_offsets = jnp.asarray(superior_offsets)
    out = []
    for i, (a0, n) in enumerate(((calibration.a0_thigh, calibration.n_thigh), (calibration.a0_shank, calibration.n_shank))):
        frame = jnp.vectorize(anatomical_frame, signature="(3),(3)->(3,3)")(a0, n)
        x, y, z = frame[..., 0, :], frame[..., 1, :], frame[..., 2, :]
        about_y, about_z = sign * hinge_offsets[i, 0], sign * hinge_offsets[i, 1]
        n1 = _rotate(n, y, about_y)
        n2 = _rotate(n1, _rotate(z, y, about_y), about_z)
        a1 = _rotate(a0, x, superior_offsets[i])
        out += [a1, n2]
    return eqx.tree_at(lambda c: (c.a0_thigh, c.n_thigh, c.a0_shank, c.n_shank), calibration, tuple(out))
