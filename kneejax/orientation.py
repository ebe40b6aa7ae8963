"""IMU orientation estimation: a JAX port of VQF (Laidig & Seel 2023).

``estimate_orientation(gyr, acc, mag=None, *, fs)`` turns one IMU's gyroscope, accelerometer and
(optionally) magnetometer samples into orientation quaternions, as one jit-compiled ``lax.scan``
that is ``vmap``-able over IMUs and trials (leading batch axes are handled in the same compiled
call).

Algorithm (D. Laidig and T. Seel, "VQF: Highly accurate IMU orientation estimation with bias
estimation and magnetic disturbance rejection", Information Fusion 91:187-204, 2023,
doi:10.1016/j.inffus.2022.10.014), ported step for step from the reference implementation of the
``vqf`` package (MIT):

1. *Strapdown integration* of the bias-corrected gyroscope into ``gyr_quat`` (sensor -> almost
   inertial frame ``I``).
2. *Inclination correction*: the accelerometer is rotated into ``I`` and low-pass filtered there with
   a second-order Butterworth filter (time constant ``tau_acc``), rotated into the 6D frame by
   ``acc_quat`` and normalised; ``acc_quat`` is then corrected so that this filtered specific force
   points along world ``+z``.
3. *Gyroscope bias* estimation with a 3-state Kalman filter: at rest (detected from low-pass
   filtered gyroscope and accelerometer deviations held for ``rest_min_t``) the bias is the
   low-passed gyroscope; in motion the horizontal bias components are observed from the
   inclination correction (the vertical one only weakly).
4. *Heading correction* (9D): the magnetometer in the 6D frame gives a heading disagreement that is
   fed through a first-order filter (``tau_mag``) into the heading offset ``delta``. The field norm
   and dip angle are compared against a learned reference; a disturbed field is rejected (gain 0
   for up to ``mag_max_rejection_time``, then reduced), and a new stable field is accepted as the
   reference after ``mag_new_time`` seconds of motion.

Conventions (``docs/CONVENTIONS.md``): quaternions scalar-first ``(w, x, y, z)``, Hamilton product;
the result ``q`` maps sensor-frame vectors into a z-up world frame, ``v_W = q ⊗ (0, v_S) ⊗ q*``.
With a magnetometer the world frame is east-north-up as VQF's, Xsens' and BROAD's (world ``y``
toward magnetic north), or north-west-up with ``OrientationParams(world="nwu")`` (world ``x``
toward magnetic north). Without one, the heading is arbitrary but fixed (the sensor's initial
heading). Units: rad, rad/s, m/s^2, s, Hz; magnetometer in any unit.

Numerics: the filter runs in the dtype of its inputs (float32 by default, float64 under
``jax_enable_x64``). The Butterworth filters are evaluated in an increment form whose DC gain is
exact in float32 (the direct form's DC gain is 1.014 with float32 coefficients at ``tau_acc = 3 s``,
286 Hz).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import partial
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, ArrayLike, Float

from kneejax import units
from kneejax.rotations import quat_mul, quat_rotate, quat_to_matrix
from kneejax.session import Session
from kneejax.shapes import fine_bucket_length, pad_rows
from kneejax.units import DEG as _DEG

__all__ = [
    "OrientationParams",
    "OrientationResult",
    "WORLD_FRAMES",
    "estimate_orientation",
    "estimate_pair",
    "validate_imu",
    "orientation_errors",
]

#: world frames of the 9D estimate (:attr:`OrientationParams.world`)
WORLD_FRAMES = ("enu", "nwu")


# =========================================================================== parameters
class OrientationParams(eqx.Module):
    """Tuning parameters (the defaults are VQF's); every angle in rad, every rate in rad/s.

    Float fields are traced (changing them does not recompile); the three enable flags are static.
    The names follow VQF's ``VQFParams`` (``tauAcc`` -> ``tau_acc``, ...); VQF states its angular
    thresholds in degrees, they are converted here.
    """

    tau_acc: float = 3.0
    """Time constant (s) of the accelerometer low-pass filter (inclination correction)."""
    tau_mag: float = 9.0
    """Time constant (s) of the magnetometer heading correction."""
    bias_sigma_init: float = 0.5 * _DEG
    """Initial standard deviation (rad/s) of the gyroscope bias estimate."""
    bias_forgetting_time: float = 100.0
    """Time (s) in which the bias variance grows from 0 to (0.1 deg/s)^2 without updates."""
    bias_clip: float = 2.0 * _DEG
    """Maximum |bias| (rad/s) per axis; also the clip of the Kalman innovation."""
    bias_sigma_motion: float = 0.1 * _DEG
    """Measurement standard deviation (rad/s) of the motion bias update."""
    bias_vertical_forgetting_factor: float = 1e-4
    """Relative weight of the (barely observable) vertical bias component in motion."""
    bias_sigma_rest: float = 0.03 * _DEG
    """Measurement standard deviation (rad/s) of the rest bias update."""
    rest_min_t: float = 1.5
    """Time (s) the sensor must be still before rest is detected."""
    rest_filter_tau: float = 0.5
    """Time constant (s) of the rest-detection low-pass filters."""
    rest_th_gyr: float = 2.0 * _DEG
    """Rest threshold (rad/s) on the gyroscope deviation from its low-pass."""
    rest_th_acc: float = 0.5
    """Rest threshold (m/s^2) on the accelerometer deviation from its low-pass."""
    mag_current_tau: float = 0.05
    """Time constant (s) of the low-pass on the current field norm and dip (<= 0: none)."""
    mag_ref_tau: float = 20.0
    """Time constant (s) with which the reference norm and dip follow the field."""
    mag_norm_th: float = 0.1
    """Relative field-norm threshold of the disturbance detection."""
    mag_dip_th: float = 10.0 * _DEG
    """Dip-angle threshold (rad) of the disturbance detection."""
    mag_new_time: float = 20.0
    """Time (s, in motion) a new homogeneous field must persist to be accepted."""
    mag_new_first_time: float = 5.0
    """As ``mag_new_time`` for the very first reference."""
    mag_new_min_gyr: float = 20.0 * _DEG
    """Minimum angular rate (rad/s) for the new-field timer to run."""
    mag_min_undisturbed_time: float = 0.5
    """Time (s) the field must agree with the reference before it counts as undisturbed."""
    mag_max_rejection_time: float = 60.0
    """Maximum time (s) the magnetometer is fully ignored during a disturbance."""
    mag_rejection_factor: float = 2.0
    """Gain divisor after the full-rejection time; also how fast rejection time recovers."""
    motion_bias_est: bool = eqx.field(static=True, default=True)
    """Estimate the gyroscope bias during motion."""
    rest_bias_est: bool = eqx.field(static=True, default=True)
    """Detect rest and estimate the gyroscope bias at rest."""
    mag_dist_rejection: bool = eqx.field(static=True, default=True)
    """Detect and reject magnetic disturbances (9D)."""
    world: str = eqx.field(static=True, default="enu")
    """World frame of the 9D estimate: ``"enu"`` (VQF's, Xsens', BROAD's: x east, y magnetic north,
    z up) or ``"nwu"`` (x magnetic north, y west, z up; ``q_nwu = Rz(-90 deg) ⊗ q_enu``). The 6D
    estimate is the same in both."""

    def __check_init__(self):
        if self.world not in WORLD_FRAMES:
            raise ValueError(f"OrientationParams.world must be one of {WORLD_FRAMES}, got {self.world!r}")


class OrientationResult(NamedTuple):
    """Full output of :func:`estimate_orientation` (``full_output=True``), per sample.

    ``quat`` is the 9D estimate when a magnetometer was given, else the 6D one.
    """

    quat: Float[Array, "... N 4"]
    """Sensor -> world quaternions (the function's ordinary return value)."""
    quat6d: Float[Array, "... N 4"]
    """Magnetometer-free estimate (heading of the initial sensor frame)."""
    delta: Float[Array, "... N"]
    """Heading offset (rad) about world z from the 6D to the 9D frame: ``quat = Rz(delta) ⊗ quat6d``."""
    bias: Float[Array, "... N 3"]
    """Gyroscope bias estimate (rad/s, sensor frame)."""
    bias_sigma: Float[Array, "... N"]
    """Upper bound of the bias standard deviation (rad/s)."""
    rest: Float[Array, "... N"]
    """Rest detected (bool)."""
    mag_dist: Float[Array, "... N"]
    """Magnetic disturbance detected (bool; always True in 6D)."""


# =========================================================================== low-pass filters
class _LpCoeffs(NamedTuple):
    b0: Array  # numerator b = b0 * (1, 2, 1)
    beta: Array  # 1 - a2
    tau: Array
    passthrough: Array  # tau < Ts/2: no filtering (VQF's fallback)


class _Lp(NamedTuple):
    """State of a vector second-order Butterworth low-pass with mean initialisation."""

    ready: Array  # bool: initialisation phase over
    n: Array  # samples averaged so far
    sum: Array  # (k,) running sum during initialisation
    y: Array  # (k,) last output y[k-1]
    d: Array  # (k,) last increment y[k-1] - y[k-2]
    x1: Array  # (k,) x[k-1]
    x2: Array  # (k,) x[k-2]


def _lp_coeffs(tau, ts, dtype) -> _LpCoeffs:
    """Second-order Butterworth low-pass with cutoff ``sqrt(2) / (2 pi tau)`` (VQF's ``filterCoeffs``).

    VQF's direct form ``b = b0 (1, 2, 1)``, ``a = (1, a1, a2)`` is rewritten with
    ``a1 = -2 + alpha``, ``a2 = 1 - beta`` and ``alpha - beta = 4 b0`` into the increment form
    ``d[k] = (1 - beta) d[k-1] + b0 (x[k] + 2 x[k-1] + x[k-2] - 4 y[k-1])``, ``y[k] = y[k-1] + d[k]``
    -- the same filter, but with an exact unit DC gain in any precision.
    """
    tau = jnp.asarray(tau, dtype)
    ts = jnp.asarray(ts, dtype)
    passthrough = tau < ts / 2
    tau_s = jnp.where(passthrough, ts, tau)  # keep the arithmetic finite
    fc = math.sqrt(2.0) / (2.0 * math.pi * tau_s)
    c = jnp.tan(math.pi * fc * ts)
    d = c * c + math.sqrt(2.0) * c + 1.0
    b0 = c * c / d
    beta = 2.0 * math.sqrt(2.0) * c / d
    return _LpCoeffs(b0=b0, beta=beta, tau=tau, passthrough=passthrough)


def _lp_init(k: int, dtype) -> _Lp:
    z = jnp.zeros((k,), dtype)
    return _Lp(jnp.asarray(False), jnp.zeros((), dtype), z, z, z, z, z)


def _lp_step(st: _Lp, x: Array, c: _LpCoeffs, ts: Array) -> tuple[Array, _Lp]:
    """One filter step (VQF's ``filterVec``).

    For the first ``tau`` seconds the output is the mean of the samples so far; at ``t = tau`` the
    filter is initialised in steady state at that mean and filters from the next sample on.
    """
    # initialisation phase: running mean
    n = st.n + 1.0
    s = st.sum + x
    mean = s / n
    now_ready = n * ts >= c.tau
    # regular filtering
    d = (1.0 - c.beta) * st.d + c.b0 * (x + 2.0 * st.x1 + st.x2 - 4.0 * st.y)
    yf = st.y + d
    yf = jnp.where(c.passthrough, x, yf)
    out = jnp.where(st.ready, yf, mean)
    init_st = _Lp(now_ready, n, s, mean, jnp.zeros_like(d), mean, mean)
    run_st = _Lp(st.ready, st.n, st.sum, yf, d, x, st.x1)
    new = jax.tree.map(lambda a, b: jnp.where(st.ready, a, b), run_st, init_st)
    return out, new


# =========================================================================== coefficients
class _Coeffs(NamedTuple):
    ts: Array
    acc_lp: _LpCoeffs
    rest_lp: _LpCoeffs
    mag_lp: _LpCoeffs
    k_mag: Array
    k_mag_ref: Array
    bias_p0: Array
    bias_v: Array
    bias_motion_w: Array
    bias_vertical_w: Array
    bias_rest_w: Array


def _gain_from_tau(tau, ts):
    """First-order low-pass gain ``1 - exp(-Ts/tau)``; 0 for tau < 0, 1 for tau = 0."""
    safe = jnp.where(tau > 0, tau, 1.0)
    k = -jnp.expm1(-ts / safe)
    return jnp.where(tau < 0, 0.0, jnp.where(tau == 0, 1.0, k))


def _coeffs(p: OrientationParams, fs, dtype) -> _Coeffs:
    f = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    ts = 1.0 / f(fs)
    p0 = f(p.bias_sigma_init) ** 2
    # the system noise increases the variance from 0 to (0.1 deg/s)^2 in bias_forgetting_time
    v = (0.1 * _DEG) ** 2 * ts / f(p.bias_forgetting_time)
    p_motion = f(p.bias_sigma_motion) ** 2
    w_motion = p_motion**2 / v + p_motion
    w_vertical = w_motion / jnp.maximum(f(p.bias_vertical_forgetting_factor), 1e-10)
    p_rest = f(p.bias_sigma_rest) ** 2
    w_rest = p_rest**2 / v + p_rest
    return _Coeffs(
        ts=ts,
        acc_lp=_lp_coeffs(p.tau_acc, ts, dtype),
        rest_lp=_lp_coeffs(p.rest_filter_tau, ts, dtype),
        mag_lp=_lp_coeffs(jnp.maximum(f(p.mag_current_tau), 1e-9), ts, dtype),
        k_mag=_gain_from_tau(f(p.tau_mag), ts),
        k_mag_ref=_gain_from_tau(f(p.mag_ref_tau), ts),
        bias_p0=p0,
        bias_v=v,
        bias_motion_w=w_motion,
        bias_vertical_w=w_vertical,
        bias_rest_w=w_rest,
    )


# =========================================================================== filter state
class _State(NamedTuple):
    gyr_quat: Array
    acc_quat: Array
    delta: Array
    rest_detected: Array
    mag_dist_detected: Array
    acc_lp: _Lp
    k_mag_init: Array
    bias: Array
    bias_p: Array
    motion_r_lp: _Lp
    motion_bias_lp: _Lp
    rest_t: Array
    rest_last_gyr_lp: Array
    rest_gyr_lp: _Lp
    rest_acc_lp: _Lp
    mag_ref_norm: Array
    mag_ref_dip: Array
    mag_undisturbed_t: Array
    mag_reject_t: Array
    mag_candidate_norm: Array
    mag_candidate_dip: Array
    mag_candidate_t: Array
    mag_norm_dip_lp: _Lp


def _init_state(p: OrientationParams, c: _Coeffs, dtype) -> _State:
    z = lambda *s: jnp.zeros(s, dtype)  # noqa: E731
    ident = jnp.array([1.0, 0.0, 0.0, 0.0], dtype)
    return _State(
        gyr_quat=ident,
        acc_quat=ident,
        delta=z(),
        rest_detected=jnp.asarray(False),
        mag_dist_detected=jnp.asarray(True),
        acc_lp=_lp_init(3, dtype),
        k_mag_init=jnp.ones((), dtype),
        bias=z(3),
        bias_p=c.bias_p0 * jnp.eye(3, dtype=dtype),
        motion_r_lp=_lp_init(9, dtype),
        motion_bias_lp=_lp_init(2, dtype),
        rest_t=z(),
        rest_last_gyr_lp=z(3),
        rest_gyr_lp=_lp_init(3, dtype),
        rest_acc_lp=_lp_init(3, dtype),
        mag_ref_norm=z(),
        mag_ref_dip=z(),
        mag_undisturbed_t=z(),
        mag_reject_t=jnp.asarray(p.mag_max_rejection_time, dtype),
        mag_candidate_norm=-jnp.ones((), dtype),
        mag_candidate_dip=z(),
        mag_candidate_t=z(),
        mag_norm_dip_lp=_lp_init(2, dtype),
    )


# =========================================================================== helpers
def _norm(v):
    return jnp.sqrt(jnp.sum(v * v, axis=-1))


def _normalize(v):
    """Unit vector (or quaternion) along ``v``; zero stays zero."""
    n = _norm(v)
    return v / jnp.where(n > 0, n, 1.0)


def _wrap_once(a):
    """Bring an angle in [-3 pi, 3 pi] into [-pi, pi] (VQF's single-step wrap)."""
    a = jnp.where(a > math.pi, a - 2.0 * math.pi, a)
    return jnp.where(a < -math.pi, a + 2.0 * math.pi, a)


def _gyro_step_quat(w, ts):
    """Quaternion of a rotation by ``w * ts`` (VQF: skipped for |w| <= eps; here the identity)."""
    n = _norm(w)
    big = n > 1e-12
    n_safe = jnp.where(big, n, 1.0)
    half = 0.5 * n_safe * ts
    s = jnp.where(big, jnp.sin(half) / n_safe, 0.5 * ts)
    c = jnp.where(big, jnp.cos(half), 1.0)
    return jnp.concatenate([c[None], s * w])


def _apply_delta(q, delta):
    """``[cos(delta/2), 0, 0, sin(delta/2)] ⊗ q``: heading rotation about world z."""
    h = 0.5 * delta
    dq = jnp.stack([jnp.cos(h), jnp.zeros_like(h), jnp.zeros_like(h), jnp.sin(h)], axis=-1)
    return quat_mul(dq, q)


def _inv3_sym(S):
    """Inverse of a symmetric positive definite 3x3 matrix by cofactors (cheap inside scan)."""
    a, b, c = S[0, 0], S[0, 1], S[0, 2]
    d, e = S[1, 1], S[1, 2]
    f = S[2, 2]
    A = d * f - e * e
    B = c * e - b * f
    C = b * e - c * d
    D = a * f - c * c
    E = b * c - a * e
    F = a * d - b * b
    det = a * A + b * B + c * C
    adj = jnp.stack([jnp.stack([A, B, C]), jnp.stack([B, D, E]), jnp.stack([C, E, F])])
    return adj / det


def _mm(A, B):
    """Small matrix product ``A @ B`` as an elementwise product and sum (no tiny ``dot`` calls)."""
    return jnp.sum(A[:, :, None] * B[None, :, :], axis=1)


def _mv(A, v):
    """Matrix-vector product as a fusible elementwise sum."""
    return jnp.sum(A * v[None, :], axis=1)


def _select(pred, new, old):
    return jax.tree.map(lambda a, b: jnp.where(pred, a, b), new, old)


# =========================================================================== one filter step
def _quat_of(s: _State, use_mag: bool):
    """The state's orientation, sensor -> world: the 6D one, turned by the heading offset in 9D."""
    q6 = quat_mul(s.acc_quat, s.gyr_quat)
    return _apply_delta(q6, s.delta) if use_mag else q6


def _step(p: OrientationParams, c: _Coeffs, use_mag: bool, s: _State, inp):
    gyr, acc, mag = inp
    ts = c.ts
    dtype = gyr.dtype
    rest_t = s.rest_t
    rest_detected = s.rest_detected
    rest_last_gyr_lp = s.rest_last_gyr_lp
    rest_gyr_lp = s.rest_gyr_lp

    # ------------------------------------------------------------------ gyroscope update
    if p.rest_bias_est or (use_mag and p.mag_dist_rejection):
        gyr_lp, rest_gyr_lp = _lp_step(s.rest_gyr_lp, gyr, c.rest_lp, ts)
        dev = gyr - gyr_lp
        moving = (jnp.sum(dev * dev) >= p.rest_th_gyr**2) | (jnp.max(jnp.abs(gyr_lp)) > p.bias_clip)
        rest_t = jnp.where(moving, 0.0, rest_t).astype(dtype)
        rest_detected = rest_detected & ~moving
        rest_last_gyr_lp = gyr_lp

    gyr_quat = _normalize(quat_mul(s.gyr_quat, _gyro_step_quat(gyr - s.bias, ts)))
    s = s._replace(
        gyr_quat=gyr_quat,
        rest_t=rest_t,
        rest_detected=rest_detected,
        rest_last_gyr_lp=rest_last_gyr_lp,
        rest_gyr_lp=rest_gyr_lp,
    )

    # ------------------------------------------------------------------ accelerometer update
    s_acc = _acc_update(p, c, s, acc)
    acc_valid = jnp.any(acc != 0.0)  # VQF ignores [0 0 0] samples
    s = _select(acc_valid, s_acc, s)

    # ------------------------------------------------------------------ magnetometer update
    if use_mag:
        s_mag = _mag_update(p, c, s, mag)
        s = _select(jnp.any(mag != 0.0), s_mag, s)

    out = {"quat6d": quat_mul(s.acc_quat, s.gyr_quat), "quat": _quat_of(s, use_mag)}
    out["delta"] = s.delta
    out["bias"] = s.bias
    # Gershgorin bound on the largest eigenvalue, clipped to the initial variance (as VQF)
    p_max = jnp.minimum(jnp.max(jnp.sum(jnp.abs(s.bias_p), axis=1)), c.bias_p0)
    out["bias_sigma"] = jnp.sqrt(p_max)
    out["rest"] = s.rest_detected
    out["mag_dist"] = s.mag_dist_detected
    return s, out


def _acc_update(p: OrientationParams, c: _Coeffs, s: _State, acc) -> _State:
    ts = c.ts
    dtype = acc.dtype
    rest_t, rest_detected, rest_acc_lp = s.rest_t, s.rest_detected, s.rest_acc_lp
    if p.rest_bias_est:
        acc_lp_r, rest_acc_lp = _lp_step(s.rest_acc_lp, acc, c.rest_lp, ts)
        dev = acc - acc_lp_r
        still = jnp.sum(dev * dev) < p.rest_th_acc**2
        rest_t = jnp.where(still, rest_t + ts, 0.0).astype(dtype)
        rest_detected = jnp.where(still, rest_detected | (rest_t >= p.rest_min_t), False)

    # low-pass the specific force in the almost inertial frame
    acc_i = quat_rotate(s.gyr_quat, acc)
    acc_i_lp, acc_lp = _lp_step(s.acc_lp, acc_i, c.acc_lp, ts)
    # into the 6D world frame, normalised
    acc_e = _normalize(quat_rotate(s.acc_quat, acc_i_lp))

    # inclination correction: rotate acc_e onto +z
    qw = jnp.sqrt(jnp.maximum(acc_e[2] + 1.0, 0.0) / 2.0)
    ok = qw > 1e-6
    qw_s = jnp.where(ok, qw, 1.0)
    corr = jnp.where(
        ok,
        jnp.stack([qw, 0.5 * acc_e[1] / qw_s, -0.5 * acc_e[0] / qw_s, jnp.zeros_like(qw)]),
        jnp.array([0.0, 1.0, 0.0, 0.0], dtype),
    )
    acc_quat = _normalize(quat_mul(corr, s.acc_quat))

    bias, bias_p = s.bias, s.bias_p
    motion_r_lp, motion_bias_lp = s.motion_r_lp, s.motion_bias_lp
    if p.motion_bias_est or p.rest_bias_est:
        R = quat_to_matrix(quat_mul(acc_quat, s.gyr_quat))
        bias_lp_in = _mv(R[:2], bias)
        R_lp, motion_r_lp = _lp_step(s.motion_r_lp, R.reshape(9), c.acc_lp, ts)
        R_lp = R_lp.reshape(3, 3)
        b_lp, motion_bias_lp = _lp_step(s.motion_bias_lp, bias_lp_in, c.acc_lp, ts)

        eye = jnp.eye(3, dtype=dtype)
        # motion measurement (the inclination correction angular rate + filtered bias)
        rb = _mv(R_lp, bias)
        e_m = jnp.stack([-acc_e[1] / ts + b_lp[0] - rb[0], acc_e[0] / ts + b_lp[1] - rb[1], -rb[2]])
        w_m = jnp.stack([c.bias_motion_w, c.bias_motion_w, c.bias_vertical_w])
        # rest measurement (the low-passed gyroscope)
        e_r = s.rest_last_gyr_lp - bias
        w_r = jnp.full((3,), c.bias_rest_w, dtype)

        if p.rest_bias_est:
            use_rest = rest_detected
        else:
            use_rest = jnp.asarray(False)
        do_update = use_rest | p.motion_bias_est
        e = jnp.where(use_rest, e_r, e_m)
        H = jnp.where(use_rest, eye, R_lp)
        w = jnp.where(use_rest, w_r, w_m)

        # P = P + V (also without a measurement)
        diag = jnp.diagonal(bias_p)
        diag = jnp.where(diag < c.bias_p0, diag + c.bias_v, diag)
        bias_p = bias_p * (1.0 - eye) + jnp.diag(diag)

        e = jnp.clip(e, -p.bias_clip, p.bias_clip)
        PHt = _mm(bias_p, H.T)
        S = jnp.diag(w) + _mm(H, PHt)
        K = _mm(PHt, _inv3_sym(S))
        new_bias = jnp.clip(bias + _mv(K, e), -p.bias_clip, p.bias_clip)
        new_p = bias_p - _mm(K, _mm(H, bias_p))
        new_p = 0.5 * (new_p + new_p.T)  # keep symmetric in float32
        bias = jnp.where(do_update, new_bias, bias)
        bias_p = jnp.where(do_update, new_p, bias_p)

    return s._replace(
        acc_quat=acc_quat,
        acc_lp=acc_lp,
        rest_t=rest_t,
        rest_detected=rest_detected,
        rest_acc_lp=rest_acc_lp,
        bias=bias,
        bias_p=bias_p,
        motion_r_lp=motion_r_lp,
        motion_bias_lp=motion_bias_lp,
    )


def _mag_update(p: OrientationParams, c: _Coeffs, s: _State, mag) -> _State:
    ts = c.ts
    dtype = mag.dtype
    q6 = quat_mul(s.acc_quat, s.gyr_quat)
    m = quat_rotate(q6, mag)

    ref_norm, ref_dip = s.mag_ref_norm, s.mag_ref_dip
    undist_t, dist = s.mag_undisturbed_t, s.mag_dist_detected
    cand_norm, cand_dip, cand_t = s.mag_candidate_norm, s.mag_candidate_dip, s.mag_candidate_t
    nd_lp = s.mag_norm_dip_lp
    if p.mag_dist_rejection:
        n = _norm(m)
        n_safe = jnp.where(n > 0, n, 1.0)
        nd = jnp.stack([n, -jnp.arcsin(jnp.clip(m[2] / n_safe, -1.0, 1.0))])
        nd_f, nd_lp = _lp_step(s.mag_norm_dip_lp, nd, c.mag_lp, ts)
        use_lp = p.mag_current_tau > 0
        nd = jnp.where(use_lp, nd_f, nd)
        nd_lp = _select(use_lp, nd_lp, s.mag_norm_dip_lp)

        # disturbance detection against the reference
        ok = (jnp.abs(nd[0] - ref_norm) < p.mag_norm_th * ref_norm) & (jnp.abs(nd[1] - ref_dip) < p.mag_dip_th)
        undist_t = jnp.where(ok, undist_t + ts, 0.0).astype(dtype)
        accept = ok & (undist_t >= p.mag_min_undisturbed_time)
        dist = jnp.where(ok, dist & ~accept, True)
        ref_norm = jnp.where(accept, ref_norm + c.k_mag_ref * (nd[0] - ref_norm), ref_norm)
        ref_dip = jnp.where(accept, ref_dip + c.k_mag_ref * (nd[1] - ref_dip), ref_dip)

        # acceptance of a new homogeneous field
        cand_ok = (jnp.abs(nd[0] - cand_norm) < p.mag_norm_th * cand_norm) & (
            jnp.abs(nd[1] - cand_dip) < p.mag_dip_th
        )
        turning = _norm(s.rest_last_gyr_lp) >= p.mag_new_min_gyr
        cand_t = jnp.where(cand_ok, cand_t + jnp.where(turning, ts, 0.0), 0.0).astype(dtype)
        cand_norm = jnp.where(cand_ok, cand_norm + c.k_mag_ref * (nd[0] - cand_norm), nd[0])
        cand_dip = jnp.where(cand_ok, cand_dip + c.k_mag_ref * (nd[1] - cand_dip), nd[1])
        switch = (
            cand_ok
            & dist
            & ((cand_t >= p.mag_new_time) | ((ref_norm == 0.0) & (cand_t >= p.mag_new_first_time)))
        )
        ref_norm = jnp.where(switch, cand_norm, ref_norm)
        ref_dip = jnp.where(switch, cand_dip, ref_dip)
        dist = dist & ~switch
        undist_t = jnp.where(switch, jnp.asarray(p.mag_min_undisturbed_time, dtype), undist_t)

    # heading disagreement: the field's horizontal part belongs on world y (ENU, as VQF) or on
    # world x (NWU)
    heading = jnp.arctan2(m[0], m[1]) if p.world == "enu" else jnp.arctan2(-m[1], m[0])
    dis = _wrap_once(heading - s.delta)

    k = c.k_mag
    reject_t = s.mag_reject_t
    if p.mag_dist_rejection:
        within = reject_t <= p.mag_max_rejection_time
        k = jnp.where(dist, jnp.where(within, 0.0, k / p.mag_rejection_factor), k)
        reject_t = jnp.where(
            dist,
            jnp.where(within, reject_t + ts, reject_t),
            jnp.maximum(reject_t - p.mag_rejection_factor * ts, 0.0),
        ).astype(dtype)

    # fast initial convergence: gain at least 1/N during the first tau_mag seconds
    k_init = s.k_mag_init
    active = k_init != 0.0
    k = jnp.where(active & (k < k_init), k_init, k)
    k_next = k_init / (k_init + 1.0)
    k_next = jnp.where(k_next * p.tau_mag < ts, 0.0, k_next)
    k_init = jnp.where(active, k_next, k_init).astype(dtype)

    delta = _wrap_once(s.delta + k * dis).astype(dtype)
    return s._replace(
        delta=delta,
        mag_dist_detected=dist,
        k_mag_init=k_init,
        mag_ref_norm=ref_norm,
        mag_ref_dip=ref_dip,
        mag_undisturbed_t=undist_t,
        mag_reject_t=reject_t,
        mag_candidate_norm=cand_norm,
        mag_candidate_dip=cand_dip,
        mag_candidate_t=cand_t,
        mag_norm_dip_lp=nd_lp,
    )


# =========================================================================== the scan
def filter_state(fs, params: OrientationParams | None = None, dtype=jnp.float32) -> Float[Array, " S"]:
    """One IMU's filter state before its first sample, as one flat vector (:func:`filter_samples`
    carries it on; sample rate ``fs`` in Hz)."""
    p = OrientationParams() if params is None else params
    return ravel_pytree(_init_state(p, _coeffs(p, fs, dtype), dtype))[0]


def filter_samples(state: Float[Array, " S"], gyr: Float[Array, "N 3"], acc: Float[Array, "N 3"],
                   mag: Float[Array, "N 3"] | None, fs, params: OrientationParams | None = None,
                   keep: Float[Array, " N"] | None = None, full_output: bool = False, unroll: int = 1):
    """One IMU's filter run over ``N`` samples from ``state`` (:func:`filter_state`): ``(state after,
    quaternions (N, 4))`` (or the full per-sample outputs, ``full_output``). A recording in chunks,
    each entered in the state the previous one left, gives the quaternions of one run.

    ``mag``: ``None`` for 6D. ``keep`` (default all): 0 where a sample is to be skipped (a
    non-finite one in a live stream): the state is left as it was and the quaternion is the
    previous one.
    """
    p = OrientationParams() if params is None else params
    dtype = gyr.dtype
    c = _coeffs(p, fs, dtype)
    use_mag = mag is not None
    # the carry travels as one flat vector: XLA CPU then keeps one loop buffer instead of ~50
    _, unravel = ravel_pytree(_init_state(p, c, dtype))
    skip = jnp.zeros(gyr.shape[:1], bool) if keep is None else keep == 0
    xs = (gyr, acc, mag if use_mag else jnp.zeros_like(gyr)), skip

    def step(flat, x):
        inp, skipped = x
        if keep is not None:  # a skipped sample's values never enter the arithmetic (no NaN in the state)
            inp = tuple(jnp.where(skipped, jnp.zeros_like(v), v) for v in inp)
        s, out = _step(p, c, use_mag, unravel(flat), inp)
        new = ravel_pytree(s)[0]
        if keep is not None:
            new = jnp.where(skipped, flat, new)
            out["quat"] = jnp.where(skipped, _quat_of(unravel(flat), use_mag), out["quat"])
        return new, out if full_output else out["quat"]

    return jax.lax.scan(step, state, xs, unroll=unroll)


def _run_one(gyr, acc, mag, fs, p: OrientationParams, full_output: bool, unroll: int):
    state = filter_state(fs, p, gyr.dtype)
    return filter_samples(state, gyr, acc, mag, fs, p, full_output=full_output, unroll=unroll)[1]


@partial(jax.jit, static_argnames=("full_output", "unroll"))
def _estimate(gyr, acc, mag, fs, params, full_output=False, unroll=1):
    batch = gyr.shape[:-2]
    n = gyr.shape[-2]
    g = gyr.reshape((-1, n, 3))
    a = acc.reshape((-1, n, 3))
    m = None if mag is None else mag.reshape((-1, n, 3))
    f = jnp.broadcast_to(jnp.asarray(fs, gyr.dtype), batch).reshape(-1)
    run = partial(_run_one, p=params, full_output=full_output, unroll=unroll)
    if not batch:  # one IMU: no batch axis inside the loop
        return run(gyr, acc, mag, jnp.asarray(fs, gyr.dtype))
    if m is None:
        out = jax.vmap(lambda gg, aa, ff: run(gg, aa, None, ff))(g, a, f)
    else:
        out = jax.vmap(run)(g, a, m, f)
    return jax.tree.map(lambda x: x.reshape(batch + x.shape[1:]), out)


# =========================================================================== validation
def _concrete(x):
    """numpy copy of ``x``, or None when ``x`` is a tracer (values unknown at trace time)."""
    if x is None:
        return None
    if isinstance(x, jax.core.Tracer):
        return None
    return np.asarray(x)


def validate_imu(gyr, acc, mag=None, fs=None, name: str = "imu") -> None:
    """Check one IMU's (or a batch of IMUs') raw signals; raise ``ValueError`` naming the problem.

    Checks: ``fs`` given, finite and positive (Hz); ``gyr``/``acc``/``mag`` of shape ``(..., N, 3)``
    with equal shapes; no NaN/inf; a gyroscope that looks like deg/s and an accelerometer that looks
    like g or is otherwise implausible (:func:`kneejax.units.gyr_unit_problem`,
    :func:`kneejax.units.acc_unit_problem`, the session contract's checks). Value checks are skipped for
    traced (jit/vmap) inputs, whose values are unknown at trace time; the shape checks always run.
    """
    if fs is None:
        raise ValueError(f"{name}: missing sample rate: pass fs= (Hz)")
    fs_c = _concrete(fs)
    if fs_c is not None:
        if fs_c.size != 1 and fs_c.ndim != 1:
            raise ValueError(f"{name}: fs must be a scalar sample rate in Hz, got shape {fs_c.shape}")
        if not np.all(np.isfinite(fs_c)) or np.any(fs_c <= 0):
            raise ValueError(f"{name}: invalid sample rate fs={fs_c!r}: must be finite and > 0 Hz")

    shapes = {}
    for field, x in (("gyr", gyr), ("acc", acc), ("mag", mag)):
        if x is None:
            continue
        shp = tuple(np.shape(x))
        if len(shp) < 2 or shp[-1] != 3:
            raise ValueError(f"{name}: {field} must have shape (..., N, 3), got {shp}")
        if shp[-2] < 1:
            raise ValueError(f"{name}: {field} has no samples")
        shapes[field] = shp
    if gyr is None or acc is None:
        raise ValueError(f"{name}: gyr and acc are required")
    for field, shp in shapes.items():
        if shp != shapes["gyr"]:
            raise ValueError(
                f"{name}: mismatched lengths/shapes: gyr {shapes['gyr']} but {field} {shp} "
                "(all signals must be sampled together, one row per sample)"
            )

    for field, x in (("gyr", gyr), ("acc", acc), ("mag", mag)):
        xc = _concrete(x)
        if xc is None:
            continue
        if not np.issubdtype(xc.dtype, np.number):
            raise ValueError(f"{name}: {field} must be numeric, got dtype {xc.dtype}")
        bad = ~np.isfinite(xc)
        if bad.any():
            i = int(np.argwhere(bad.any(axis=-1))[0][-1])
            kind = "NaN" if np.isnan(xc).any() else "inf"
            count = int(bad.any(-1).sum())
            raise ValueError(f"{name}: {field} contains {kind} values ({count} samples, first at sample {i})")

    gc = _concrete(gyr)
    problem = None if gc is None else units.gyr_unit_problem(gc)
    if problem:
        raise ValueError(f"{name}: gyr: {problem}")
    ac = _concrete(acc)
    problem = None if ac is None else units.acc_unit_problem(ac)
    if problem:
        raise ValueError(f"{name}: acc: {problem}")


# =========================================================================== public API
def estimate_orientation(
    gyr: Float[ArrayLike, "... N 3"],
    acc: Float[ArrayLike, "... N 3"],
    mag: Float[ArrayLike, "... N 3"] | None = None,
    *,
    fs: float | None = None,
    params: OrientationParams | None = None,
    full_output: bool = False,
    validate: bool = True,
    unroll: int = 1,
) -> Float[Array, "... N 4"] | OrientationResult:
    """Orientation of one or many IMUs from gyroscope, accelerometer and optional magnetometer.

    Args:
        gyr: angular rate in rad/s, sensor frame, shape ``(..., N, 3)``.
        acc: specific force in m/s^2, sensor frame (about +9.81 along "up" at rest), same shape.
        mag: magnetic field in any consistent unit (e.g. uT), sensor frame, same shape; ``None``
            for 6D (magnetometer-free) estimation. All-zero rows of ``acc``/``mag`` are skipped.
        fs: sample rate in Hz (required; keyword only). A scalar, or one per batch element.
        params: :class:`OrientationParams` (VQF's defaults when omitted).
        full_output: return an :class:`OrientationResult` (6D quaternion, heading offset, bias,
            rest and disturbance flags) instead of the quaternions only.
        validate: run :func:`validate_imu` first (value checks only for concrete inputs).
        unroll: ``lax.scan`` unroll factor (a speed knob; the result does not change).

    Returns:
        ``(..., N, 4)`` scalar-first unit quaternions ``q_WS`` mapping sensor-frame vectors into the
        world frame (z up; with ``mag`` y toward magnetic north, east-north-up, or x with
        ``params.world == "nwu"``; without it the initial sensor heading).

    One jit-compiled function serves every call (compiled once per input shape, dtype, mode and
    static flags); leading batch axes are vmapped inside that call, and the function can itself be
    called under ``jax.jit``/``jax.vmap``.
    """
    if validate:
        validate_imu(gyr, acc, mag, fs)
    elif fs is None:
        raise ValueError("imu: missing sample rate: pass fs= (Hz)")
    params = OrientationParams() if params is None else params
    gyr = jnp.asarray(gyr)
    dtype = gyr.dtype if jnp.issubdtype(gyr.dtype, jnp.floating) else jnp.result_type(float)
    gyr = gyr.astype(dtype)
    acc = jnp.asarray(acc, dtype)
    mag = None if mag is None else jnp.asarray(mag, dtype)
    out = _estimate(gyr, acc, mag, fs, params, full_output=full_output, unroll=unroll)
    if not full_output:
        return out
    return OrientationResult(
        quat=out["quat"],
        quat6d=out["quat6d"],
        delta=out["delta"],
        bias=out["bias"],
        bias_sigma=out["bias_sigma"],
        rest=out["rest"],
        mag_dist=out["mag_dist"],
    )


# =========================================================================== evaluation
def estimate_pair(recording: Mapping[str, Any] | Session, params: OrientationParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Both IMUs of a recording through the filter in one compiled call: ``(q_thigh, q_shank)``.

    ``recording``: a :class:`~kneejax.session.Session` or a session dictionary (``fs``,
    ``thigh_gyr``, ``shank_gyr``, ``thigh_acc``, ``shank_acc``, optional ``thigh_mag`` /
    ``shank_mag``; the contract of ``docs/CONVENTIONS.md``). 9D (heading from the magnetometer,
    world frame ``params.world``) whenever both IMUs have a magnetometer, 6D otherwise; each IMU in
    its own world frame (the estimator's correction aligns them). Returns two (N, 4) float64
    NumPy arrays of unit quaternions, scalar-first, sensor -> world. The one place kneejax runs
    the filter on a knee: :func:`kneejax.api.with_orientation` (sessions), the readers
    (:func:`kneejax.readers.with_estimated_orientation`) and the simulated scenarios use it.
    """
    get = recording.get if isinstance(recording, Mapping) else lambda k: getattr(recording, k, None)
    mags = get("thigh_mag"), get("shank_mag")
    use_mag = all(m is not None for m in mags)
    gyr = np.stack([get("thigh_gyr"), get("shank_gyr")]).astype(np.float32)
    acc = np.stack([get("thigh_acc"), get("shank_acc")]).astype(np.float32)
    mag = np.stack(mags).astype(np.float32) if use_mag else None
    fs = float(np.asarray(get("fs"), np.float64).reshape(()))
    validate_imu(gyr, acc, mag, fs)
    # padded to a bucket's length with zero rows (no rotation; accelerometer and magnetometer rows
    # skipped): the filter is causal, so the recording's own samples are those of an unpadded run,
    # and recordings of any length in the bucket share one compiled filter
    n = gyr.shape[1]
    length = fine_bucket_length(n)
    pad = [np.moveaxis(pad_rows(np.moveaxis(x, 1, 0), length, 0.0), 0, 1) if x is not None else None for x in (gyr, acc, mag)]
    q = np.asarray(estimate_orientation(*pad, fs=fs, params=params, validate=False), dtype=np.float64)[:, :n]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q[0], q[1]


def orientation_errors(
    q_est: Float[ArrayLike, "N 4"],
    q_ref: Float[ArrayLike, "N 4"],
    mask: ArrayLike | None = None,
    *,
    remove_heading_offset: bool = True,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Per-sample heading and inclination errors (rad) of an estimate against a reference.

    As the BROAD benchmark (Laidig et al. 2021, ``broad_utils.py``): the error quaternion in the
    world frame is ``q_err = q_est ⊗ q_ref*``; it is split as ``q_err = q_z(psi) ⊗ q_incl`` (a
    rotation about world z after one about a horizontal axis), heading error ``|psi|`` =
    ``2 atan(|z/w|)`` and inclination error = ``2 acos(sqrt(w^2 + z^2))``. Because the estimate's
    world frame may differ from the reference's by a rotation about the vertical, the mean heading
    offset (circular mean of ``psi`` over the ``mask`` samples with a finite reference, then refined
    by the mean of the wrapped residuals) is removed first when ``remove_heading_offset``.

    Returns ``(heading_err, inclination_err, offset)``: arrays of shape (N,) (NaN where the reference
    is NaN) and the removed offset in rad. RMS over ``mask`` is the caller's (degrees at the
    boundary).
    """
    qe = np.asarray(q_est, float)
    qr = np.asarray(q_ref, float)
    qe = qe / np.linalg.norm(qe, axis=-1, keepdims=True)
    qr = qr / np.linalg.norm(qr, axis=-1, keepdims=True)
    qd = np.asarray(quat_mul(jnp.asarray(qe), jnp.asarray(qr * np.array([1.0, -1, -1, -1]))))
    w, z = qd[..., 0], qd[..., 3]
    psi = 2.0 * np.arctan2(z, w)
    psi = (psi + np.pi) % (2 * np.pi) - np.pi
    valid = np.isfinite(psi)
    if mask is not None:
        valid &= np.asarray(mask, bool)
    offset = 0.0
    if remove_heading_offset and valid.any():
        offset = float(np.arctan2(np.mean(np.sin(psi[valid])), np.mean(np.cos(psi[valid]))))
        res = (psi[valid] - offset + np.pi) % (2 * np.pi) - np.pi
        offset = offset + float(np.mean(res))
    head = np.abs((psi - offset + np.pi) % (2 * np.pi) - np.pi)
    incl = 2.0 * np.arccos(np.clip(np.sqrt(w * w + z * z), 0.0, 1.0))
    return head, incl, offset
