"""The hinge constraint of Seel et al. 2014, in the pieces that the three hinge-axis fits compose.

A hinge turns both segments about one axis that is fixed in each sensor frame: ``j_T`` in the
thigh's, ``j_S`` in the shank's (unit vectors). The two angular rates differ only by the hinge
rate along that axis, so their components perpendicular to it have the same magnitude at every
sample (Seel et al. 2014, the gyroscope constraint of their joint-axis identification)::

    e_g = |w_T x j_T| - |w_S x j_S|          rad/s; 0 for a hinge                (seel_residual)

Where the orientations are known, the axis is also one line in space, so its vertical component is
the same seen from either segment, whatever the heading offset of the two IMUs' world frames (the
gravity form of Seel et al. 2014's accelerometer constraint, as Olsson et al. 2020 write it)::

    e_v = v_T . j_T - v_S . j_S              unitless; v the world vertical in each sensor frame
                                                                                  (vertical_residual)

The three fits of the package solve these residuals in their own ways (docs/calibration.md):

* :mod:`kneejax.hinge_fit`, the paper's calibration (Section 2.2, the flexion-only window):
  Levenberg-Marquardt on ``(j_T, j_S)`` in R^6 (:func:`kneejax.least_squares.levenberg_marquardt`),
  gyro-only or gravity-aided under a Cauchy loss (:func:`cauchy_residual`);
* :mod:`kneejax.movement_calibration`, calibration from ordinary movement: iteratively re-weighted
  Gauss-Newton (:func:`cauchy_weight`) on the axes' tangent-plane coordinates (:func:`tangent_basis`,
  :func:`moved`);
* :mod:`kneejax.windows`, which stretches of a recording are flexion-only: a batched NumPy
  Levenberg-Marquardt (:func:`kneejax.least_squares.levenberg_marquardt_batch`) in spherical
  coordinates (:func:`from_spherical`, Seel et al. 2014's parametrisation), with the analytic
  Jacobian (:func:`seel_jacobian`).

The residual, its Jacobian and the parametrisations take an array namespace ``xp`` (``jax.numpy``
by default, ``numpy`` for the windows' search, whose batch shapes change with every recording and
would each compile), so both evaluate the one definition here. Starting points
(:func:`principal_axes`, :func:`axis_pairs`, :func:`closed_form_axes`) and the one low-pass of
the rates (:func:`lowpass`, host side) complete the kit.

Frames: rates ``w`` in rad/s and axes ``j`` in each segment's own sensor frame; a trailing axis of
3 is a vector, leading axes are samples (and batches).
"""

from __future__ import annotations

from types import ModuleType

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from . import soa
from ._numerics import eps
from .rotations import cross, normalize

#: rad/s. The fits smooth ``|w x j|`` to ``sqrt(|w x j|^2 + SMOOTH^2)``: its Jacobian is then
#: finite where ``w`` is parallel to ``j`` (the cone point of the norm) under automatic
#: differentiation, and a rate this small counts for nothing
SMOOTH = 1e-4
#: :func:`lowpass`'s band edges relative to the cut-off: gain 1 below ``0.7 f_c``, 0 above ``1.3 f_c``
PASS_EDGE, STOP_EDGE = 0.7, 1.3
#: :func:`lowpass`'s end padding: ``"odd"`` continues value and slope (``2 x_0 - x_k``), ``"even"``
#: mirrors the samples (``x_k``)
REFLECTIONS = ("odd", "even")


# --------------------------------------------------------------------------- residuals
def _cross(a: Float[ArrayLike, "... 3"], b: Float[ArrayLike, "... 3"], xp: ModuleType) -> Float[ArrayLike, "... 3"]:
    """``a x b`` in namespace ``xp``, written per element as :func:`kneejax.rotations.cross` (the same
    arithmetic in both namespaces)."""
    a, b = xp.asarray(a), xp.asarray(b)
    return xp.stack(soa.cross(tuple(a[..., i] for i in range(3)), tuple(b[..., i] for i in range(3))), axis=-1)


def perpendicular_rate(
    gyr: Float[ArrayLike, "... 3"], j: Float[ArrayLike, "... 3"], xp: ModuleType = jnp, smooth: float = SMOOTH
) -> Float[ArrayLike, "..."]:
    """The rate perpendicular to the axis, ``sqrt(|w x j|^2 + smooth^2)``, rad/s.

    Args:
        gyr: angular rates, rad/s, sensor frame.
        j: unit axis in the same frame (broadcast against ``gyr``).
        xp: array namespace, ``jax.numpy`` or ``numpy``.
        smooth: rad/s, :data:`SMOOTH` for a fit that differentiates this automatically; 0 for the
            exact norm (the windows' score, whose Jacobian :func:`seel_jacobian` guards).
    """
    c = _cross(gyr, j, xp)
    return xp.sqrt(xp.sum(c * c, axis=-1) + smooth * smooth)


def seel_residual(
    gyr_t: Float[ArrayLike, "... 3"],
    gyr_s: Float[ArrayLike, "... 3"],
    j_t: Float[ArrayLike, "... 3"],
    j_s: Float[ArrayLike, "... 3"],
    xp: ModuleType = jnp,
    smooth: float = SMOOTH,
) -> Float[ArrayLike, "..."]:
    """Seel et al. 2014's gyroscope constraint ``|w_T x j_T| - |w_S x j_S|``, rad/s (0 for a hinge).

    Args:
        gyr_t, gyr_s: thigh and shank angular rates, rad/s, each in its sensor frame.
        j_t, j_s: unit hinge axes in the same frames (broadcast against the rates).
        xp: array namespace, ``jax.numpy`` or ``numpy``.
        smooth: rad/s, the smoothing of each norm (:func:`perpendicular_rate`).
    """
    return perpendicular_rate(gyr_t, j_t, xp, smooth) - perpendicular_rate(gyr_s, j_s, xp, smooth)


def seel_jacobian(
    gyr_t: Float[ArrayLike, "... 3"],
    gyr_s: Float[ArrayLike, "... 3"],
    j_t: Float[ArrayLike, "... 3"],
    j_s: Float[ArrayLike, "... 3"],
    xp: ModuleType = jnp,
    smooth: float = SMOOTH,
) -> tuple[Float[ArrayLike, "... 3"], Float[ArrayLike, "... 3"]]:
    """The derivatives of :func:`seel_residual` with respect to ``j_t`` and ``j_s``.

    ``d|w x j| / dj = ((w x j) x w) / |w x j|`` (Seel et al. 2014), with :func:`perpendicular_rate`'s
    norm in the denominator; where that is 0 (``w`` parallel to ``j`` and ``smooth = 0``) the
    derivative is taken as 0, the norm's minimum-norm subgradient (double ``where``: no NaN). For
    solvers without automatic differentiation (the windows' NumPy search); JAX callers
    differentiate :func:`seel_residual` itself.

    Args:
        gyr_t, gyr_s: angular rates, rad/s, sensor frames.
        j_t, j_s: the axes at which to differentiate (broadcast against the rates).
        xp: array namespace, ``jax.numpy`` or ``numpy``.
        smooth: rad/s, as for :func:`seel_residual`.

    Returns:
        ``(d e_g / d j_T, d e_g / d j_S)``, each with the rates' shape, rad/s per unit of axis.
    """

    def gradient(gyr, j):
        c = _cross(gyr, j, xp)
        n = perpendicular_rate(gyr, j, xp, smooth)[..., None]
        return _cross(c, gyr, xp) * xp.where(n > 0, 1.0 / xp.where(n > 0, n, 1.0), 0.0)

    return gradient(gyr_t, j_t), -gradient(gyr_s, j_s)


def vertical_residual(
    v_t: Float[ArrayLike, "M 3"], v_s: Float[ArrayLike, "M 3"], j_t: Float[ArrayLike, "3"], j_s: Float[ArrayLike, "3"]
) -> Float[ArrayLike, " M"]:
    """The vertical constraint ``v_T . j_T - v_S . j_S`` (unitless; 0 for a hinge with matching signs).

    Args:
        v_t, v_s: the world vertical (``R_WS/S^T e_z``: gravity's direction, the orientation
            filter having removed the accelerations) in each sensor frame, unit.
        j_t, j_s: unit hinge axes in the same frames.
    """
    return v_t @ j_t - v_s @ j_s


#: a hinge fit whose :func:`axis_error_bound` is more than this (rad) leaves its weakest axis
#: direction undetermined (:func:`undetermined_axes`)
UNDETERMINED_RATIO = 1.0


def axis_error_bound(
    residual_rms: Float[ArrayLike, ""], identifiability: Float[ArrayLike, ""], rms_rate: Float[ArrayLike, ""]
) -> Float[Array, ""]:
    """How far a hinge fit's weakest axis direction can be off, to first order, rad.

    A fit whose residual is a fraction ``r`` of the rates moves its weakest direction by up to
    ``r / identifiability``. A fit without residual is exact however ill-conditioned (a rigid
    hinge, noise-free rates): a residual under ``sqrt(eps)`` of the rates (the resolution of the
    fit's arithmetic, :func:`kneejax._numerics.eps`) counts as none, and the bound is 0.

    Args:
        residual_rms: the fit's RMS gyroscope residual, rad/s.
        identifiability: its smallest over largest singular value, in [0, 1].
        rms_rate: RMS rate of the movement it was fitted on (both segments), rad/s.
    """
    e = eps(jnp.result_type(residual_rms))
    r = residual_rms / jnp.maximum(rms_rate, e * e)
    return jnp.where(r > np.sqrt(e), r / jnp.maximum(identifiability, e * e), 0.0)


def undetermined_axes(
    residual_rms: Float[ArrayLike, ""], identifiability: Float[ArrayLike, ""], rms_rate: Float[ArrayLike, ""]
) -> Bool[Array, ""]:
    """Whether a hinge fit left the axes undetermined (traceable): its :func:`axis_error_bound` more
    than :data:`UNDETERMINED_RATIO`, a radian, so that the movement says nothing about its weakest
    direction. A squat is the case: thigh and shank turn about parallel axes in step, so the
    constraint holds along a whole family of axis pairs, and soft tissue and sensor errors leave
    residuals of several percent. Arguments as :func:`axis_error_bound`."""
    return axis_error_bound(residual_rms, identifiability, rms_rate) > UNDETERMINED_RATIO


def cauchy_residual(r: Float[ArrayLike, " M"], c: Float[ArrayLike, ""]) -> Float[Array, " M"]:
    """Residuals whose squares sum to the Cauchy loss ``sum c^2 log(1 + (r/c)^2)``; ``r`` where ``c <= 0``.

    ``r sqrt(log1p(u) / u)`` with ``u = (r/c)^2``, so that a least-squares solver minimises the
    robust cost; the ratio's series ``1 - u/2`` near ``u = 0`` keeps the Jacobian finite (double
    ``where``). Units of ``r``; ``c`` in the same units.
    """
    u = jnp.where(c > 0, jnp.square(r / jnp.where(c > 0, c, 1.0)), 0.0)
    big = u > 1e-6
    safe = jnp.where(big, u, 1.0)
    return r * jnp.sqrt(jnp.where(big, jnp.log1p(safe) / safe, 1.0 - 0.5 * u))


def cauchy_weight(u: Float[ArrayLike, "..."]) -> Float[ArrayLike, "..."]:
    """The Cauchy loss's re-weighting ``1 / (1 + u^2)`` of a residual ``u`` in units of the loss's
    scale (iteratively re-weighted least squares of ``sum log(1 + u^2)``); in (0, 1]."""
    return 1.0 / (1.0 + u * u)


# --------------------------------------------------------------------------- parametrisations
def tangent_basis(
    j: Float[ArrayLike, "3"], reference: Float[ArrayLike, "3"] | None = None
) -> tuple[Float[Array, "3"], Float[Array, "3"]]:
    """Two unit vectors that span the tangent plane of the unit sphere at unit ``j``.

    ``y = (r x j) / |r x j|`` and ``z = j x y`` for a reference direction ``r``: for a hinge ``j = X``
    and the superior axis ``r = Z`` these are the anatomical ``Y``, ``Z`` of Eqs. 1-4. Without a
    reference, a coordinate axis far from ``j`` (any basis serves, e.g. for a Jacobian's singular
    values). ``r`` parallel to ``j`` gives zero vectors (no NaN).
    """
    if reference is None:
        reference = jnp.where(jnp.abs(j[0]) < 0.9, jnp.array([1.0, 0, 0]), jnp.array([0, 1.0, 0]))
    y = normalize(cross(normalize(reference), j))
    return y, cross(j, y)


def moved(
    j: Float[ArrayLike, "3"], basis: tuple[Float[ArrayLike, "3"], Float[ArrayLike, "3"]], d: Float[ArrayLike, "2"]
) -> Float[Array, "3"]:
    """Unit ``j`` displaced by ``d[0] y + d[1] z`` in the tangent plane (:func:`tangent_basis`) and
    renormalised: to first order a rotation by ``|d|`` rad."""
    return normalize(j + d[0] * basis[0] + d[1] * basis[1])


def from_spherical(p: Float[ArrayLike, "... 2"], xp: ModuleType = jnp) -> Float[ArrayLike, "... 3"]:
    """Unit vectors of spherical angles ``p = (elevation, azimuth)``, rad: ``(cos e cos a, cos e sin a,
    sin e)`` (Seel et al. 2014's parametrisation of the axes)."""
    ce = xp.cos(p[..., 0])
    return xp.stack([ce * xp.cos(p[..., 1]), ce * xp.sin(p[..., 1]), xp.sin(p[..., 0])], axis=-1)


def spherical_jacobian(p: Float[ArrayLike, "... 2"], xp: ModuleType = jnp) -> Float[ArrayLike, "... 2 3"]:
    """``d from_spherical / d (elevation, azimuth)``: row ``k`` is the derivative by angle ``k``, per rad."""
    se, ce, sa, ca = xp.sin(p[..., 0]), xp.cos(p[..., 0]), xp.sin(p[..., 1]), xp.cos(p[..., 1])
    z = xp.zeros_like(se)
    return xp.stack([xp.stack([-se * ca, -se * sa, ce], axis=-1), xp.stack([-ce * sa, ce * ca, z], axis=-1)], axis=-2)


def to_spherical(j: Float[ArrayLike, "... 3"], xp: ModuleType = jnp) -> Float[ArrayLike, "... 2"]:
    """The spherical angles ``(elevation, azimuth)``, rad, of unit vectors (inverse of :func:`from_spherical`)."""
    return xp.stack([xp.arcsin(xp.clip(j[..., 2], -1.0, 1.0)), xp.arctan2(j[..., 1], j[..., 0])], axis=-1)


# --------------------------------------------------------------------------- starting points
def principal_axes(
    gyr: Float[ArrayLike, "... M 3"], weights: Float[ArrayLike, "... M"] | None = None, xp: ModuleType = jnp
) -> Float[ArrayLike, "... 3 3"]:
    """The principal axes of the rates, rows in ascending order of ``sum_t weight_t w_t w_t^T``'s eigenvalues.

    The last row is the direction the segment turns about most: for a flexion-dominated movement
    close to the hinge, which makes pairs of these rows (:func:`axis_pairs`) starting points of
    the fits. Each row is a unit vector up to sign, sensor frame.
    """
    weighted = gyr if weights is None else gyr * weights[..., None]
    return xp.swapaxes(xp.linalg.eigh(xp.swapaxes(weighted, -1, -2) @ gyr)[1], -1, -2)


def axis_pairs(
    axes_t: Float[ArrayLike, "... K C"], axes_s: Float[ArrayLike, "... L C"], xp: ModuleType = jnp
) -> tuple[Float[ArrayLike, "... KL C"], Float[ArrayLike, "... KL C"]]:
    """Every pair of a thigh axis and a shank axis: ``(t, s)`` with ``K L`` rows each, the thigh's
    index the slower one (``t[k L + l] = axes_t[k]``, ``s[k L + l] = axes_s[l]``). An axis is
    a unit vector (``C = 3``) or its spherical angles (``C = 2``, :func:`to_spherical`)."""
    n_t, n_s = axes_t.shape[-2], axes_s.shape[-2]
    t = xp.broadcast_to(axes_t[..., :, None, :], axes_t.shape[:-2] + (n_t, n_s, axes_t.shape[-1]))
    s = xp.broadcast_to(axes_s[..., None, :, :], axes_s.shape[:-2] + (n_t, n_s, axes_s.shape[-1]))
    return t.reshape(t.shape[:-3] + (n_t * n_s, t.shape[-1])), s.reshape(s.shape[:-3] + (n_t * n_s, s.shape[-1]))


def rms_rate(gyr_t: Float[ArrayLike, "M 3"], gyr_s: Float[ArrayLike, "M 3"], n_used: Float[ArrayLike, ""]) -> Float[Array, ""]:
    """RMS angular rate (rad/s) over both segments and the ``n_used`` samples (unused rows zero):
    the scale of the gyroscope residual."""
    return jnp.sqrt((jnp.sum(gyr_t * gyr_t) + jnp.sum(gyr_s * gyr_s)) / (2 * n_used))


def _sym_features(w: Float[ArrayLike, "M 3"]) -> Float[Array, "M 5"]:
    """Rows ``f(w)`` with ``w^T D w = f(w) . d`` for a traceless symmetric ``D`` given by
    ``d = (D_xx, D_yy, D_xy, D_xz, D_yz)`` (``D_zz = -D_xx - D_yy``)."""
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    return jnp.stack([x * x - z * z, y * y - z * z, 2 * x * y, 2 * x * z, 2 * y * z], axis=-1)


def _sym_from(d: Float[ArrayLike, "5"]) -> Float[Array, "3 3"]:
    """The traceless symmetric matrix of :func:`_sym_features`' parameters."""
    a, b, xy, xz, yz = d[0], d[1], d[2], d[3], d[4]
    return jnp.stack([jnp.stack([a, xy, xz]), jnp.stack([xy, b, yz]), jnp.stack([xz, yz, -a - b])])


def closed_form_axes(
    gyr_t: Float[ArrayLike, "M 3"], gyr_s: Float[ArrayLike, "M 3"], mask: Float[ArrayLike, " M"]
) -> tuple[Float[Array, "3"], Float[Array, "3"]]:
    """Hinge axes (each up to sign) from the squared gyroscope constraint, in closed form.

    For a hinge ``|w_T x j_T| = |w_S x j_S|``; squared, with ``|w x j|^2 = |w|^2 - w^T J w`` and
    ``J = j j^T``, this is ``w_T^T J_T w_T - w_S^T J_S w_S = |w_T|^2 - |w_S|^2``: linear in
    ``J_T, J_S``. Writing ``J = D + I/3`` (``tr J = 1``; ``D`` traceless, 5 unknowns) leaves
    ``w_T^T D_T w_T - w_S^T D_S w_S = (2/3)(|w_T|^2 - |w_S|^2)``, an ordinary linear least-squares
    problem in 10 unknowns (normal equations, a tiny ridge for movements that leave some unknowns
    free). Each axis is the top eigenvector of its ``J``. Exact for noise-free hinge rates; otherwise
    a starting point for the least-squares fit of the unsquared constraint.

    Args:
        gyr_t, gyr_s: angular rates in rad/s (any common scale), sensor frames.
        mask: 1 for the rows used, 0 for padding.
    """
    scale = jnp.maximum(rms_rate(gyr_t, gyr_s, jnp.maximum(jnp.sum(mask), 1.0)), 1e-6)
    wt, ws = gyr_t / scale, gyr_s / scale  # the equation is homogeneous in the rates
    a = jnp.concatenate([_sym_features(wt), -_sym_features(ws)], axis=-1) * mask[:, None]
    b = (2.0 / 3.0) * (jnp.sum(wt * wt, -1) - jnp.sum(ws * ws, -1)) * mask
    n = a.T @ a
    ridge = 1e-6 * jnp.trace(n) / 10 + jnp.finfo(n.dtype).tiny
    d = jnp.linalg.solve(n + ridge * jnp.eye(10, dtype=n.dtype), a.T @ b)
    third = jnp.eye(3, dtype=n.dtype) / 3
    j_t = jnp.linalg.eigh(_sym_from(d[:5]) + third)[1][:, -1]
    j_s = jnp.linalg.eigh(_sym_from(d[5:]) + third)[1][:, -1]
    return j_t, j_s


# --------------------------------------------------------------------------- the rates' low-pass
def lowpass(x: Float[ArrayLike, "N ..."], fs: float, cutoff_hz: float, *, reflect: str = "odd") -> Float[np.ndarray, "N ..."]:
    """Zero-phase low-pass along axis 0 (FFT, NumPy): gain 1 below ``0.7 f_c``, a raised-cosine
    roll-off through 1/2 at ``f_c`` to 0 at ``1.3 f_c`` (:data:`PASS_EDGE`, :data:`STOP_EDGE`).

    For the hinge fits ``f_c = 5`` Hz: walking's 0.5-3.5 Hz pass, the 10 Hz wobble of IMUs on soft
    tissue or a loose strap does not (it is no hinge motion). The ends are padded by one second
    (at most the signal's length) against wrap-around, by ``reflect`` (:data:`REFLECTIONS`):
    ``"odd"`` continues value and slope (the calibration fits), ``"even"`` mirrors the samples
    (the windows' search, whose thresholds were set with it; docs/calibration.md measures the
    difference). A signal shorter than 4 samples, or a rate that leaves no stop band below
    Nyquist, comes back unfiltered.

    Args:
        x: samples along axis 0, any units (the result has the same).
        fs: sample rate, Hz.
        cutoff_hz: the frequency of gain 1/2, Hz.
        reflect: ``"odd"`` or ``"even"``.
    """
    if reflect not in REFLECTIONS:
        raise ValueError(f"reflect must be one of {REFLECTIONS}, got {reflect!r}")
    x = np.asarray(x, np.float64)
    n = len(x)
    if n < 4 or STOP_EDGE * cutoff_hz >= fs / 2:
        return x
    pad = min(int(round(fs)), n - 1)  # noqa: RUF046  (fs may be a NumPy float32)
    padded = np.pad(x, ((pad, pad),) + ((0, 0),) * (x.ndim - 1), mode="reflect", reflect_type=reflect)
    f = np.fft.rfftfreq(len(padded), 1.0 / fs)
    lo, hi = PASS_EDGE * cutoff_hz, STOP_EDGE * cutoff_hz
    gain = 0.5 - 0.5 * np.cos(np.pi * np.clip((hi - f) / (hi - lo), 0.0, 1.0))
    gain = gain.reshape((-1,) + (1,) * (x.ndim - 1))
    return np.fft.irfft(np.fft.rfft(padded, axis=0) * gain, n=len(padded), axis=0)[pad : pad + n]
