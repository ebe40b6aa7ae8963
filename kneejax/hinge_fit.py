"""The hinge axis in each sensor frame from a movement where the knee acts as a hinge (Seel et al. 2014).

The unit vectors ``j_T``, ``j_S`` that minimise ``sum_t (|w_T x j_T| - |w_S x j_S|)^2`` (a hinge
joint's rates perpendicular to its axis have equal magnitude in both segments; the residuals,
starts and low-pass are :mod:`kneejax.hinge_constraint`'s), solved with Levenberg-Marquardt
(:mod:`kneejax.least_squares`) in one vmapped, jitted call. Where that gyro-only fit does not
explain the rates, or its axes break the vertical constraint (the hinge's vertical component is the
same seen from both segments), a gravity-aided robust fit is used instead: low-passed rates, the
vertical constraint from the orientations, a Cauchy loss (:func:`fit_hinge_axes`; real thigh IMUs
that wobble on the skin). The axes come out up to sign; :mod:`kneejax.calibration` resolves the
signs.

Starting points. The cost has local minima, so the solver starts from points that are already
close to the answer rather than from blind ones (:func:`hinge_starts`):

* the closed-form axes of :func:`~kneejax.hinge_constraint.closed_form_axes`: squaring the constraint,
  ``|w x j|^2 = |w|^2 - (w . j)^2``, makes it *linear* in the two rank-one matrices ``j j^T``, so
  a 10-unknown linear least-squares problem gives both axes (exact on a noise-free hinge);
* the same on the low-passed rates (the aided fit's), and the 9 pairs of principal rate axes of
  the two segments (for a movement far from a hinge, where the cost has several minima close in
  cost); for the aided fit each with both relative signs (its vertical term sees the sign).

All starts are first screened on a subsample of the movement, and only the best one is solved on
all samples. The gyro-only fit runs first; the aided fit only where it is needed. Each solve stops at
convergence (:data:`FIT_RTOL`, :data:`FIT_ATOL`) or after :data:`FIT_MAX_STEPS`; the solver's
result is kept and the best start is chosen NaN-safely among the converged ones
(:func:`select_start`), so a start that diverges or gives NaN is never taken over a sound one,
and :attr:`HingeFit.result` says when no start converged or none was finite.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from . import aot
from .hinge_constraint import (
    axis_pairs,
    cauchy_residual,
    closed_form_axes,
    lowpass,
    principal_axes,
    rms_rate,
    seel_residual,
    tangent_basis,
    vertical_residual,
)
from .least_squares import levenberg_marquardt
from .rotations import normalize, quat_conj, quat_normalize, quat_rotate
from .session import quat_step_angles

#: the hinge fit works on a fixed number of samples (stride-subsampled or zero-padded; zero rates
#: add nothing to the cost), so it compiles once per process whatever the window length
FIT_SAMPLES = 2048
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
#: Levenberg-Marquardt termination: a step is final when it changes the axis components by less
#: than ``FIT_ATOL + FIT_RTOL |x|`` and the residuals by less than ``FIT_ATOL + FIT_RTOL |r|``,
#: both in RMS over the components (optimistix' Cauchy test with ``rms_norm``; rad/s for the gyro
#: residuals, about 1e-5 rad ~ 6e-4 deg for the axes, near float32's resolution); at most
#: ``FIT_MAX_STEPS`` steps per start
FIT_RTOL = 1e-5
FIT_ATOL = 1e-5
FIT_MAX_STEPS = 48
#: the starts are first screened on every ``SCREEN_STRIDE``-th of the :data:`FIT_SAMPLES` samples
#: (at most ``SCREEN_MAX_STEPS`` steps, tolerance ``SCREEN_TOL``); only the best is solved on all
SCREEN_STRIDE = 8
SCREEN_MAX_STEPS = 24
SCREEN_TOL = 1e-4


class FIT_RESULTS(eqx.Enumeration):
    """Result codes of the hinge fit (:attr:`HingeFit.result`, :attr:`~kneejax.Calibration.fit_result`)."""

    successful = ""
    not_converged = (
        "the hinge-axis fit did not converge within its step limit from any starting point: the "
        "axes are the best unconverged estimate"
    )
    nonfinite = "the hinge-axis fit gave no finite cost from any starting point (NaN or inf in the rates?)"


class HingeFit(eqx.Module):
    """Result of the hinge-axis fit (:func:`fit_hinge_axes`; axes up to sign)."""

    n_thigh: Float[ArrayLike, "3"]
    n_shank: Float[ArrayLike, "3"]
    residual_rms: Float[ArrayLike, ""]  # rad/s, Seel residual on the rates the chosen fit used
    identifiability: Float[ArrayLike, ""]  # smallest / largest singular value of the Jacobian, in [0, 1]
    vertical_rms: Float[ArrayLike, ""] = eqx.field(default_factory=lambda: jnp.zeros(()))  # RMS of v_T.j_T - v_S.j_S (unitless)
    aided: Float[ArrayLike, ""] = eqx.field(default_factory=lambda: jnp.zeros(()))  # 1: gravity-aided robust fit, 0: gyro only
    gyro_only_relative_residual: Float[ArrayLike, ""] = eqx.field(default_factory=lambda: jnp.zeros(()))  # fit 1's residual / RMS rate
    result: FIT_RESULTS = eqx.field(default_factory=lambda: FIT_RESULTS.successful)  # of the chosen fit's solve


# --------------------------------------------------------------------------- Seel et al. 2014
def _hinge_residuals(x: Float[ArrayLike, "6"], args) -> Float[Array, " M2"]:
    """Stacked residuals of the two hinge constraints at ``x = (j_T, j_S)`` (each normalised).

    * gyro (Seel et al. 2014, the gyroscope constraint, :func:`~kneejax.hinge_constraint.seel_residual`):
      ``w_g (|w_T x j_T| - |w_S x j_S|)``, rad/s times ``w_g``;
    * vertical (:func:`~kneejax.hinge_constraint.vertical_residual`): ``w_v (v_T . j_T - v_S . j_S)``,
      where ``v`` is the world vertical in each sensor frame (``R_WS/S^T e_z`` from the
      orientations): the hinge axis is one line in space, so its vertical component is the same
      seen from either segment, whatever the heading offset of the two world frames.

    ``c > 0`` turns both into Cauchy residuals (:func:`~kneejax.hinge_constraint.cauchy_residual`).
    ``w_v = 0, c = 0`` is the plain gyro-only fit (the vertical rows are zero).
    """
    _, _, v_t, v_s, w_g, w_v, c = args
    r_g = w_g * _seel_residuals(x, args)
    r_v = w_v * vertical_residual(v_t, v_s, normalize(x[:3]), normalize(x[3:]))
    return cauchy_residual(jnp.concatenate([r_g, r_v]), c)


def _seel_residuals(x: Float[ArrayLike, "6"], args) -> Float[Array, " M"]:
    """The gyro constraint alone at ``x = (j_T, j_S)`` (each normalised), rad/s."""
    gyr_t, gyr_s = args[:2]
    return seel_residual(gyr_t, gyr_s, normalize(x[:3]), normalize(x[3:]))


def _identifiability(j_t, j_s, args):
    """Smallest / largest singular value of the residuals' Jacobian in the spheres' tangent space."""
    u_t, v_t = tangent_basis(j_t)
    u_s, v_s = tangent_basis(j_s)

    def local(d):
        return _hinge_residuals(jnp.concatenate([j_t + d[0] * u_t + d[1] * v_t, j_s + d[2] * u_s + d[3] * v_s]), args)

    jac = jax.jacfwd(local)(jnp.zeros(4, dtype=j_t.dtype))
    sv = jnp.linalg.svd(jac, compute_uv=False)
    return sv[-1] / jnp.maximum(sv[0], 1e-12)


# --------------------------------------------------------------------------- starting points
def _principal_pairs(gyr_t: Float[ArrayLike, "M 3"], gyr_s: Float[ArrayLike, "M 3"]) -> Float[Array, "9 6"]:
    """All 9 pairs ``(j_T, j_S)`` of principal rate axes of the two segments
    (:func:`~kneejax.hinge_constraint.principal_axes`, :func:`~kneejax.hinge_constraint.axis_pairs`)."""
    return jnp.concatenate(axis_pairs(principal_axes(gyr_t), principal_axes(gyr_s)), axis=1)


def hinge_starts(
    gyr_t: Float[ArrayLike, "M 3"],
    gyr_s: Float[ArrayLike, "M 3"],
    gyr_t_lp: Float[ArrayLike, "M 3"],
    gyr_s_lp: Float[ArrayLike, "M 3"],
    mask: Float[ArrayLike, " M"],
) -> tuple[Float[Array, "11 6"], Float[Array, "20 6"]]:
    """Starting points ``(j_T, j_S)`` of the gyro-only fit and of the aided fit.

    Gyro-only fit: the closed form on the raw and on the low-passed rates
    (:func:`~kneejax.hinge_constraint.closed_form_axes`) and the 9 pairs of principal rate axes.
    Aided fit: the closed form on the low-passed rates and the 9 principal pairs of those rates,
    each with both relative signs (the gyro term ignores signs, the vertical term does not). On a movement far from a hinge (a
    human knee's coupling and soft tissue) the cost has several minima close in cost, and the
    principal pairs reach the lowest where the closed form alone does not.
    """
    cf = jnp.concatenate(closed_form_axes(gyr_t, gyr_s, mask))
    cf_lp = jnp.concatenate(closed_form_axes(gyr_t_lp, gyr_s_lp, mask))
    flip = jnp.array([1.0, 1.0, 1.0, -1.0, -1.0, -1.0], cf.dtype)
    aided = jnp.concatenate([cf_lp[None], _principal_pairs(gyr_t_lp, gyr_s_lp)])
    return jnp.concatenate([cf[None], cf_lp[None], _principal_pairs(gyr_t, gyr_s)]), jnp.concatenate([aided, aided * flip])


# --------------------------------------------------------------------------- solve and choose
def _lm_residuals(x: Float[ArrayLike, "6"], args) -> Float[Array, " M2p2"]:
    """Either fit's residuals (:func:`_hinge_residuals`: the gyro-only fit is its ``w_v = 0, c = 0``
    case, whose vertical rows are zero) plus :func:`_radial`."""
    return jnp.concatenate([_hinge_residuals(x, args), _radial(x)])


def _radial(x: Float[ArrayLike, "6"]) -> Float[Array, "2"]:
    """``|j_T|^2 - 1`` and ``|j_S|^2 - 1``.

    The hinge residuals normalise each axis, so they do not change along the axes' own directions
    and the normal equations of a step would be singular there; these two rows remove that
    freedom and vanish on unit axes, where every start begins.
    """
    return jnp.stack([jnp.sum(x[:3] * x[:3]) - 1.0, jnp.sum(x[3:] * x[3:]) - 1.0])


def select_start(costs: Float[ArrayLike, " K"], converged: Bool[ArrayLike, " K"]) -> tuple[Int[Array, ""], FIT_RESULTS]:
    """NaN-safe choice of the best start: the lowest finite cost among the converged starts, else
    among the finite ones; and the result code of the choice (``nonfinite`` when no cost is
    finite, then index 0). ``costs`` may hold NaN or inf (a start that diverged); ``jnp.argmin``
    alone would pick a NaN."""
    finite = jnp.isfinite(costs)
    good = finite & converged
    pool = jnp.where(jnp.any(good), good, finite)
    index = jnp.argmin(jnp.where(pool, jnp.where(finite, costs, 0.0), jnp.inf))
    code = FIT_RESULTS.where(
        jnp.any(good),
        FIT_RESULTS.successful,
        FIT_RESULTS.where(jnp.any(finite), FIT_RESULTS.not_converged, FIT_RESULTS.nonfinite),
    )
    return index, code


def _pad_starts(starts: Float[ArrayLike, "K 6"], k: int) -> Float[Array, "k 6"]:
    """``starts`` repeated cyclically to ``k`` rows (a repeated start finds what it found)."""
    return starts[jnp.arange(k) % starts.shape[0]]


def _screen_and_polish(starts: Float[ArrayLike, "K 6"], args) -> tuple[Float[Array, "6"], Bool[Array, ""], Float[Array, ""]]:
    """One fit from its starts: all on every :data:`SCREEN_STRIDE`-th sample (loose tolerance,
    :data:`SCREEN_MAX_STEPS`; vmapped), then the best of them (:func:`select_start`) on all
    samples (:data:`FIT_RTOL`, :data:`FIT_MAX_STEPS`). Returns the final solve's point, whether
    it converged, and its cost (non-finite where it failed)."""
    coarse = tuple(a[::SCREEN_STRIDE] if jnp.ndim(a) == 2 else a for a in args)
    screen = jax.vmap(lambda x0: levenberg_marquardt(_lm_residuals, x0, coarse, max_steps=SCREEN_MAX_STEPS,
                                                     rtol=SCREEN_TOL, atol=SCREEN_TOL))(starts)
    index, _ = select_start(screen.cost, screen.converged)
    final = levenberg_marquardt(_lm_residuals, screen.value[index], args, max_steps=FIT_MAX_STEPS, rtol=FIT_RTOL, atol=FIT_ATOL)
    return final.value, final.converged, final.cost


def _fit_from_starts(
    gyr_t, gyr_s, gyr_t_lp, gyr_s_lp, quat_t, quat_s, mask, has_vertical, mode, starts_gyro, starts_aided
) -> HingeFit:
    """Both hinge fits (see :func:`fit_hinge_axes`) from the given starts (:func:`_screen_and_polish`),
    and the choice between them.

    The fits are the iterations of one ``lax.while_loop`` (one compiled solver serves both; the
    gyro-only fit is the aided residual's ``w_v = 0, c = 0`` case): the gyro-only fit first, the
    aided fit only where the gyro-only one is not kept (under ``vmap`` both run where any
    recording needs the second).
    """
    n_used = jnp.maximum(jnp.sum(mask), 1.0)
    m = mask[:, None]
    e_z = jnp.array([0.0, 0.0, 1.0], dtype=gyr_t.dtype)
    v_t = quat_rotate(quat_conj(quat_normalize(quat_t)), e_z) * m * has_vertical
    v_s = quat_rotate(quat_conj(quat_normalize(quat_s)), e_z) * m * has_vertical
    zero = jnp.zeros((), gyr_t.dtype)
    one = jnp.ones((), gyr_t.dtype)
    # fit 1: gyro only on the raw rates (Seel 2014); fit 2: gravity-aided, robust, low-passed rates
    rate_lp = jnp.maximum(rms_rate(gyr_t_lp, gyr_s_lp, n_used), 1e-6)
    args_g = (gyr_t, gyr_s, v_t, v_s, one, zero, zero)
    args_a = (gyr_t_lp, gyr_s_lp, v_t, v_s, one / rate_lp, one * AIDED_VERTICAL_WEIGHT, one * AIDED_CAUCHY_SCALE)
    args_pair = jax.tree.map(lambda g, a: jnp.stack([g, a]), args_g, args_a)
    k = max(starts_gyro.shape[0], starts_aided.shape[0])
    starts = jnp.stack([_pad_starts(starts_gyro, k), _pad_starts(starts_aided, k)])

    def rms(r):
        return jnp.sqrt(jnp.sum(r * r) / n_used)

    def vertical_rms(x):  # the gyro-only fit leaves the relative sign open: the better one
        a, b = v_t @ normalize(x[:3]), v_s @ normalize(x[3:])
        return jnp.minimum(rms(a - b), rms(a + b))

    def relative_residual(x_g):
        return rms(_seel_residuals(x_g, args_g)) / jnp.maximum(rms_rate(gyr_t, gyr_s, n_used), 1e-6)

    def wants_aided(x_g):
        gyro_ok = (relative_residual(x_g) <= GYRO_ONLY_MAX_RELATIVE_RESIDUAL) & (vertical_rms(x_g) <= GYRO_ONLY_MAX_VERTICAL_RMS)
        return (has_vertical > 0) & jnp.where(mode == 0, ~gyro_ok, mode == 2)

    def body(state):
        i, xs, conv, costs = state
        x, c, cost = _screen_and_polish(starts[i], jax.tree.map(lambda a: a[i], args_pair))
        return i + 1, xs.at[i].set(x), conv.at[i].set(c), costs.at[i].set(cost)

    def more(state):
        i, xs, _, _ = state
        return (i == 0) | ((i == 1) & wants_aided(xs[0]))

    init = (jnp.asarray(0), jnp.zeros((2, 6), starts.dtype), jnp.zeros(2, bool), jnp.full(2, jnp.inf, starts.dtype))
    _, xs, conv, costs = jax.lax.while_loop(more, body, init)
    aided = wants_aided(xs[0])
    fit = aided.astype(jnp.int32)
    best = xs[fit]
    _, result = select_start(costs[fit][None], conv[fit][None])
    j_t, j_s = normalize(best[:3]), normalize(best[3:])
    args = jax.tree.map(lambda a, g: jnp.where(aided, a, g), args_a, args_g)
    return HingeFit(
        n_thigh=j_t,
        n_shank=j_s,
        residual_rms=rms(_seel_residuals(best, args)),
        identifiability=_identifiability(j_t, j_s, args),
        vertical_rms=vertical_rms(best) * has_vertical,
        aided=aided.astype(gyr_t.dtype),
        gyro_only_relative_residual=relative_residual(xs[0]),
        result=result,
    )


def _fit_window(
    gyr_t: Float[ArrayLike, "M 3"],
    gyr_s: Float[ArrayLike, "M 3"],
    gyr_t_lp: Float[ArrayLike, "M 3"],
    gyr_s_lp: Float[ArrayLike, "M 3"],
    quat_t: Float[ArrayLike, "M 4"],
    quat_s: Float[ArrayLike, "M 4"],
    mask: Float[ArrayLike, " M"],
    has_vertical: Float[ArrayLike, ""],
    mode: Int[Array, ""],
) -> HingeFit:
    """Both hinge fits from :func:`hinge_starts` (traceable: vmap it for many recordings).

    Fixed shapes (:data:`FIT_SAMPLES` rows, padding rows zero with ``mask = 0``), so a jitted
    caller compiles once per process.
    """
    starts_gyro, starts_aided = hinge_starts(gyr_t, gyr_s, gyr_t_lp, gyr_s_lp, mask)
    return _fit_from_starts(gyr_t, gyr_s, gyr_t_lp, gyr_s_lp, quat_t, quat_s, mask, has_vertical, mode, starts_gyro, starts_aided)


_fit_fixed = aot.persistent_jit(_fit_window, "fit_hinge_window", aot.CLASSIC_EMITTERS, once=aot.RUN_ONCE)


def _to_fixed_length(x: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Stride-subsample to at most ``m`` rows, then zero-pad to exactly ``m``; also the row mask."""
    x = np.asarray(x, dtype=np.float32)
    if len(x) > m:
        x = x[np.linspace(0, len(x) - 1, m).round().astype(int)]
    out = np.zeros((m,) + x.shape[1:], dtype=np.float32)
    out[: len(x)] = x
    return out, np.arange(m) < len(x)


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
    """The fixed-length arguments of :func:`_fit_window`, as NumPy arrays (low-pass at the original
    rate first); NumPy so that a batch of recordings stacks on the host before one transfer."""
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
        gt_lp, _ = _to_fixed_length(lowpass(gyr_thigh, fs, AIDED_CUTOFF_HZ), FIT_SAMPLES)
        gs_lp, _ = _to_fixed_length(lowpass(gyr_shank, fs, AIDED_CUTOFF_HZ), FIT_SAMPLES)
    else:
        gt_lp, gs_lp = gt, gs
    return tuple(np.asarray(a, np.float32) for a in (gt, gs, gt_lp, gs_lp, qt, qs)) + (
        np.asarray(mask, np.float32),
        np.asarray(1.0 if aided_ok else 0.0, np.float32),
        np.asarray(HINGE_METHODS.index(method), np.int32),
    )


def fit_hinge_axes(
    gyr_thigh: Float[ArrayLike, "N 3"],
    gyr_shank: Float[ArrayLike, "N 3"],
    *,
    thigh_quat: Float[ArrayLike, "N 4"] | None = None,
    shank_quat: Float[ArrayLike, "N 4"] | None = None,
    fs: float | None = None,
    method: str = "auto",
) -> HingeFit:
    """Unit hinge axes in each sensor frame from a movement where the knee acts as a hinge.

    Two fits, the choice automatic:

    1. **gyro only** (Seel et al. 2014, the gyroscope constraint): least squares of
       ``|w_T x j_T| - |w_S x j_S|`` on the raw rates. Exact for a hinge; kept when its RMS
       residual is at most :data:`GYRO_ONLY_MAX_RELATIVE_RESIDUAL` of the RMS rate *and* its axes
       meet the vertical constraint below within :data:`GYRO_ONLY_MAX_VERTICAL_RMS` (clean
       sessions stay well inside both; docs/real_data.md), or when no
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
        thigh_quat, shank_quat: orientations (scalar first, sensor -> each IMU's world frame, z up)
            over the same samples; without them only fit 1 runs.
        fs: sample rate in Hz (for the low-pass); if ``None`` it is inferred from how the
            orientations integrate the gyros (:func:`rate_from_quaternions`).
        method: ``"auto"`` (the rule above), ``"gyro"`` (fit 1) or ``"aided"`` (fit 2; needs the
            orientations).

    Returns:
        The axes (each up to sign; the aided fit also fixes the relative sign), the RMS gyro
        residual in rad/s (of the rates the chosen fit used), an identifiability measure, the RMS
        vertical mismatch, whether the aided fit was chosen, fit 1's relative residual, and the
        solver's :data:`FIT_RESULTS` code of the chosen fit.
    """
    return _fit_fixed(*_fit_inputs(gyr_thigh, gyr_shank, thigh_quat, shank_quat, fs, method))
