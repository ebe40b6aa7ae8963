"""Calibration: the anatomical frames of each segment (Section 2.2, Eqs. 1-4).

* Superior axis ``Z``: the direction of the mean specific force in the still period (segments
  vertical), in each sensor frame.
* Hinge (medial-lateral) axis ``X = n``: Seel et al. 2014 from the flexion-only movement: the
  unit vectors ``j_T``, ``j_S`` that minimise ``sum_t (|w_T x j_T| - |w_S x j_S|)^2`` (a hinge
  joint's rates perpendicular to its axis have equal magnitude in both segments), solved with
  optimistix' Levenberg-Marquardt from several starting points (the cost has local minima) in one
  vmapped, jitted call.
* Signs: the fit fixes each axis only up to sign. The *relative* sign comes from the shared
  vertical: the two world frames differ by a heading (plus drift), so the vertical components of
  ``R_WT/T n_T`` and ``R_WS/S n_S`` agree during the calibration movement when the signs match and
  are opposite when they do not -- true for any heading offset, 180 deg included. The *overall*
  sign makes flexion positive: FE during the calibration movement (which flexes away from the
  still pose) must be positive on average; flipping both axes flips FE and AA and leaves IE.
* Eqs. 1-4: ``Y = Z x X`` (normalised), ``Z = X x Y``; the DCM ``R_A/S`` has rows ``X, Y, Z``.
"""

from __future__ import annotations

import warnings as _warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from .rotations import cross, matrix_to_quat, normalize, quat_rotate

#: the hinge fit works on a fixed number of samples (stride-subsampled or zero-padded; zero rates
#: add nothing to the cost), so it compiles once per process whatever the window length
FIT_SAMPLES = 2048
_SMOOTH = 1e-4  # rad/s, smooths |w x j| at w || j (the cost's cone point) for finite Jacobians


class HingeFit(eqx.Module):
    """Result of the Seel et al. 2014 hinge-axis fit (axes unsigned)."""

    n_thigh: Float[Array, "3"]
    n_shank: Float[Array, "3"]
    residual_rms: Float[Array, ""]  # rad/s
    identifiability: Float[Array, ""]  # smallest / largest singular value of the Jacobian, in [0, 1]


class Calibration(eqx.Module):
    """Everything the estimator needs from the calibration, as a pytree of arrays.

    Attributes:
        a0_thigh, a0_shank: mean specific force in the still period, m/s^2, sensor frames
            (Eq. 11's ``a(0)``; its direction is the superior axis ``Z``).
        n_thigh, n_shank: unit hinge axes in the sensor frames, signs resolved (``X`` of Eqs. 1-4).
        residual_rms: Seel fit residual, rad/s.
        identifiability: conditioning of the fit in [0, 1]; near 0 the movement did not identify
            the axes.
        sign_agreement: correlation in [-1, 1] of the two hinge axes' vertical components in their
            world frames after the sign fix (near 1: the relative sign is certain; near 0: the
            hinge stayed horizontal and the relative sign could not be observed).
    """

    a0_thigh: Float[Array, "3"]
    a0_shank: Float[Array, "3"]
    n_thigh: Float[Array, "3"]
    n_shank: Float[Array, "3"]
    residual_rms: Float[Array, ""] = eqx.field(default_factory=lambda: jnp.zeros(()))
    identifiability: Float[Array, ""] = eqx.field(default_factory=lambda: jnp.ones(()))
    sign_agreement: Float[Array, ""] = eqx.field(default_factory=lambda: jnp.ones(()))

    @property
    def q_at_t(self) -> Float[Array, "4"]:
        """``q_AT/T``: thigh sensor -> thigh anatomical coordinates (Eq. 4)."""
        return matrix_to_quat(anatomical_frame(self.a0_thigh, self.n_thigh))

    @property
    def q_as_s(self) -> Float[Array, "4"]:
        """``q_AS/S``: shank sensor -> shank anatomical coordinates (Eq. 3)."""
        return matrix_to_quat(anatomical_frame(self.a0_shank, self.n_shank))

    def warnings(self) -> list[str]:
        """Plain-language problems with this calibration (empty when it looks sound)."""
        out = []
        if float(self.identifiability) < 0.02:
            out.append(
                f"hinge-axis fit poorly conditioned (identifiability {float(self.identifiability):.3g}): "
                "the calibration movement does not identify the axes (the thigh must also turn about "
                "axes other than the hinge)"
            )
        if abs(float(self.sign_agreement)) < 0.5:
            out.append(
                f"relative sign of the hinge axes uncertain (vertical agreement {float(self.sign_agreement):.2f}): "
                "the hinge axis stayed nearly horizontal during the calibration movement"
            )
        return out


# --------------------------------------------------------------------------- Eqs. 1-4
def superior_axis(acc_still: Float[Array, "N 3"]) -> Float[Array, "3"]:
    """Unit superior axis (sensor frame) from the still period: the mean specific force's direction."""
    return normalize(jnp.mean(acc_still, axis=0))


def anatomical_frame(superior: Float[Array, "3"], hinge: Float[Array, "3"]) -> Float[Array, "3 3"]:
    """Eqs. 1-4: DCM ``R_A/S`` (sensor -> anatomical coordinates), rows ``X, Y, Z``.

    ``X`` is the hinge axis, ``Y = Z x X`` (Eq. 1, normalised because ``Z`` and ``X`` are only
    nearly orthogonal) and ``Z = X x Y`` (Eq. 2). ``superior`` need not be unit.
    """
    x = normalize(hinge)
    y = normalize(cross(normalize(superior), x))
    z = cross(x, y)
    return jnp.stack([x, y, z], axis=0)


# --------------------------------------------------------------------------- Seel et al. 2014
def _smooth_norm(v):
    return jnp.sqrt(jnp.sum(v * v, axis=-1) + _SMOOTH * _SMOOTH)


def _seel_residuals(x: Float[Array, "6"], args) -> Float[Array, " M"]:
    gyr_t, gyr_s = args
    j_t = normalize(x[:3])
    j_s = normalize(x[3:])
    return _smooth_norm(cross(gyr_t, j_t)) - _smooth_norm(cross(gyr_s, j_s))


def _tangent_basis(j):
    """Two unit vectors orthogonal to unit ``j``."""
    helper = jnp.where(jnp.abs(j[0]) < 0.9, jnp.array([1.0, 0, 0]), jnp.array([0, 1.0, 0]))
    u = normalize(cross(j, helper))
    return u, cross(j, u)


def _principal_axes(gyr):
    """Eigenvectors of ``sum w w^T`` (columns, ascending eigenvalue)."""
    return jnp.linalg.eigh(gyr.T @ gyr)[1]


@jax.jit
def _fit_fixed(gyr_t: Float[Array, "M 3"], gyr_s: Float[Array, "M 3"], key) -> HingeFit:
    ev_t = _principal_axes(gyr_t).T  # (3, 3) rows: axes
    ev_s = _principal_axes(gyr_s).T
    grid = jnp.concatenate(
        [jnp.repeat(ev_t, 3, axis=0), jnp.tile(ev_s, (3, 1))], axis=1
    )  # 9 pairs of principal axes, the dominant pair among them
    rand = normalize(jax.random.normal(key, (7, 2, 3))).reshape(7, 6)
    starts = jnp.concatenate([grid, rand], axis=0)
    solver = optx.LevenbergMarquardt(rtol=1e-9, atol=1e-9)
    args = (gyr_t, gyr_s)

    def solve(x0):
        sol = optx.least_squares(_seel_residuals, solver, x0, args, max_steps=100, throw=False)
        r = _seel_residuals(sol.value, args)
        return sol.value, jnp.sum(r * r)

    xs, costs = jax.vmap(solve)(starts)
    best = xs[jnp.argmin(costs)]
    j_t, j_s = normalize(best[:3]), normalize(best[3:])
    n_used = jnp.maximum(jnp.sum(jnp.any(gyr_t != 0, axis=1) | jnp.any(gyr_s != 0, axis=1)), 1)
    resid = _seel_residuals(best, args)
    rms = jnp.sqrt(jnp.sum(resid * resid) / n_used)

    # conditioning in the tangent space of the two spheres
    u_t, v_t = _tangent_basis(j_t)
    u_s, v_s = _tangent_basis(j_s)

    def local(d):
        return _seel_residuals(
            jnp.concatenate([j_t + d[0] * u_t + d[1] * v_t, j_s + d[2] * u_s + d[3] * v_s]), args
        )

    jac = jax.jacfwd(local)(jnp.zeros(4, dtype=gyr_t.dtype))
    sv = jnp.linalg.svd(jac, compute_uv=False)
    ident = sv[-1] / jnp.maximum(sv[0], 1e-12)
    return HingeFit(n_thigh=j_t, n_shank=j_s, residual_rms=rms, identifiability=ident)


def _to_fixed_length(x: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Stride-subsample to at most ``m`` rows, then zero-pad to exactly ``m``; also the row mask."""
    x = np.asarray(x, dtype=np.float32)
    if len(x) > m:
        x = x[np.linspace(0, len(x) - 1, m).round().astype(int)]
    out = np.zeros((m,) + x.shape[1:], dtype=np.float32)
    out[: len(x)] = x
    return out, np.arange(m) < len(x)


def fit_hinge_axes(gyr_thigh: Float[Array, "N 3"], gyr_shank: Float[Array, "N 3"], seed: int = 0) -> HingeFit:
    """Seel et al. 2014: unit hinge axes in each sensor frame from a flexion-only movement.

    Args:
        gyr_thigh, gyr_shank: angular rates in rad/s (sensor frames) during the movement.
        seed: seed of the random starting points (besides the principal-axis pairs).

    Returns:
        The axes (each up to sign), the RMS residual in rad/s and an identifiability measure.
    """
    gt, _ = _to_fixed_length(gyr_thigh, FIT_SAMPLES)
    gs, _ = _to_fixed_length(gyr_shank, FIT_SAMPLES)
    return _fit_fixed(jnp.asarray(gt), jnp.asarray(gs), jax.random.PRNGKey(seed))


def relative_sign(
    n_thigh: Float[Array, "3"],
    n_shank: Float[Array, "3"],
    thigh_quat: Float[Array, "N 4"],
    shank_quat: Float[Array, "N 4"],
    mask: Float[Array, " N"] | None = None,
) -> Float[Array, ""]:
    """Correlation of the vertical components of ``R_WT/T n_T`` and ``R_WS/S n_S`` over a movement.

    Both world frames share the vertical, so for the right relative sign the two vertical
    components are equal at every sample (correlation +1) whatever the heading offset; for the
    wrong one they are opposite (-1). Near 0 the axes stayed horizontal and the sign is unobservable.
    """
    m = 1.0 if mask is None else mask
    z_t = quat_rotate(thigh_quat, n_thigh)[:, 2] * m
    z_s = quat_rotate(shank_quat, n_shank)[:, 2] * m
    return jnp.sum(z_t * z_s) / jnp.maximum(jnp.sqrt(jnp.sum(z_t * z_t) * jnp.sum(z_s * z_s)), 1e-12)


def mean_flexion_sign(
    calibration: Calibration,
    thigh_quat: Float[Array, "N 4"],
    shank_quat: Float[Array, "N 4"],
    mask: Float[Array, " N"] | None = None,
) -> Float[Array, ""]:
    """+1 if the mean FE over a flexion-only movement is >= 0 with these axes, else -1.

    Uses a per-sample correction (the knee is a hinge throughout that movement;
    :func:`~kneejax.correction.aligned_correction`, well-conditioned at any heading offset) and
    Eq. 9.
    """
    from .angles import decompose_xzy, knee_rotation
    from .correction import aligned_correction, hinge_axes_in_world

    m = 1.0 if mask is None else mask
    c = aligned_correction(*hinge_axes_in_world(thigh_quat, shank_quat, calibration.n_thigh, calibration.n_shank))
    fe, _, _ = decompose_xzy(knee_rotation(thigh_quat, shank_quat, calibration.q_at_t, calibration.q_as_s, c))
    return jnp.where(jnp.sum(fe * m) >= 0, 1.0, -1.0)


@jax.jit
def _calibrate_fixed(a0_t, a0_s, gyr_t, gyr_s, q_t, q_s, mask, key) -> Calibration:
    fit = _fit_fixed(gyr_t, gyr_s, key)
    agree = relative_sign(fit.n_thigh, fit.n_shank, q_t, q_s, mask)
    rel = jnp.where(agree >= 0, 1.0, -1.0)
    cal = Calibration(
        a0_thigh=a0_t,
        a0_shank=a0_s,
        n_thigh=fit.n_thigh,
        n_shank=rel * fit.n_shank,
        residual_rms=fit.residual_rms,
        identifiability=fit.identifiability,
        sign_agreement=jnp.abs(agree),
    )
    s = mean_flexion_sign(cal, q_t, q_s, mask)
    return eqx.tree_at(lambda c: (c.n_thigh, c.n_shank), cal, (s * cal.n_thigh, s * cal.n_shank))


def calibrate_windows(
    thigh_acc_still: Float[Array, "N 3"],
    shank_acc_still: Float[Array, "N 3"],
    thigh_gyr_cal: Float[Array, "M 3"],
    shank_gyr_cal: Float[Array, "M 3"],
    thigh_quat_cal: Float[Array, "M 4"],
    shank_quat_cal: Float[Array, "M 4"],
    seed: int = 0,
) -> Calibration:
    """Calibration from the still-period accelerations and the flexion-only movement.

    Superior axes from the still period, hinge axes by Seel et al. 2014, relative sign from the
    shared vertical, overall sign from positive flexion (see the module docstring). The movement is
    brought to :data:`FIT_SAMPLES` samples, so this compiles once per process.
    """
    a0_t = jnp.asarray(np.mean(np.asarray(thigh_acc_still, np.float64), axis=0), jnp.float32)
    a0_s = jnp.asarray(np.mean(np.asarray(shank_acc_still, np.float64), axis=0), jnp.float32)
    gt, mask = _to_fixed_length(thigh_gyr_cal, FIT_SAMPLES)
    gs, _ = _to_fixed_length(shank_gyr_cal, FIT_SAMPLES)
    qt, _ = _to_fixed_length(thigh_quat_cal, FIT_SAMPLES)
    qs, _ = _to_fixed_length(shank_quat_cal, FIT_SAMPLES)
    cal = _calibrate_fixed(a0_t, a0_s, gt, gs, qt, qs, jnp.asarray(mask, jnp.float32), jax.random.PRNGKey(seed))
    for w in cal.warnings():
        _warnings.warn(w, stacklevel=2)
    return cal
