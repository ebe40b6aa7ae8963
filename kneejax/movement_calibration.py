"""Calibration from ordinary movement: hinge axes from a whole recording, with their uncertainty.

The paper calibrates from a flexion-only movement (``hinge_cal``). Recordings of people seldom
have one: a still stand, then walking, squats, stairs, landings or cutting, all with real IE/AA.
This module fits the hinge axes on *all* of such a recording, weighting each sample and each
stretch by how well the knee acts as a hinge there, and reports how well the axes are determined.

The fit (:func:`fit_movement_axes`, one jit-compiled function on fixed shapes)
------------------------------------------------------------------------------
* **Samples.** The recording is brought to :data:`MOVE_SAMPLES` samples (low-passed at
  ``cutoff_hz`` at the original rate first -- thigh IMUs wobble on soft tissue around 10 Hz, which
  is no hinge motion -- then stride-subsampled, or zero-padded with mask 0). Impacts (specific
  force more than ``impact_g`` from 1 g, widened by ``impact_pad_s``: landings, heel strikes of
  running) get weight 0: the skin and strap move there, the IMU does not follow the bone.
* **Residuals** (:mod:`kneejax.hinge_constraint`, shared with the other two hinge fits). Per
  sample ``i``, with ``j_T``, ``j_S`` unit axes in the sensor frames:

  - gyroscope (Seel et al. 2014): ``e_g = |w_T x j_T| - |w_S x j_S|``, rad/s;
  - vertical (the gravity form of Seel 2014's second constraint, as Olsson et al. 2020 write it
    ``a_T . j_T - a_S . j_S``, with the filter's gravity direction ``v`` instead of the raw
    specific force): ``e_v = v_T . j_T - v_S . j_S``, unitless; the hinge is one line in space, so
    its vertical component is the same from both segments whatever the two world frames' heading.

* **Robust weights (IRLS).** Gauss-Newton on the four tangent coordinates of the two axes, each
  iteration re-weighting every sample by the Cauchy weight ``1 / (1 + (e / (c s))^2)`` of each
  residual family (``s``: the family's robust scale, 1.4826 median ``|e|`` over the moving samples;
  ``c`` = :data:`CAUCHY_C`), times a *stretch* weight: the recording is cut into
  :data:`N_BLOCKS` stretches of equal length, and a stretch whose normalised RMS residual
  ``chi_b`` is large (the knee turned in IE/AA there, or the IMU moved on the skin) gets the
  Cauchy weight ``1 / (1 + (chi_b / BLOCK_C)^2)``. So a cutting manoeuvre's twist, a landing's
  wobble and a stretch of rest count little; the hinge-like stretches of walking, squats and
  stairs count fully.
* **Starting points.** The cost has local minima (Seel 2014): 18 starts (the 9 pairs of the two
  segments' principal rate axes, each with both relative signs, which the vertical term tells
  apart), a first robust stage from each, the best kept and refined by the full IRLS.
* **Tilt.** ``tilt="still"`` (default) keeps each hinge perpendicular to its still-stand superior
  axis and fits only its direction in the horizontal plane: IE that turns with flexion tilts a
  functional axis fitted on walking by up to 10-15 deg (docs/calibration.md); ``"fit"`` fits both.
* **Signs.** The relative sign from the spread of the per-sample world alignments within each
  stretch where that is decisive, else from the mean flexion with one alignment per stretch
  (:func:`_stretch_flexion`); the overall sign makes the mean flexion positive (the still stand
  is the most extended pose of walking, squats, stairs and landings).

The uncertainty (:attr:`MovementFit.cov`)
-----------------------------------------
A *cluster-robust sandwich* covariance of the IRLS estimate, with the stretches as clusters:
``Cov = H^-1 (sum_b g_b g_b^T) H^-1 * B / (B - 4)``, ``H = J^T W J``, ``g_b = J_b^T W_b e_b``. It
allows for residuals that are correlated within a stretch (at 100 Hz neighbouring samples are not
independent; the Gauss-Newton covariance ``s^2 H^-1`` is several times too small there) and for a
residual size that changes from stretch to stretch. It does not see a bias that every stretch
shares (a laxity or screw-home coupling that turns the knee the same way whenever it flexes):
that is the population offset of :mod:`tuning`. Coordinates: for each segment the displacement
of the axis towards the anatomical ``Y`` and ``Z`` (Eqs. 1-4), rad, so ``Cov`` is in the same
frame as the tuned offsets. To it is added what no estimate from the movement can see, the axis
terms of :data:`kneejax.uncertainty.MOVEMENT_MODEL` (:func:`kneejax.uncertainty.prior_cov`: the
knee's functional axis against its anatomical one, common to both segments, and each segment's
own), so that ``Cov`` is the uncertainty of the axes against anatomical ones, not only the fit's
scatter; :func:`kneejax.uncertainty.angle_uncertainty` takes it to the angles (docs/calibration.md).

Options (named, measured in docs/calibration.md)
------------------------------------------------
* ``tilt`` (:data:`TILTS`): ``"still"`` or ``"fit"``, above.
* ``vertical_weight`` (default 1): weight of the vertical family relative to the gyroscope's
  (0: gyroscope only, Seel 2014 with robust weights).
* ``axes`` (:data:`AXES`): ``"auto"`` (default), ``"fit"`` or ``"sagittal"``. A knee that turns in IE as it
  flexes (screw-home; every human knee in gait) has no fixed hinge, and the fitted pair absorbs the
  coupling: each axis turns off about its superior axis (docs/calibration.md). ``"sagittal"``
  takes the thigh's hinge as the normal of the plane the thigh swings in (the principal axis of its
  rates with the superior component removed: hip flexion dominates walking, landings, stairs and
  rising), which the knee's coupling does not touch; the shank's fitted axis is the shank's hinge
  in the movement's mean pose, turned from the standing pose's by the movement's mean IE, which
  :func:`kneejax.calibrate` then measures with the stand-anchored correction and turns back
  (:func:`kneejax.api.stand_referenced_shank`). For a rigid hinge it costs the thigh's motion out
  of its swing plane (where ``"fit"`` is exact), so ``"auto"`` uses it only where the fit's
  gyroscope residual is at least :data:`AUTO_RESIDUAL` (2%) of the rates: a knee that is no rigid
  hinge, or IMUs on soft tissue (the residuals of people and of the knee analog:
  docs/calibration.md). Where such a fit does not determine the axes (its identifiability under
  :data:`AUTO_IDENTIFIABILITY`: thigh and shank turn about parallel axes in step, as in a squat,
  and the knee's own IE / AA move the fit along the direction left free) and the shank swings
  (at least :data:`AUTO_SHANK_SWING` of the thigh's rate across its superior axis), ``"auto"``
  takes both hinges from the swing planes, as ``"swing"`` does, with their signs decided on them.
  ``"swing"`` takes the shank's hinge from the plane the shank swings in
  too, in place of the fitted axis turned by the mean IE: each segment's ``X`` then lies across the
  plane of progression, as landmark frames built in a neutral stand do, rather than along the knee's
  functional axis (a candidate for axes that match a lab's; measured in docs/human.md, not the
  default). ``"helical"`` takes both from the finite helical axis of the knee's relative rotation
  since the stand (:func:`_helical_axes`; the principal axis of its rotation vectors, as McGrath
  et al. 2018 take the principal axis of the relative rate): it needs two orientation worlds that
  share their heading, as a 9D vendor's on one magnetic north do, and it turns with the IE / AA
  that come with flexion as a functional axis does (another candidate, measured in
  docs/calibration.md, not the default). ``"stand"`` takes the thigh's from its swing plane, as
  ``"sagittal"`` does, and the shank's as the same line carried through the knee's pose at the
  stand (:func:`_carried`: a knee standing straight has its hinge on one line in both segments),
  so the shank's axis needs no shank movement at all (a sit-to-stand's); it too needs orientations
  in one world. Both are refused where :attr:`MovementFit.helical_spread` shows two worlds; that
  test does not catch every pair of worlds (docs/calibration.md), so they are for recordings known
  to share one.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import aot
from .angles import decompose_xzy, knee_rotation
from .calibration import MIN_SIGN_AGREEMENT, VERTICAL_MIN_DEG, Calibration, _still_mean, with_own_stand
from .corrections import aligned_correction, hinge_axes_in_world
from .hinge_constraint import (
    axis_pairs,
    cauchy_weight,
    lowpass,
    moved,
    principal_axes,
    seel_residual,
    tangent_basis,
    vertical_residual,
)
from .rotations import normalize, quat_conj, quat_mul, quat_rotate, quat_to_rotvec
from .uncertainty import MOVEMENT_MODEL, AngleUncertainty, angle_uncertainty, prior_cov  # noqa: F401 (the summary's names)
from .units import G

#: fixed length of the fit's inputs: a recording is low-passed, then stride-subsampled to this
#: (or zero-padded), so the fit compiles once per process whatever the recording's length
MOVE_SAMPLES = 8192
#: the recording is cut into this many stretches of equal length (the clusters of the covariance
#: and the units of the stretch weights); 40 stretches of 1.5 s for a 1-minute recording
N_BLOCKS = 64
#: Cauchy constant (in robust scales) of the sample weights: 2.385 gives 95% efficiency under
#: Gaussian residuals
CAUCHY_C = 2.385
#: Cauchy constant of the stretch weights, in units of the normalised RMS residual of a stretch
#: (1 for a stretch like the median sample)
BLOCK_C = 2.0
#: low-pass of the rates, Hz (walking's 0.5-3.5 Hz pass; soft-tissue wobble at ~10 Hz does not)
CUTOFF_HZ = 5.0
#: impact rejection: specific force this far from 1 g (in g), and the margin around it, s
IMPACT_G = 1.5
IMPACT_PAD_S = 0.15
#: samples where both segments turn slower than this (rad/s) carry no hinge information
MIN_RATE = 0.2
#: relative difference of the two relative signs' alignment spreads above which the spread decides
#: the sign on its own (:func:`_signed`)
SPREAD_DECISIVE = 0.9
#: RMS (deg) of each hinge's elevation over the moving samples, less what its segment's own swing
#: explains (:func:`_sway`), at and above which the two hinges' vertical components can confirm
#: the spread's sign (:func:`_signed`); the paper calibration's bound
#: (:data:`~kneejax.calibration.VERTICAL_MIN_DEG`)
TILT_CONFIRMS_DEG = VERTICAL_MIN_DEG
#: flexion (deg) below which a knee angle is hyperextension no knee reaches, and the share of the
#: moving samples at which a relative sign that reaches it is ruled out (:func:`_signed`): with
#: the wrong sign a person's gait swings 40-50 deg past straight (a quarter to a third of the
#: moving samples), the right sign's stays above -10 deg (docs/calibration.md)
HYPEREXTENSION_DEG = 10.0
HYPEREXTENSION_SHARE = 0.1
#: the size (deg) of a fitted axis's error that :func:`_sway` takes out of the hinge's elevation
#: at the cost of half its variance (a ridge; the movement's axes are 2-16 deg from a lab's,
#: docs/human.md)
SWAY_AXIS_PRIOR_DEG = 15.0
_STAGE1_STEPS = 25
_IRLS_STEPS = 25


class MovementFit(eqx.Module):
    """Hinge axes from ordinary movement, with their uncertainty (sensor frames; signs resolved).

    Attributes:
        n_thigh, n_shank: unit hinge axes (``X`` of Eqs. 1-4), flexion positive.
        cov: (4, 4) covariance of the axes' displacement towards the anatomical ``(Y_T, Z_T,
            Y_S, Z_S)``, rad^2: the cluster-robust sandwich over the stretches plus the axis terms
            of :data:`kneejax.uncertainty.MOVEMENT_MODEL` (module docstring).
        residual_rms: weighted RMS gyroscope residual, rad/s.
        sign_agreement: (2,) the evidence for the relative sign: the correlation of the two axes'
            vertical components in their world frames, and the relative difference of the two
            relative signs' alignment spreads (positive where the axes as fitted have the smaller;
            :func:`_signed`), both in [-1, 1] and before the choice.
        hinge_share: weighted share of the moving samples (sample x stretch weights, in [0, 1]).
        n_effective: effective number of independent stretches (``(sum w_b)^2 / sum w_b^2``).
        sagittal: 1 where the thigh's axis is the sagittal one (``axes``, :data:`AXES`) and the
            shank's fitted, 2 where both segments' are (``"swing"``, or ``"auto"`` on a fit that does
            not determine the axes), 3 where the thigh's is and the shank's is carried from it
            through the stand (``"stand"``), else 0.
        identifiability: smallest / largest singular value of the weighted residuals' Jacobian
            over the fitted axis coordinates, in [0, 1] (the measure of
            :attr:`kneejax.hinge_fit.HingeFit.identifiability`): near 0 the movement leaves an axis
            direction undetermined (a sit-to-stand's shank, say).
        helical_spread: how far the knee's rotation since the stand is from one axis, RMS off its
            principal line over RMS along it (:func:`_helical_axes`; whatever ``axes``):
            over :data:`HELICAL_MAX_SPREAD` the two orientation worlds do not share a heading, and
            :func:`calibrate_movement` refuses ``axes="helical"`` and ``"stand"``.
    """

    n_thigh: Float[Array, "3"]
    n_shank: Float[Array, "3"]
    cov: Float[Array, "4 4"]
    residual_rms: Float[Array, ""]
    sign_agreement: Float[Array, "2"]
    hinge_share: Float[Array, ""]
    n_effective: Float[Array, ""]
    sagittal: Float[Array, ""]
    identifiability: Float[Array, ""]
    helical_spread: Float[Array, ""]

    @property
    def sigma_deg(self) -> Float[Array, "2"]:
        """RMS angular error of each axis (thigh, shank), deg: ``sqrt(var_Y + var_Z)``."""
        d = jnp.diagonal(self.cov)
        return jnp.degrees(jnp.sqrt(jnp.stack([d[0] + d[1], d[2] + d[3]])))


# --------------------------------------------------------------------------- residuals
def _residuals(j_t: Float[Array, "3"], j_s: Float[Array, "3"], data: dict) -> tuple[Float[Array, " M"], Float[Array, " M"]]:
    """Gyroscope (rad/s) and vertical (unitless) residuals at every sample
    (:func:`~kneejax.hinge_constraint.seel_residual`, :func:`~kneejax.hinge_constraint.vertical_residual`)."""
    e_g = seel_residual(data["gyr_t"], data["gyr_s"], j_t, j_s)
    e_v = vertical_residual(data["v_t"], data["v_s"], j_t, j_s)
    return e_g, e_v


def _robust_scale(e, mask):
    """1.4826 x the median of ``|e|`` over the samples with ``mask > 0`` (sorted, masked to +inf)."""
    a = jnp.sort(jnp.where(mask > 0, jnp.abs(e), jnp.inf))
    k = jnp.maximum(jnp.sum(mask > 0), 1)
    return jnp.maximum(1.4826 * a[(k - 1) // 2], 1e-6)


def _block_sum(x, block, n_blocks):
    return jax.ops.segment_sum(x, block, num_segments=n_blocks)


def _weights(e_g, e_v, data, vertical_weight, with_blocks):
    """Per-sample IRLS weights of both families (sample Cauchy x stretch Cauchy) and the scales."""
    mask, move = data["mask"], data["move"]
    s_g = _robust_scale(e_g, move)
    s_v = _robust_scale(e_v, mask)
    u_g, u_v = e_g / s_g, e_v / s_v
    w_g = mask * move * cauchy_weight(u_g / CAUCHY_C)
    w_v = mask * cauchy_weight(u_v / CAUCHY_C) * vertical_weight
    # stretch weights: RMS normalised residual of the moving samples of each stretch
    num = _block_sum(move * mask * (u_g * u_g), data["block"], N_BLOCKS)
    den = _block_sum(move * mask, data["block"], N_BLOCKS)
    chi = jnp.sqrt(num / jnp.maximum(den, 1.0))
    wb = jnp.where(den > 0, cauchy_weight(chi / BLOCK_C), 0.0)
    wb = jnp.where(with_blocks, wb, jnp.where(den > 0, 1.0, 0.0))
    return w_g * wb[data["block"]], w_v * wb[data["block"]], s_g, s_v, wb


def _jacobians(j_t, j_s, basis, data):
    """Residuals and their Jacobians in the 4 tangent coordinates: (M,), (M, 4) for each family."""

    def local(d):
        return _residuals(moved(j_t, basis[:2], d[:2]), moved(j_s, basis[2:], d[2:]), data)

    zero = jnp.zeros(4, data["gyr_t"].dtype)
    e_g, e_v = local(zero)
    jac = jax.jacfwd(local)(zero)
    return e_g, e_v, jac[0], jac[1]


def _basis(j_t, j_s, data):
    """The anatomical ``(Y_T, Z_T, Y_S, Z_S)`` of Eqs. 1-4 at the axes: the tangent coordinates of the fit."""
    y_t, z_t = tangent_basis(j_t, data["up_t"])
    y_s, z_s = tangent_basis(j_s, data["up_s"])
    return (y_t, z_t, y_s, z_s)


class _NormalEquations(NamedTuple):
    """The weighted least-squares problem linearised at ``x = (j_T, j_S)``: both residual families in
    units of their robust scales, the coordinates that are not fitted (``data["free"]``) zeroed."""

    basis: tuple[Float[Array, "3"], ...]  # (Y_T, Z_T, Y_S, Z_S) of :func:`_basis`
    a_g: Float[Array, "M 4"]  # gyroscope Jacobian, per scale, per rad of tangent coordinate
    a_v: Float[Array, "M 4"]  # vertical Jacobian, the same
    e_g: Float[Array, " M"]  # gyroscope residuals per scale
    e_v: Float[Array, " M"]  # vertical residuals per scale
    w_g: Float[Array, " M"]  # IRLS weights (sample x stretch), gyroscope
    w_v: Float[Array, " M"]  # the same, vertical (times ``vertical_weight``)
    s_g: Float[Array, ""]  # the gyroscope family's robust scale, rad/s
    wb: Float[Array, " B"]  # stretch weights
    h: Float[Array, "4 4"]  # J^T W J
    g: Float[Array, "4"]  # J^T W e


def _normal_equations(
    x: tuple[Float[Array, "3"], Float[Array, "3"]],
    data: dict,
    vertical_weight: Float[Array, ""],
    with_blocks: bool,
) -> _NormalEquations:
    """:class:`_NormalEquations` at unit axes ``x = (j_T, j_S)`` (sensor frames) for the inputs ``data``
    (:func:`movement_inputs`), the vertical family weighted by ``vertical_weight`` (unitless), the
    stretch weights of :func:`_weights` on or off: what a step (:func:`_gn_step`) and the
    covariance (:func:`_sandwich`) both need."""
    j_t, j_s = x
    basis = _basis(j_t, j_s, data)
    e_g, e_v, a_g, a_v = _jacobians(j_t, j_s, basis, data)
    free = data["free"]  # (4,) 1 for the coordinates fitted (Z ones are 0 with the still-stand tilt)
    a_g, a_v = a_g * free, a_v * free
    w_g, w_v, s_g, s_v, wb = _weights(e_g, e_v, data, vertical_weight, with_blocks)
    a_g, a_v, e_g, e_v = a_g / s_g, a_v / s_v, e_g / s_g, e_v / s_v
    h = (a_g * w_g[:, None]).T @ a_g + (a_v * w_v[:, None]).T @ a_v
    g = a_g.T @ (w_g * e_g) + a_v.T @ (w_v * e_v)
    return _NormalEquations(basis, a_g, a_v, e_g, e_v, w_g, w_v, s_g, wb, h, g)


def _gn_step(x, data, vertical_weight, with_blocks, damping=1e-3):
    """One IRLS Gauss-Newton step (Levenberg damping relative to the diagonal) from ``x = (j_T, j_S)``."""
    ne = _normal_equations(x, data, vertical_weight, with_blocks)
    h = ne.h + damping * jnp.diag(jnp.diagonal(ne.h)) + jnp.diag(1e-9 + (1.0 - data["free"]))
    d = -jnp.linalg.solve(h, ne.g)
    d = d * jnp.minimum(1.0, 0.3 / jnp.maximum(jnp.linalg.norm(d), 1e-12))  # at most ~17 deg a step
    return moved(x[0], ne.basis[:2], d[:2]), moved(x[1], ne.basis[2:], d[2:])


def _cost(x, data, vertical_weight):
    """Robust cost with fixed scales (the same for every start): sum of Cauchy rho of both families."""
    e_g, e_v = _residuals(*x, data)
    u_g = e_g / (data["scale_g"] * CAUCHY_C)
    u_v = e_v / (data["scale_v"] * CAUCHY_C)
    return jnp.sum(data["mask"] * data["move"] * jnp.log1p(u_g * u_g)) + vertical_weight * jnp.sum(data["mask"] * jnp.log1p(u_v * u_v))


def _swing_normal(j, gyr, up, w):
    """A segment's hinge as the normal of the plane it swings in (``axes="sagittal"`` for the thigh,
    ``"swing"`` for both; module docstring): the principal axis of its rates ``gyr`` (rad/s, sensor
    frame) with their component along the superior axis ``up`` removed (weights ``w``), signed as
    ``j`` (the fitted axis, whose sign is resolved)."""
    g = gyr - (gyr @ up)[:, None] * up
    n = normalize(principal_axes(g, w)[-1])
    return jnp.where(n @ j < 0, -n, n)


def _swing_rate(gyr, up, w):
    """RMS rate (rad/s) of a segment across its superior axis ``up`` (the rates its swing plane is
    found from), over the samples weighted ``w``."""
    g = gyr - (gyr @ up)[:, None] * up
    return jnp.sqrt(jnp.sum(w * jnp.sum(g * g, axis=1)) / jnp.maximum(jnp.sum(w), 1.0))


def _helical_axes(data: dict, w: Float[Array, " M"]) -> tuple[Float[Array, "3"], Float[Array, "3"], Float[Array, ""]]:
    """Both hinges from the finite helical axis of the knee's rotation since the stand
    (``axes="helical"``; module docstring), unsigned, and how far that rotation is from one axis.

    ``D(t) = q_TS(t) ⊗ q_TS(stand)*``, ``q_TS = q_T* ⊗ q_S`` (shank sensor -> thigh sensor, both
    orientations in one world): the shank's rotation since the stand in the thigh's sensor frame.
    The thigh's hinge is the principal axis of ``D``'s rotation vectors ``r`` over the samples
    weighted ``w``; the shank's is the same line in the shank's frame at the stand. With the
    still-stand tilt (``data["free"]``) each is made perpendicular to its superior axis, as the
    fit's are. The spread (:attr:`MovementFit.helical_spread`) is the RMS of ``r`` off that line
    over its RMS along it, ``sqrt((l_1 + l_2) / l_3)`` of ``sum w r r^T``'s eigenvalues: a few
    hundredths for a knee whose two worlds share a heading (the IE / AA that come with flexion),
    up to tenths where they do not (``D`` then holds their heading offset, turned as the thigh's
    vertical turns: a thigh that stays near upright hides it).
    """
    q0 = data["q_stand"]
    rv = quat_to_rotvec(quat_mul(quat_mul(quat_conj(data["q_t"]), data["q_s"]), quat_conj(q0)[None]))
    ev, vec = jnp.linalg.eigh((rv * w[:, None]).T @ rv)
    j_t = normalize(vec[:, -1])
    j_s = quat_rotate(quat_conj(q0), j_t)
    flat = data["free"][1] == 0
    j_t = jnp.where(flat, _across(j_t, data["up_t"]), j_t)
    j_s = jnp.where(flat, _across(j_s, data["up_s"]), j_s)
    return j_t, j_s, jnp.sqrt(jnp.maximum(ev[0] + ev[1], 0.0) / jnp.maximum(ev[2], 1e-30))


def _carried(j_t: Float[Array, "3"], data: dict) -> Float[Array, "3"]:
    """The thigh's hinge ``j_t`` (thigh sensor frame) as the same line in the shank's sensor frame at
    the stand, ``q_TS(stand)* j_t q_TS(stand)``, made perpendicular to the shank's superior axis:
    the knee stands straight, so its hinge is one line in both segments there. Needs the two
    orientations in one world (:attr:`MovementFit.helical_spread`)."""
    return _across(quat_rotate(quat_conj(data["q_stand"]), j_t), data["up_s"])


def _across(v: Float[Array, "... 3"], up: Float[Array, "3"]) -> Float[Array, "... 3"]:
    """Unit ``v`` made perpendicular to the superior axis ``up`` (each row of ``v``): a hinge in the
    still pose's horizontal plane (``tilt="still"``)."""
    return normalize(v - (v @ up)[..., None] * up)


def _identifiability(h: Float[Array, "4 4"], free: Float[Array, "4"]) -> Float[Array, ""]:
    """``sqrt(lambda_min / lambda_max)`` of ``h = J^T W J`` over the free coordinates. The fixed
    ones' rows and columns of ``h`` are zero (:func:`_normal_equations`), so their eigenvalues are
    the ``4 - k`` smallest; the free ones' are the top ``k`` (no large offset: float32 would lose
    the small eigenvalues under it)."""
    ev = jnp.linalg.eigvalsh(h)
    k = jnp.sum(free).astype(jnp.int32)
    return jnp.sqrt(jnp.maximum(ev[4 - k], 0.0) / jnp.maximum(ev[3], 1e-30))


def _sandwich(x, data, vertical_weight):
    """Cluster-robust covariance of the tangent coordinates (see the module docstring), rad^2."""
    ne = _normal_equations(x, data, vertical_weight, True)
    free, wb, w_g = data["free"], ne.wb, ne.w_g
    per = ne.a_g * (w_g * ne.e_g)[:, None] + ne.a_v * (ne.w_v * ne.e_v)[:, None]  # (M, 4) score contributions
    gb = _block_sum(per, data["block"], N_BLOCKS)  # (B, 4)
    meat = gb.T @ gb
    n_b = jnp.sum(wb > 0)
    hinv = jnp.linalg.inv(ne.h + jnp.diag(1e-9 + (1.0 - free))) * free[:, None] * free[None, :]
    k = jnp.sum(free)
    cov = hinv @ meat @ hinv * n_b / jnp.maximum(n_b - k, 1.0)
    # what the movement cannot separate from the knee's own IE / AA (the axis terms of the model;
    # with tilt="still" the only figure for the unfitted tilts)
    cov = cov + jnp.asarray(prior_cov(MOVEMENT_MODEL), cov.dtype)
    n_eff = jnp.square(jnp.sum(wb)) / jnp.maximum(jnp.sum(wb * wb), 1e-12)
    res = jnp.sqrt(jnp.sum(w_g * jnp.square(ne.e_g * ne.s_g)) / jnp.maximum(jnp.sum(w_g), 1e-12))
    share = jnp.sum(w_g) / jnp.maximum(jnp.sum(data["mask"] * data["move"]), 1.0)
    return 0.5 * (cov + cov.T), res, share, n_eff, _identifiability(ne.h, free)


def _signed(j_t, j_s, data):
    """The axes with their signs resolved, and the sign evidence (:attr:`MovementFit.sign_agreement`).

    Of the two relative signs the one whose knee angles are consistent with one world alignment per
    stretch, then the overall sign that makes the mean flexion positive. Both world frames share
    the vertical, so the wrong relative sign needs a different alignment wherever the hinge leaves
    the horizontal (a larger spread of the per-sample alignments within the stretches), and it
    makes the two hinges' vertical components opposite. The spread decides where it is decisive on
    its own (:data:`SPREAD_DECISIVE`), or where both hinges' elevations vary by
    :data:`TILT_CONFIRMS_DEG` or more beyond their segments' own swing (:func:`_sway`) and their
    correlation (at least
    :data:`~kneejax.calibration.MIN_SIGN_AGREEMENT`) points the same way. Else (a hinge that stays
    near the horizontal, where both are the fitted axes' own errors and the knee's IE / AA) the
    larger mean flexion decides: with the wrong sign FE is the difference of the segments'
    inclinations instead of their sum, which is smaller where they incline together (a person's
    squat, landing or swing; :func:`~kneejax.calibration.flexion_contrast`). Whatever decided, a
    sign whose knee goes :data:`HYPEREXTENSION_DEG` past straight on
    :data:`HYPEREXTENSION_SHARE` of the moving samples or more, where the other's does not, is
    the other one (:func:`_relative_sign`).
    """
    mask = data["mask"]
    z_t, z_s = data["v_t"] @ j_t, data["v_s"] @ j_s
    agree = jnp.sum(mask * z_t * z_s) / jnp.maximum(jnp.sqrt(jnp.sum(mask * z_t**2) * jnp.sum(mask * z_s**2)), 1e-12)
    tilt_corr, rms_t, rms_s = _sway_evidence(j_t, j_s, data)
    tilt_rms = jnp.minimum(rms_t, rms_s)
    pos, neg = _stretch_flexion(j_t, j_s, data), _stretch_flexion(j_t, -j_s, data)
    rel = _relative_sign(pos, neg, tilt_corr, tilt_rms)
    flex = jnp.where(rel > 0, pos[0], neg[0])
    s = jnp.where(flex >= 0, 1.0, -1.0)
    evidence = jnp.stack([agree, (neg[1] - pos[1]) / jnp.maximum(neg[1] + pos[1], 1e-12)])
    return s * j_t, s * rel * j_s, evidence


def _relative_sign(pos, neg, tilt_corr, tilt_rms) -> Float[Array, ""]:
    """The rule of :func:`_signed`: +1 for the axes' relative sign as given, -1 for the other.

    Args:
        pos, neg: :func:`_stretch_flexion` of each relative sign, ``(mean FE, spread,
            hyperextended share)``.
        tilt_corr, tilt_rms: the correlation of the two hinges' elevations beyond their segments'
            own swing, and the smaller RMS of the two, rad (:func:`_sway_evidence`).
    """
    (fe_pos, sp_pos, hx_pos), (fe_neg, sp_neg, hx_neg) = pos, neg
    by_spread_sign = jnp.where(sp_pos <= sp_neg, 1.0, -1.0)
    confirmed = (tilt_rms >= jnp.radians(TILT_CONFIRMS_DEG)) & (jnp.abs(tilt_corr) >= MIN_SIGN_AGREEMENT) & (
        jnp.sign(tilt_corr) == by_spread_sign)
    by_spread = (jnp.abs(sp_neg - sp_pos) > SPREAD_DECISIVE * (sp_neg + sp_pos)) | confirmed
    rel = jnp.where(by_spread, by_spread_sign, jnp.where(jnp.abs(fe_pos) >= jnp.abs(fe_neg), 1.0, -1.0))
    # a knee does not hyperextend: where one sign's angles do and the other's do not, that rules
    # the evidence above out (both wrong at once would flip a person's gait past straight)
    bad_pos, bad_neg = hx_pos >= HYPEREXTENSION_SHARE, hx_neg >= HYPEREXTENSION_SHARE
    return jnp.where(bad_pos & ~bad_neg, -1.0, jnp.where(bad_neg & ~bad_pos, 1.0, rel))


def _sway(v: Float[Array, "M 3"], j: Float[Array, "3"], up: Float[Array, "3"], w: Float[Array, " M"]) -> Float[Array, " M"]:
    """The hinge's elevation ``z = v . j`` (``v``: the world's vertical in the sensor frame per
    sample, ``j``: the axis, ``up``: the segment's still superior axis, sensor frame) less its
    weighted ridge fit on ``(1, v . a, v . up)``, ``a = up x j`` normalised.

    An error ``d`` of the axis adds ``d . v`` to ``z``; ``d`` is perpendicular to ``j``, so that
    term lies in the fit's span and a segment that only swings about its hinge leaves (nearly)
    nothing. With the axes' errors common to both segments and the segments inclining in opposite
    senses (a person's), that term alone makes the right sign's elevations anti-correlated. The
    ridge keeps ``d`` to the order of :data:`SWAY_AXIS_PRIOR_DEG`. What is left is the hinge
    leaving the horizontal other than by the segment's own swing (a sway of the leg).
    """
    u = normalize(up)
    sw = jnp.maximum(jnp.sum(w), 1.0)
    centred = lambda y: y - jnp.sum(w[:, None] * y, axis=0) / sw  # noqa: E731
    x, zc = centred(jnp.stack([v @ normalize(jnp.cross(u, j)), v @ u], axis=-1)), centred((v @ j)[:, None])[:, 0]
    xtw = x.T * w
    # ridge: minimises the share of z's variance left plus |beta / SWAY_AXIS_PRIOR_DEG|^2 (beta: the
    # axis error's components, rad). Without it a sway with hardly any swing would be taken for a
    # huge axis error: the vertical's component along a is then the sway times the error's sine,
    # collinear with z
    ridge = jnp.sum(w * zc * zc) / jnp.square(jnp.radians(SWAY_AXIS_PRIOR_DEG)) + 1e-12
    beta = jnp.linalg.solve(xtw @ x + ridge * jnp.eye(2, dtype=zc.dtype), xtw @ zc)
    return zc - x @ beta


def _sway_evidence(j_t, j_s, data) -> tuple[Float[Array, ""], Float[Array, ""], Float[Array, ""]]:
    """``(r, rms_T, rms_S)`` of :func:`_tilt_variation` on the two hinges' elevations beyond their
    segments' own swing (:func:`_sway`), over the moving samples of :func:`movement_inputs`'
    ``data``; ``j_t``, ``j_s``: the axes, sensor frames."""
    w = data["mask"] * data["move"]
    return _tilt_variation(_sway(data["v_t"], j_t, data["up_t"], w), _sway(data["v_s"], j_s, data["up_s"], w), w)


def _tilt_variation(z_t: Float[Array, " M"], z_s: Float[Array, " M"], w: Float[Array, " M"]) -> tuple[Float[Array, ""], Float[Array, ""], Float[Array, ""]]:
    """``(r, rms_T, rms_S)``: the weighted correlation of the two hinges' vertical components about
    their means (``z_T``, ``z_S``: the sines of their elevations in their world frames), and each
    one's RMS about its mean as an angle, rad. Taken about the means, so a constant tilt (an axis
    error, the stand's) neither confirms nor contradicts."""
    sw = jnp.maximum(jnp.sum(w), 1.0)
    dt, ds = z_t - jnp.sum(w * z_t) / sw, z_s - jnp.sum(w * z_s) / sw
    var_t, var_s = jnp.sum(w * dt * dt) / sw, jnp.sum(w * ds * ds) / sw
    r = jnp.sum(w * dt * ds) / sw / jnp.maximum(jnp.sqrt(var_t * var_s), 1e-12)
    angle = lambda var: jnp.arcsin(jnp.sqrt(jnp.clip(var, 0.0, 1.0)))  # noqa: E731
    return r, angle(var_t), angle(var_s)


def _fit(data, vertical_weight) -> MovementFit:
    """The whole fit on fixed-shape inputs (:func:`movement_inputs`); jitted as :data:`_fit_fixed`, compiled once per process."""
    mask, move = data["mask"], data["move"]
    wm = mask * move
    starts_t, starts_s = axis_pairs(principal_axes(data["gyr_t"], wm), principal_axes(data["gyr_s"], wm))
    starts_t = jnp.concatenate([starts_t, starts_t])
    # with the still-stand tilt, the starts lie in each segment's still-pose horizontal plane
    flat = data["free"][1] == 0
    starts_t = jnp.where(flat, _across(starts_t, data["up_t"]), starts_t)
    starts_s = jnp.concatenate([starts_s, -starts_s])  # both relative signs (the vertical term tells)
    starts_s = jnp.where(flat, _across(starts_s, data["up_s"]), starts_s)

    # fixed scales for comparing the starts: of the gyro residual at the rate scale, vertical 0.05
    rate = jnp.sqrt(jnp.sum(wm[:, None] * (data["gyr_t"] ** 2 + data["gyr_s"] ** 2)) / jnp.maximum(2 * jnp.sum(wm), 1.0))
    data = dict(data, scale_g=0.1 * jnp.maximum(rate, 1e-3), scale_v=jnp.asarray(0.05, rate.dtype))

    def stage1(jt, js):
        x = (normalize(jt), normalize(js))
        x = jax.lax.fori_loop(0, _STAGE1_STEPS, lambda _, x: _gn_step(x, data, vertical_weight, False), x)
        return x, _cost(x, data, vertical_weight)

    xs, costs = jax.vmap(stage1)(starts_t, starts_s)
    best = jnp.argmin(jnp.where(jnp.isfinite(costs), costs, jnp.inf))
    x = (xs[0][best], xs[1][best])
    x = jax.lax.fori_loop(0, _IRLS_STEPS, lambda _, x: _gn_step(x, data, vertical_weight, True), x)
    j_t, j_s, evidence = _signed(*x, data)
    cov, res, share, n_eff, ident = _sandwich((j_t, j_s), data, vertical_weight)
    # axes="auto": sagittal where the fit leaves a knee that is no rigid hinge; both segments' swing
    # planes where the fit does not determine the axes and the shank swings (module docstring)
    person = (data["axes"] == 2.0) & (res >= AUTO_RESIDUAL * rate)
    undetermined = person & (ident < AUTO_IDENTIFIABILITY) & (
        _swing_rate(data["gyr_s"], data["up_s"], wm) >= AUTO_SHANK_SWING * _swing_rate(data["gyr_t"], data["up_t"], wm))
    swing = (data["axes"] == 3.0) | undetermined
    carried = data["axes"] == 5.0
    sag = (data["axes"] == 1.0) | swing | person | carried
    j_t = jnp.where(sag, _swing_normal(j_t, data["gyr_t"], data["up_t"], wm), j_t)
    j_s = jnp.where(swing, _swing_normal(j_s, data["gyr_s"], data["up_s"], wm), j_s)
    # axes taken from the swing planes: their signs are decided on them, not inherited from the
    # fitted axes (whose errors tilt them as the segments swing, which the vertical would read)
    re_t, re_s, re_evidence = _signed(j_t, j_s, data)
    j_t, j_s = jnp.where(sag, re_t, j_t), jnp.where(sag, re_s, j_s)
    evidence = jnp.where(sag, re_evidence, evidence)
    # the thigh's hinge carried to the shank: one line by construction, so only the overall sign is
    # decided (flexion positive), not the relative one
    car_s = _carried(j_t, data)
    car_sign = jnp.where(_stretch_flexion(j_t, car_s, data)[0] >= 0, 1.0, -1.0)
    j_t, j_s = jnp.where(carried, car_sign * j_t, j_t), jnp.where(carried, car_sign * car_s, j_s)
    # the fit's scatter along a direction it did not determine says nothing of axes taken elsewhere
    cov = jnp.where((swing | carried) & (ident < AUTO_IDENTIFIABILITY), jnp.asarray(prior_cov(MOVEMENT_MODEL), cov.dtype), cov)
    helical = data["axes"] == 4.0
    hel_t, hel_s, spread = _helical_axes(data, wm)
    hel_t, hel_s, hel_evidence = _signed(hel_t, hel_s, data)
    j_t, j_s = jnp.where(helical, hel_t, j_t), jnp.where(helical, hel_s, j_s)
    evidence = jnp.where(helical, hel_evidence, evidence)
    code = sag.astype(res.dtype) + swing.astype(res.dtype) + 2.0 * carried.astype(res.dtype)
    return MovementFit(n_thigh=j_t, n_shank=j_s, cov=cov, residual_rms=res, sign_agreement=evidence,
                       hinge_share=share, n_effective=n_eff, sagittal=code,
                       identifiability=ident, helical_spread=spread)


_fit_fixed = aot.persistent(jax.jit(_fit), "movement_fit")


def _stretch_flexion(j_t, j_s, data):
    """``(mean FE, spread, hyperextended)`` over the moving samples, with one world alignment per
    stretch: the mean flexion (rad), the alignments' spread within the stretches (mean of ``1 -
    cos^2`` of each sample's alignment against its stretch's), and the share of the samples whose
    FE, signed so that the mean is positive, is :data:`HYPEREXTENSION_DEG` or more past straight.

    The per-sample alignment of the hinge axes (:func:`~kneejax.corrections.aligned_correction`)
    is averaged over each stretch (sign-aligned to the stretch's middle sample), and Eq. 9 with
    that correction gives FE. With the right relative sign of the axes the knee flexes away from
    the still pose on one side throughout (|mean FE| about the mean flexion of the movement);
    with the wrong one the alignment turns by half a turn whenever the hinge leaves the horizontal
    and the mean FE nearly cancels, and a person's gait swings 40-50 deg past straight.
    """
    q_t, q_s, block = data["q_t"], data["q_s"], data["block"]
    c = aligned_correction(*hinge_axes_in_world(q_t, q_s, j_t, j_s))
    mid = data["block_mid"]
    ref = c[mid][block]
    c = c * jnp.where(jnp.sum(c * ref, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    w = data["mask"][:, None]
    cb = normalize(jax.ops.segment_sum(c * w, block, num_segments=N_BLOCKS) + 1e-9 * c[mid])
    cal = Calibration(a0_thigh=data["up_t"], a0_shank=data["up_s"], n_thigh=j_t, n_shank=j_s)
    fe, _, _ = decompose_xzy(knee_rotation(q_t, q_s, cal.q_at_t, cal.q_as_s, cb[block]))
    wm = data["mask"] * data["move"]
    n = jnp.maximum(jnp.sum(wm), 1.0)
    spread = jnp.sum(wm * (1.0 - jnp.square(jnp.sum(c * cb[block], axis=-1)))) / n
    mean = jnp.sum(wm * fe) / n
    past = jnp.where(mean >= 0, fe, -fe) < -jnp.radians(HYPEREXTENSION_DEG)
    return mean, spread, jnp.sum(wm * past) / n


# --------------------------------------------------------------------------- host side
def _dilate(mask: np.ndarray, k: int) -> np.ndarray:
    if k <= 0 or not mask.any():
        return mask
    c = np.concatenate([[0], np.cumsum(mask.astype(np.int64))])
    n = len(mask)
    i = np.arange(n)
    return (c[np.minimum(i + k + 1, n)] - c[np.maximum(i - k, 0)]) > 0


def impact_mask(acc_t, acc_s, fs, impact_g=IMPACT_G, pad_s=IMPACT_PAD_S) -> np.ndarray:
    """``True`` at samples within ``pad_s`` of a specific force more than ``impact_g`` g from 1 g."""
    g = G
    bad = np.zeros(len(acc_t), bool)
    for a in (acc_t, acc_s):
        bad |= np.abs(np.linalg.norm(a, axis=1) - g) > impact_g * g
    return _dilate(bad, int(round(pad_s * fs)))


def movement_inputs(gyr_t, gyr_s, acc_t, acc_s, q_t, q_s, fs, up_t, up_s, *, exclude=None, still=None,
                    cutoff_hz=CUTOFF_HZ, impact_g=IMPACT_G, m=MOVE_SAMPLES) -> dict:
    """The fixed-shape inputs of :func:`_fit_fixed` (NumPy, then float32 JAX arrays).

    Args:
        gyr_t, gyr_s: (N, 3) rad/s; acc_t, acc_s: (N, 3) m/s^2; q_t, q_s: (N, 4) sensor -> world.
        fs: Hz. up_t, up_s: (3,) superior axes (mean specific force of the still stand), sensor frames.
        exclude: optional (N,) bool, samples to leave out (e.g. the still stand's own samples need
            not be left out: they have no rates).
        still: optional ``(start, stop)`` of the still stand, samples: the knee's pose there
            (``q_stand``, shank sensor -> thigh sensor) for ``axes="helical"`` and ``"stand"``; the first sample's
            where it is not given.
    """
    n = len(gyr_t)
    lt, ls = lowpass(gyr_t, fs, cutoff_hz), lowpass(gyr_s, fs, cutoff_hz)
    keep = ~impact_mask(acc_t, acc_s, fs, impact_g)
    if exclude is not None:
        keep &= ~np.asarray(exclude, bool)
    e_z = np.array([0.0, 0.0, 1.0])
    v_t = _rotate_np(_conj_np(q_t), e_z)
    v_s = _rotate_np(_conj_np(q_s), e_z)
    move = (np.linalg.norm(lt, axis=1) > MIN_RATE) | (np.linalg.norm(ls, axis=1) > MIN_RATE)
    idx = np.linspace(0, n - 1, min(n, m)).round().astype(np.int64) if n > m else np.arange(n)
    block = np.minimum((np.arange(len(idx)) * N_BLOCKS) // len(idx), N_BLOCKS - 1)

    def fixed(x, fill=0.0):
        x = np.asarray(x, np.float32)[idx]
        out = np.full((m,) + x.shape[1:], fill, np.float32)
        out[: len(x)] = x
        return out

    blk = np.full(m, N_BLOCKS - 1, np.int32)
    blk[: len(idx)] = block
    # the middle sample of each stretch (a stretch without samples: its neighbour's)
    mid = np.searchsorted(blk[: len(idx)], np.arange(N_BLOCKS) + 0.5)
    mid = np.clip((np.concatenate([[0], mid[:-1]]) + mid) // 2, 0, max(len(idx) - 1, 0))
    qid = np.array([1.0, 0, 0, 0], np.float32)
    q_stand = _stand_pose(q_t, q_s, still)
    q_t_f, q_s_f = fixed(q_t), fixed(q_s)
    q_t_f[len(idx):] = qid
    q_s_f[len(idx):] = qid
    return {
        "gyr_t": jnp.asarray(fixed(lt)), "gyr_s": jnp.asarray(fixed(ls)),
        "v_t": jnp.asarray(fixed(v_t)), "v_s": jnp.asarray(fixed(v_s)),
        "q_t": jnp.asarray(q_t_f), "q_s": jnp.asarray(q_s_f),
        "mask": jnp.asarray(fixed(keep.astype(np.float32))), "move": jnp.asarray(fixed(move.astype(np.float32))),
        "block": jnp.asarray(blk), "block_mid": jnp.asarray(mid.astype(np.int32)),
        "up_t": jnp.asarray(np.asarray(up_t, np.float32) / np.linalg.norm(up_t)),
        "up_s": jnp.asarray(np.asarray(up_s, np.float32) / np.linalg.norm(up_s)),
        "q_stand": jnp.asarray(q_stand, jnp.float32),
    }


def _stand_pose(q_t, q_s, still=None) -> np.ndarray:
    """The knee's pose at the still stand, ``q_T* ⊗ q_S`` (shank sensor -> thigh sensor, scalar
    first) averaged over ``still = (start, stop)`` (sign-aligned mean, normalised; the first
    sample where ``still`` is ``None``)."""
    a, b = (0, 1) if still is None else (int(still[0]), max(int(still[1]), int(still[0]) + 1))
    q = np.asarray(quat_mul(quat_conj(jnp.asarray(q_t[a:b])), jnp.asarray(q_s[a:b])), np.float64)
    q = q * np.where(q @ q[0] < 0, -1.0, 1.0)[:, None]
    mean = q.mean(axis=0)
    return mean / np.linalg.norm(mean)


def _conj_np(q):
    q = np.asarray(q, np.float64)
    return q * np.array([1.0, -1, -1, -1]) / np.linalg.norm(q, axis=1, keepdims=True)


def _rotate_np(q, v):
    w, x, y, z = q.T
    # v' = v + 2 w (u x v) + 2 u x (u x v)
    u = np.stack([x, y, z], 1)
    t = 2 * np.cross(u, np.broadcast_to(v, u.shape))
    return np.broadcast_to(v, u.shape) + w[:, None] * t + np.cross(u, t)


def fit_movement_axes(gyr_t, gyr_s, acc_t, acc_s, q_t, q_s, fs, up_t, up_s, *, vertical_weight=1.0, tilt="still",
                      axes="auto", **kw) -> MovementFit:
    """Hinge axes (and their covariance) from a whole recording of ordinary movement (module
    docstring); arguments as :func:`movement_inputs`, ``tilt`` one of :data:`TILTS`, ``axes`` one
    of :data:`AXES`."""
    data = movement_inputs(gyr_t, gyr_s, acc_t, acc_s, q_t, q_s, fs, up_t, up_s, **kw)
    data.update(_options(tilt, axes))
    return _fit_fixed(data, jnp.asarray(vertical_weight, jnp.float32))


#: ``tilt`` of :func:`fit_movement_axes`: ``"still"`` (the hinge's tilt from the still stand:
#: perpendicular to the superior axis, only its direction in the horizontal plane fitted) or
#: ``"fit"`` (both tangent directions fitted from the movement)
TILTS = ("still", "fit")


#: ``axes`` of :func:`fit_movement_axes`: ``"auto"`` (default: ``"sagittal"`` where the fit's
#: residual is at least :data:`AUTO_RESIDUAL` of the rates, else ``"fit"``), ``"fit"`` (both hinges
#: from the fit), ``"sagittal"`` (the thigh's from the plane it swings in; module docstring),
#: ``"swing"`` (both segments' from the planes they swing in), ``"helical"`` (both from the finite
#: helical axis of the knee's rotation since the stand) or ``"stand"`` (the thigh's from its swing
#: plane, the shank's the same line through the stand); the last two for orientations in one world
AXES = ("auto", "fit", "sagittal", "swing", "helical", "stand")
#: ``axes="auto"``, a knee that is no rigid hinge: below this :attr:`MovementFit.identifiability` its
#: own IE / AA move the fit along a direction the movement does not determine (thigh and shank turn
#: about parallel axes in step: a squat), and where the shank swings across its superior axis at
#: least ``AUTO_SHANK_SWING`` times as fast as the thigh (a sit-to-stand's shank hardly swings),
#: both hinges come from the planes the segments swing in (docs/calibration.md has the values)
AUTO_IDENTIFIABILITY = 0.2
AUTO_SHANK_SWING = 0.25
#: ``axes="auto"``: the fit's RMS gyroscope residual, relative to the RMS rate of the moving samples,
#: from which the knee counts as no rigid hinge: 0.000-0.004 on the knee analog, 0.045-0.11 for
#: simulated people (0.02-0.04 for simulated people with a hinge knee; docs/calibration.md)
AUTO_RESIDUAL = 0.02
#: ``axes="helical"`` and ``"stand"``: the largest :attr:`MovementFit.helical_spread` of orientation
#: worlds that share a heading (simulated people, 9D worlds on one magnetic north: 0.04-0.11). Two
#: worlds of their own give up to 0.88, but as little as 0.05 where the thigh stays upright enough
#: to hide their heading offset (docs/calibration.md): a test against misuse, not a detector
HELICAL_MAX_SPREAD = 0.15
_AXES_CODE = {"fit": 0.0, "sagittal": 1.0, "auto": 2.0, "swing": 3.0, "helical": 4.0, "stand": 5.0}  # the fit's traced switch


def _options(tilt: str, axes: str) -> dict:
    """The fit's option inputs: the free tangent directions (``tilt``) and the ``axes`` switch."""
    if tilt not in TILTS:
        raise ValueError(f"tilt must be one of {TILTS}, got {tilt!r}")
    if axes not in AXES:
        raise ValueError(f"axes must be one of {AXES}, got {axes!r}")
    free = [1.0, 0.0, 1.0, 0.0] if tilt == "still" else [1.0, 1.0, 1.0, 1.0]
    return {"free": jnp.asarray(free, jnp.float32), "axes": jnp.asarray(_AXES_CODE[axes], jnp.float32)}


def calibrate_movement(session, *, tilt: str = "still", vertical_weight: float = 1.0, axes: str = "auto", exclude=None,
                       with_fit: bool = False):
    """Calibration from ordinary movement: superior axes from ``still``, hinge axes from everything.

    Args:
        session: a :class:`kneejax.session.Session` with orientations (``kneejax.with_orientation``)
            and a ``still`` window; its ``hinge_cal`` (if any) is not used.
        tilt: see :data:`TILTS` (default ``"still"``: real knees' IE turns with flexion, which
            tilts a functional axis fitted on walking by up to 10 deg; docs/calibration.md).
        vertical_weight: weight of the vertical residuals (0: gyroscope only).
        axes: see :data:`AXES` (default ``"auto"``: ``"sagittal"`` for a knee that is no rigid
            hinge, a person's; docs/calibration.md).
        exclude: optional (N,) bool of samples to leave out.
        with_fit: also return the :class:`MovementFit`.

    Returns:
        A :class:`~kneejax.calibration.Calibration` (``movement = 1``, ``axis_cov`` set), and the
        fit where ``with_fit``.
    """
    data, up_t, up_s = _session_inputs(session, exclude)
    data.update(_options(tilt, axes))
    if float(jnp.sum(data["mask"] * data["move"])) < 2 * N_BLOCKS:
        raise ValueError(f"{session.source}: too little movement for the movement calibration "
                         f"(both segments slower than {MIN_RATE:g} rad/s nearly everywhere)")
    fit = _fit_fixed(data, jnp.asarray(vertical_weight, jnp.float32))
    if axes in ("helical", "stand") and not float(fit.helical_spread) <= HELICAL_MAX_SPREAD:
        raise ValueError(
            f"{session.source}: the knee's rotation since the still stand scatters {float(fit.helical_spread):.2f} rad per rad "
            f"off one axis (at most {HELICAL_MAX_SPREAD:g} where the thigh's and shank's orientations share a world): "
            f"axes={axes!r} needs orientations in one world, as a 9D vendor's on one magnetic north are; "
            f"these look like two worlds of their own (6D or drifting filters), so use the default axes")
    cal = Calibration(
        a0_thigh=jnp.asarray(up_t, jnp.float32), a0_shank=jnp.asarray(up_s, jnp.float32),
        n_thigh=fit.n_thigh, n_shank=fit.n_shank, residual_rms=fit.residual_rms,
        identifiability=fit.identifiability, sign_agreement=jnp.max(jnp.abs(fit.sign_agreement)), hinge_aided=jnp.asarray(vertical_weight > 0, jnp.float32),
        axis_cov=fit.cov, movement=jnp.ones((), jnp.float32),
    )
    cal = with_own_stand(session, cal)
    return (cal, fit) if with_fit else cal


def _session_inputs(session, exclude=None) -> tuple[dict, np.ndarray, np.ndarray]:
    """``(inputs, up_T, up_S)``: :func:`movement_inputs` of a session and its still stand's mean
    specific forces (each segment's superior axis, sensor frame, m/s^2)."""
    if session.thigh_quat is None or session.shank_quat is None:
        raise ValueError(f"{session.source}: the movement calibration needs orientations (kneejax.with_orientation)")
    still = (int(session.still[0]), int(session.still[1]))
    up_t, up_s = (_still_mean(acc[still[0]:still[1]]) for acc in (session.thigh_acc, session.shank_acc))
    data = movement_inputs(session.thigh_gyr, session.shank_gyr, session.thigh_acc, session.shank_acc,
                           session.thigh_quat, session.shank_quat, session.fs, up_t, up_s, exclude=exclude, still=still)
    return data, up_t, up_s


class HingeSway(NamedTuple):
    """How far the two hinge axes leave the horizontal beyond their segments' own swing
    (:func:`hinge_sway`): each one's RMS, deg, and the two's correlation."""

    thigh_deg: float
    shank_deg: float
    correlation: float


def hinge_sway(session, calibration: Calibration) -> HingeSway:
    """The evidence with which the vertical confirms the relative sign (:func:`_signed`) for the
    axes of ``calibration`` (``n_thigh``, ``n_shank``, sensor frames) on a session's movement: the
    RMS over the moving samples of each hinge's elevation in its world frame less what its
    segment's own swing explains (:func:`_sway`), and their correlation (positive: the axes'
    relative sign agrees with the shared vertical). The relative sign is confirmed where both
    RMS reach :data:`TILT_CONFIRMS_DEG` (docs/calibration.md)."""
    data, _, _ = _session_inputs(session)
    r, rms_t, rms_s = _sway_evidence(jnp.asarray(calibration.n_thigh, jnp.float32), jnp.asarray(calibration.n_shank, jnp.float32), data)
    return HingeSway(thigh_deg=float(np.degrees(rms_t)), shank_deg=float(np.degrees(rms_s)), correlation=float(r))


# --------------------------------------------------------------------------- displaced axes
def _displaced(calibration: Calibration, d: Float[Array, "4"]) -> Calibration:
    """``calibration`` with its hinge axes moved by ``d`` towards the anatomical ``(Y_T, Z_T, Y_S, Z_S)``."""
    y_t, z_t = tangent_basis(calibration.n_thigh, calibration.a0_thigh)
    y_s, z_s = tangent_basis(calibration.n_shank, calibration.a0_shank)
    return eqx.tree_at(lambda c: (c.n_thigh, c.n_shank), calibration,
                       (moved(calibration.n_thigh, (y_t, z_t), d[:2]), moved(calibration.n_shank, (y_s, z_s), d[2:])))
