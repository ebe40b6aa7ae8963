"""The hinge axis in each sensor frame from a movement where the knee acts as a hinge (Seel et al. 2014).

The unit vectors ``j_T``, ``j_S`` that minimise ``sum_t (|w_T x j_T| - |w_S x j_S|)^2`` (a hinge
joint's rates perpendicular to its axis have equal magnitude in both segments), solved with
optimistix' Levenberg-Marquardt from several starting points (the cost has local minima) in one
vmapped, jitted call. Where that gyro-only fit does not explain the rates, or its axes break the
vertical constraint (the hinge's vertical component is the same seen from both segments), a
gravity-aided robust fit is used instead: low-passed rates, the vertical constraint from the
orientations, a Cauchy loss (:func:`fit_hinge_axes`; real thigh IMUs that wobble on the skin).
The axes come out up to sign; :mod:`kneejax.calibration` resolves the signs.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float, Int

from .rotations import cross, normalize, quat_conj, quat_normalize, quat_rotate
from .session import quat_step_angles

#: the hinge fit works on a fixed number of samples (stride-subsampled or zero-padded; zero rates
#: add nothing to the cost), so it compiles once per process whatever the window length
FIT_SAMPLES = 2048
_SMOOTH = 1e-4  # rad/s, smooths |w x j| at w || j (the cost's cone point) for finite Jacobians
#: the gyro-only fit is kept while its RMS residual is at most this share of the RMS rate and its
#: axes meet the vertical constraint within this RMS (unitless, about rad: 0.05 ~ 3 deg)
GYRO_ONLY_MAX_RELATIVE_RESIDUAL = 0.1
GYRO_ONLY_MAX_VERTICAL_RMS = 0.05
#: ``method`` of :func:`fit_hinge_axes`
HINGE_METHODS = ("auto", "gyro", "aided")
#: gravity-aided fit: low-pass of the rates (Hz), weight of the vertical constraint (relative to the
#: gyro residual over the RMS rate) and Cauchy scale (same units); see :func:`fit_hinge_axes`
AIDED_CUTOFF_HZ = 5.0
AIDED_VERTICAL_WEIGHT = 3.0
AIDED_CAUCHY_SCALE = 0.2


class HingeFit(eqx.Module):
    """Result of the hinge-axis fit (:func:`fit_hinge_axes`; axes up to sign)."""

    n_thigh: Float[Array, "3"]
    n_shank: Float[Array, "3"]
    residual_rms: Float[Array, ""]  # rad/s, Seel residual on the rates the chosen fit used
    identifiability: Float[Array, ""]  # smallest / largest singular value of the Jacobian, in [0, 1]
    vertical_rms: Float[Array, ""] = eqx.field(default_factory=lambda: jnp.zeros(()))  # RMS of v_T.j_T - v_S.j_S (unitless)
    aided: Float[Array, ""] = eqx.field(default_factory=lambda: jnp.zeros(()))  # 1: gravity-aided robust fit, 0: gyro only
    gyro_only_relative_residual: Float[Array, ""] = eqx.field(default_factory=lambda: jnp.zeros(()))  # fit 1's residual / RMS rate


# --------------------------------------------------------------------------- Seel et al. 2014
def _smooth_norm(v):
    return jnp.sqrt(jnp.sum(v * v, axis=-1) + _SMOOTH * _SMOOTH)


def _cauchy(r: Float[Array, " M"], c: Float[Array, ""]) -> Float[Array, " M"]:
    """Residuals whose squares sum to the Cauchy loss ``sum c^2 log(1 + (r/c)^2)``; ``r`` where ``c <= 0``.

    ``r sqrt(log1p(u) / u)`` with ``u = (r/c)^2``, so a least-squares solver minimises the robust
    cost; the ratio's series ``1 - u/2`` near ``u = 0`` keeps the Jacobian finite (double ``where``).
    """
    u = jnp.where(c > 0, jnp.square(r / jnp.where(c > 0, c, 1.0)), 0.0)
    big = u > 1e-6
    safe = jnp.where(big, u, 1.0)
    return r * jnp.sqrt(jnp.where(big, jnp.log1p(safe) / safe, 1.0 - 0.5 * u))


def _hinge_residuals(x: Float[Array, "6"], args) -> Float[Array, " M2"]:
    """Stacked residuals of the two hinge constraints at ``x = (j_T, j_S)`` (each normalised).

    * gyro (Seel et al. 2014, the gyroscope constraint): ``w_g (|w_T x j_T| - |w_S x j_S|)``, rad/s times ``w_g``;
    * vertical (the gravity form of Seel et al. 2014's second, accelerometer-based constraint, as in
      Olsson et al. 2020's ``a_T . j_T - a_S . j_S``): ``w_v (v_T . j_T - v_S . j_S)``, where ``v`` is
      the world vertical in each sensor frame (``R_WS/S^T e_z`` from the orientations). The hinge
      axis is one line in space, so its vertical component is the same seen from either segment,
      whatever the heading offset of the two world frames; ``v`` is the gravity direction with the
      linear and rotational accelerations already removed by the orientation filter.

    ``c > 0`` turns both into Cauchy residuals (:func:`_cauchy`). ``w_v = 0, c = 0`` is the plain
    gyro-only fit (the vertical rows are zero).
    """
    _, _, v_t, v_s, w_g, w_v, c = args
    r_g = w_g * _seel_residuals(x, args)
    r_v = w_v * (v_t @ normalize(x[:3]) - v_s @ normalize(x[3:]))
    return _cauchy(jnp.concatenate([r_g, r_v]), c)


def _seel_residuals(x: Float[Array, "6"], args) -> Float[Array, " M"]:
    """The gyro constraint alone (Seel et al. 2014): ``|w_T x j_T| - |w_S x j_S|``, rad/s."""
    gyr_t, gyr_s = args[:2]
    return _smooth_norm(cross(gyr_t, normalize(x[:3]))) - _smooth_norm(cross(gyr_s, normalize(x[3:])))


def _tangent_basis(j):
    """Two unit vectors orthogonal to unit ``j``."""
    helper = jnp.where(jnp.abs(j[0]) < 0.9, jnp.array([1.0, 0, 0]), jnp.array([0, 1.0, 0]))
    u = normalize(cross(j, helper))
    return u, cross(j, u)


def _principal_axes(gyr):
    """Eigenvectors of ``sum w w^T`` (columns, ascending eigenvalue)."""
    return jnp.linalg.eigh(gyr.T @ gyr)[1]


def _identifiability(j_t, j_s, args):
    """Smallest / largest singular value of the residuals' Jacobian in the spheres' tangent space."""
    u_t, v_t = _tangent_basis(j_t)
    u_s, v_s = _tangent_basis(j_s)

    def local(d):
        return _hinge_residuals(jnp.concatenate([j_t + d[0] * u_t + d[1] * v_t, j_s + d[2] * u_s + d[3] * v_s]), args)

    jac = jax.jacfwd(local)(jnp.zeros(4, dtype=j_t.dtype))
    sv = jnp.linalg.svd(jac, compute_uv=False)
    return sv[-1] / jnp.maximum(sv[0], 1e-12)


def _rms_rate(gyr_t, gyr_s, n_used):
    """RMS angular rate (rad/s) over both segments and the used samples."""
    return jnp.sqrt((jnp.sum(gyr_t * gyr_t) + jnp.sum(gyr_s * gyr_s)) / (2 * n_used))


@jax.jit
def _fit_fixed(
    gyr_t: Float[Array, "M 3"],
    gyr_s: Float[Array, "M 3"],
    gyr_t_lp: Float[Array, "M 3"],
    gyr_s_lp: Float[Array, "M 3"],
    quat_t: Float[Array, "M 4"],
    quat_s: Float[Array, "M 4"],
    mask: Float[Array, " M"],
    has_vertical: Float[Array, ""],
    mode: Int[Array, ""],
    key,
) -> HingeFit:
    """Both hinge fits (see :func:`fit_hinge_axes`) from all starting points in one vmapped LM solve.

    Fixed shapes (:data:`FIT_SAMPLES` rows, padding rows zero with ``mask = 0``), so this compiles
    once per process.
    """
    n_used = jnp.maximum(jnp.sum(mask), 1.0)
    m = mask[:, None]
    e_z = jnp.array([0.0, 0.0, 1.0], dtype=gyr_t.dtype)
    v_t = quat_rotate(quat_conj(quat_normalize(quat_t)), e_z) * m * has_vertical
    v_s = quat_rotate(quat_conj(quat_normalize(quat_s)), e_z) * m * has_vertical
    zero = jnp.zeros((), gyr_t.dtype)
    one = jnp.ones((), gyr_t.dtype)
    # family 0: gyro only on the raw rates (Seel 2014); family 1: gravity-aided, robust, low-passed rates
    rate_lp = jnp.maximum(_rms_rate(gyr_t_lp, gyr_s_lp, n_used), 1e-6)
    args_g = (gyr_t, gyr_s, v_t, v_s, one, zero, zero)
    args_a = (gyr_t_lp, gyr_s_lp, v_t, v_s, 1.0 / rate_lp, one * AIDED_VERTICAL_WEIGHT, one * AIDED_CAUCHY_SCALE)

    def grid_of(gt, gs):
        ev_t, ev_s = _principal_axes(gt).T, _principal_axes(gs).T  # rows: axes
        return jnp.concatenate([jnp.repeat(ev_t, 3, axis=0), jnp.tile(ev_s, (3, 1))], axis=1)  # 9 pairs

    rand = normalize(jax.random.normal(key, (7, 2, 3))).reshape(7, 6)
    starts_g = jnp.concatenate([grid_of(gyr_t, gyr_s), rand], axis=0)  # 16; the gyro cost ignores signs
    grid_a = grid_of(gyr_t_lp, gyr_s_lp)
    flip = jnp.concatenate([jnp.ones(3), -jnp.ones(3)])
    starts_a = jnp.concatenate([grid_a, grid_a * flip], axis=0)  # 18: the vertical term sees the relative sign
    starts = jnp.concatenate([starts_g, starts_a], axis=0)
    family = jnp.concatenate([jnp.zeros(len(starts_g), jnp.int32), jnp.ones(len(starts_a), jnp.int32)])
    stacked = jax.tree.map(lambda a, b: jnp.stack([a, b]), args_g, args_a)
    solver = optx.LevenbergMarquardt(rtol=1e-9, atol=1e-9)

    def solve(x0, f):
        args = jax.tree.map(lambda s: s[f], stacked)
        sol = optx.least_squares(_hinge_residuals, solver, x0, args, max_steps=100, throw=False)
        r = _hinge_residuals(sol.value, args)
        return sol.value, jnp.sum(r * r)

    xs, costs = jax.vmap(solve)(starts, family)
    best_g = xs[jnp.argmin(jnp.where(family == 0, costs, jnp.inf))]
    best_a = xs[jnp.argmin(jnp.where(family == 1, costs, jnp.inf))]

    def rms(r):
        return jnp.sqrt(jnp.sum(r * r) / n_used)

    def vertical_rms(x):  # the gyro-only fit leaves the relative sign open: the better one
        a, b = v_t @ normalize(x[:3]), v_s @ normalize(x[3:])
        return jnp.minimum(rms(a - b), rms(a + b))

    res_g = rms(_seel_residuals(best_g, args_g))
    rel_g = res_g / jnp.maximum(_rms_rate(gyr_t, gyr_s, n_used), 1e-6)
    gyro_ok = (rel_g <= GYRO_ONLY_MAX_RELATIVE_RESIDUAL) & (vertical_rms(best_g) <= GYRO_ONLY_MAX_VERTICAL_RMS)
    aided = (has_vertical > 0) & jnp.where(mode == 0, ~gyro_ok, mode == 2)
    best = jnp.where(aided, best_a, best_g)
    j_t, j_s = normalize(best[:3]), normalize(best[3:])
    res = jnp.where(aided, rms(_seel_residuals(best_a, args_a)), res_g)
    vert = vertical_rms(best)
    ident = jnp.where(aided, _identifiability(j_t, j_s, args_a), _identifiability(j_t, j_s, args_g))
    return HingeFit(
        n_thigh=j_t,
        n_shank=j_s,
        residual_rms=res,
        identifiability=ident,
        vertical_rms=vert * has_vertical,
        aided=aided.astype(gyr_t.dtype),
        gyro_only_relative_residual=rel_g,
    )


def _to_fixed_length(x: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Stride-subsample to at most ``m`` rows, then zero-pad to exactly ``m``; also the row mask."""
    x = np.asarray(x, dtype=np.float32)
    if len(x) > m:
        x = x[np.linspace(0, len(x) - 1, m).round().astype(int)]
    out = np.zeros((m,) + x.shape[1:], dtype=np.float32)
    out[: len(x)] = x
    return out, np.arange(m) < len(x)


def lowpass(x: Float[np.ndarray, "N 3"], fs: float, cutoff_hz: float = AIDED_CUTOFF_HZ) -> Float[np.ndarray, "N 3"]:
    """Zero-phase low-pass along axis 0 (FFT), gain 1/2 at ``cutoff_hz``.

    Gain 1 below ``0.7 f_c``, a raised-cosine roll-off to 0 at ``1.3 f_c`` (``f_c = 5`` Hz: walking's
    0.5-3.5 Hz pass, a 10 Hz wobble is gone). The ends are padded by one second (or the signal's
    length) of odd reflection (``2 x_0 - x_k``: value and slope continue) against wrap-around. Same units as ``x``; ``fs`` in Hz.
    """
    x = np.asarray(x, np.float64)
    n = len(x)
    if n < 4 or 1.3 * cutoff_hz >= fs / 2:
        return x
    pad = min(int(round(fs)), n - 1)
    xp = np.pad(x, ((pad, pad), (0, 0)), mode="reflect", reflect_type="odd")  # value and slope continue
    f = np.fft.rfftfreq(len(xp), 1.0 / fs)
    lo, hi = 0.7 * cutoff_hz, 1.3 * cutoff_hz
    gain = np.clip((hi - f) / (hi - lo), 0.0, 1.0)
    gain = 0.5 - 0.5 * np.cos(np.pi * gain)
    return np.fft.irfft(np.fft.rfft(xp, axis=0) * gain[:, None], n=len(xp), axis=0)[pad : pad + n]


def rate_from_quaternions(gyr: Float[np.ndarray, "N 3"], quat: Float[np.ndarray, "N 4"]) -> float | None:
    """Sample rate (Hz) implied by a gyroscope and an orientation that integrates it.

    The median over moving samples of ``|w| / angle(q_k^* q_(k+1))`` (rad/s over rad per sample).
    ``None`` when the segment hardly turns. Used only where the caller gives no sample rate.
    """
    ang = quat_step_angles(quat)
    g = 0.5 * (np.linalg.norm(gyr[:-1], axis=1) + np.linalg.norm(gyr[1:], axis=1))
    ok = (g > 0.3) & (ang > 1e-5)
    if ok.sum() < 20:
        return None
    return float(np.median(g[ok] / ang[ok]))


def _fit_inputs(gyr_thigh, gyr_shank, thigh_quat, shank_quat, fs, method="auto"):
    """The fixed-length arrays of :func:`_fit_fixed` (NumPy; low-pass at the original rate first)."""
    if method not in HINGE_METHODS:
        raise ValueError(f"hinge-fit method must be one of {HINGE_METHODS}, got {method!r}")
    has_q = thigh_quat is not None and shank_quat is not None
    if has_q and fs is None:
        fs = rate_from_quaternions(gyr_thigh, thigh_quat) or rate_from_quaternions(gyr_shank, shank_quat)
    gt, mask = _to_fixed_length(gyr_thigh, FIT_SAMPLES)
    gs, _ = _to_fixed_length(gyr_shank, FIT_SAMPLES)
    if has_q:
        qt, _ = _to_fixed_length(thigh_quat, FIT_SAMPLES)
        qs, _ = _to_fixed_length(shank_quat, FIT_SAMPLES)
    else:
        qt = qs = np.tile(np.array([1.0, 0, 0, 0], np.float32), (FIT_SAMPLES, 1))
    aided_ok = has_q and fs is not None  # no orientation (or no rate): the gyro-only fit
    if aided_ok:
        gt_lp, _ = _to_fixed_length(lowpass(gyr_thigh, fs), FIT_SAMPLES)
        gs_lp, _ = _to_fixed_length(lowpass(gyr_shank, fs), FIT_SAMPLES)
    else:
        gt_lp, gs_lp = gt, gs
    return tuple(jnp.asarray(a) for a in (gt, gs, gt_lp, gs_lp, qt, qs)) + (
        jnp.asarray(mask, jnp.float32),
        jnp.asarray(1.0 if aided_ok else 0.0, jnp.float32),
        jnp.asarray(HINGE_METHODS.index(method), jnp.int32),
    )


def fit_hinge_axes(
    gyr_thigh: Float[Array, "N 3"],
    gyr_shank: Float[Array, "N 3"],
    seed: int = 0,
    *,
    thigh_quat: Float[Array, "N 4"] | None = None,
    shank_quat: Float[Array, "N 4"] | None = None,
    fs: float | None = None,
    method: str = "auto",
) -> HingeFit:
    """Unit hinge axes in each sensor frame from a movement where the knee acts as a hinge.

    Two fits, the choice automatic:

    1. **gyro only** (Seel et al. 2014, the gyroscope constraint): least squares of
       ``|w_T x j_T| - |w_S x j_S|`` on the raw rates. Exact for a hinge; kept when its RMS
       residual is at most :data:`GYRO_ONLY_MAX_RELATIVE_RESIDUAL` of the RMS rate *and* its axes
       meet the vertical constraint below within :data:`GYRO_ONLY_MAX_VERTICAL_RMS` (clean
       simulated sessions: residual below 1 % of the rate, vertical RMS below 0.01), or when no
       orientations are given. The second test matters: a segment that also wobbles about one
       sensor axis lets the gyro fit put the hinge on that axis with a small residual.
    2. **gravity-aided, robust** (otherwise): rates low-passed at :data:`AIDED_CUTOFF_HZ` (soft
       tissue and strap wobble of IMUs on the thigh sits around 10 Hz and is no hinge motion), the
       gyro residual divided by the RMS rate, plus :data:`AIDED_VERTICAL_WEIGHT` times the vertical
       constraint ``v_T . j_T - v_S . j_S`` (see :func:`_hinge_residuals`: Seel 2014's second
       constraint in the form Olsson et al. 2020 use, with the gravity direction from the
       orientations), all under a Cauchy loss of scale :data:`AIDED_CAUCHY_SCALE`. The vertical
       constraint holds the axes where the gyro constraint is corrupted; the robust loss limits
       the weight of the worst samples (impacts, left-over wobble).

    Args:
        gyr_thigh, gyr_shank: angular rates in rad/s (sensor frames) during the movement.
        seed: seed of the random starting points (besides the principal-axis pairs).
        thigh_quat, shank_quat: orientations (scalar first, sensor -> each IMU's world frame, z up)
            over the same samples; without them only fit 1 runs.
        fs: sample rate in Hz (for the low-pass); if ``None`` it is inferred from how the
            orientations integrate the gyros (:func:`rate_from_quaternions`).
        method: ``"auto"`` (the rule above), ``"gyro"`` (fit 1) or ``"aided"`` (fit 2; needs the
            orientations).

    Returns:
        The axes (each up to sign; the aided fit also fixes the relative sign), the RMS gyro
        residual in rad/s (of the rates the chosen fit used), an identifiability measure, the RMS
        vertical mismatch, whether the aided fit was chosen, and fit 1's relative residual.
    """
    return _fit_fixed(*_fit_inputs(gyr_thigh, gyr_shank, thigh_quat, shank_quat, fs, method), jax.random.PRNGKey(seed))
