"""The world-frame correction ``C_WT/WS``: Eqs. 6-8 at update times, Case 2 in between.

``C_WT/WS`` maps vectors from the shank IMU's world frame ``F_WS`` into the thigh IMU's world frame
``F_WT``. At an update sample (the knee acts as a hinge) the two world frames are re-aligned by the
rotation that carries the shank's hinge axis onto the thigh's (Eqs. 6-8); between updates the
correction is interpolated on the rotation group (Case 2), and held before the first and after the
last update.

How Eqs. 6-8 are applied (``Params.correction``):

* ``"paper"`` (default). One pair of vectors fixes a rotation only up to a turn about them, and
  Eqs. 6-8 pick the minimal rotation, i.e. assume that turn is zero. For two world frames that
  share the vertical and differ by a heading ``psi`` (plus a small tilt), that assumption errs by a
  turn about the hinge of about ``2 e tan(psi / 2)`` (hinge elevation ``e``): 3.7 deg of FE at
  ``psi = 150`` deg and ``e = 0.5`` deg. So the heading is aligned first, by the rotation about the
  vertical that turns the horizontal projection of ``R_WS/S n_S`` onto that of ``R_WT/T n_T``
  (exact for any hinge elevation and well-conditioned at any heading offset, 180 deg included),
  and Eqs. 6-8 then remove what remains, the small tilt between the frames:
  ``C = R(H a -> b) H`` with ``a = R_WS/S n_S``, ``b = R_WT/T n_T``, ``H`` the heading rotation,
  ``R`` the minimal rotation. Where the frames differ by heading only this is exact; otherwise its
  error is bounded by the tilt between the frames. Where the paper's magnetometer-aligned frames
  have small heading offsets the two readings coincide.
* ``"absolute"``: Eqs. 6-8 literally, ``C = R(a -> b)``. Kept for comparison (its failure at
  large heading offsets with a tilted hinge is one of the failure modes the variants address).

Case 2 consumes update *weights* ``w`` in [0, 1] through three linear recurrences that share the
coefficient ``1 - w``:

* ``P_t = w_t c_t + (1 - w_t) P_{t-1}``: the correction of the last update (hard path) or a
  weighted average of recent updates (soft path), run forward; ``N_t`` the same run backward;
* ``h_t = w_t + (1 - w_t) h_{t-1}``: whether a previous update exists (its weight);
* ``tau_t = (1 - w_t)(tau_{t-1} + 1)``: samples since the last update.

With 0/1 weights these are exactly "previous update", "next update" and the sample distances to
them, and ``C_t = slerp(P_t, N_t, tau_p / (tau_p + tau_n))`` is the paper's interpolation. Each
recurrence is evaluated by ``jax.lax.associative_scan`` (no Python loop, O(log N) depth), and the
whole stage is differentiable in the weights.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .rotations import normalize, quat_from_two_vectors, quat_mul, quat_normalize, quat_rotate, quat_slerp, safe_norm


class Interpolation(eqx.Module):
    """The interpolated correction and its bookkeeping (for diagnostics and plots)."""

    correction: Float[Array, "N 4"]  # C_WT/WS as unit quaternions
    since_update: Float[Array, " N"]  # samples since the previous update (tau_p)
    until_update: Float[Array, " N"]  # samples until the next update (tau_n)


def hinge_axes_in_world(
    thigh_quat: Float[Array, "N 4"],
    shank_quat: Float[Array, "N 4"],
    n_thigh: Float[Array, "3"],
    n_shank: Float[Array, "3"],
) -> tuple[Float[Array, "N 3"], Float[Array, "N 3"]]:
    """``(R_WS/S n_S, R_WT/T n_T)``: the shank hinge axis in ``F_WS`` and the thigh's in ``F_WT``."""
    return quat_rotate(shank_quat, n_shank), quat_rotate(thigh_quat, n_thigh)


def hinge_correction(
    thigh_quat: Float[Array, "N 4"],
    shank_quat: Float[Array, "N 4"],
    n_thigh: Float[Array, "3"],
    n_shank: Float[Array, "3"],
) -> Float[Array, "N 4"]:
    """Eqs. 6-8 at every sample: the minimal rotation from ``R_WS/S n_S`` onto ``R_WT/T n_T``.

    Eq. 6's axis ``k`` and Eq. 7's angle ``theta`` define Rodrigues' DCM (Eq. 8); its quaternion
    ``normalise(1 + a . b, a x b)`` needs no trigonometry (:func:`quat_from_two_vectors`), is exact
    when the axes already agree, and takes the half-turn about the shared vertical when they are
    opposite.

    Args:
        thigh_quat: ``q_WT/T``, thigh sensor -> thigh world.
        shank_quat: ``q_WS/S``, shank sensor -> shank world.
        n_thigh, n_shank: unit hinge axes in the thigh / shank sensor frames.

    Returns:
        ``C_WT/WS`` per sample as unit quaternions (shank world -> thigh world).
    """
    return quat_from_two_vectors(*hinge_axes_in_world(thigh_quat, shank_quat, n_thigh, n_shank))


def heading_alignment(a: Float[Array, "... 3"], b: Float[Array, "... 3"]) -> Float[Array, "... 4"]:
    """The rotation about the vertical that turns the horizontal projection of ``a`` onto ``b``'s.

    Well-conditioned at any heading difference; the identity where either axis is vertical
    (no heading information).
    """
    pa = a * jnp.array([1.0, 1.0, 0.0], dtype=a.dtype)
    pb = b * jnp.array([1.0, 1.0, 0.0], dtype=b.dtype)
    ok = (safe_norm(pa) > 1e-3) & (safe_norm(pb) > 1e-3)
    q = quat_from_two_vectors(jnp.where(ok[..., None], pa, pb), pb)
    return jnp.where(ok[..., None], q, jnp.zeros_like(q).at[..., 0].set(1.0))


def realign(base: Float[Array, "... 4"], a: Float[Array, "... 3"], b: Float[Array, "... 3"]) -> Float[Array, "... 4"]:
    """Eqs. 6-8 on what ``base`` leaves: ``R(base a -> b) base`` (``R`` the minimal rotation)."""
    return quat_mul(quat_from_two_vectors(quat_rotate(base, a), b), base)


def aligned_correction(a: Float[Array, "... 3"], b: Float[Array, "... 3"]) -> Float[Array, "... 4"]:
    """The ``"paper"`` correction ``C_WT/WS`` at each sample: heading alignment, then Eqs. 6-8.

    Args:
        a: ``R_WS/S n_S``, the shank hinge axis in the shank world frame.
        b: ``R_WT/T n_T``, the thigh hinge axis in the thigh world frame.

    Returns:
        Unit quaternions (shank world -> thigh world) that carry ``a`` onto ``b``; exact when the
        frames differ by a heading only, whatever the heading and the hinge elevation.
    """
    return realign(heading_alignment(a, b), a, b)


def _linear_recurrence(a: Float[Array, " N"], b: Float[Array, "N k"], reverse: bool) -> Float[Array, "N k"]:
    """``x_t = a_t x_{t-1} + b_t`` with ``x_{-1} = 0`` (or run from the end when ``reverse``)."""

    def combine(left, right):
        a_l, b_l = left
        a_r, b_r = right
        return a_l * a_r, a_r[..., None] * b_l + b_r

    _, x = jax.lax.associative_scan(combine, (a, b), reverse=reverse)
    return x


def interpolate_corrections(
    measured: Float[Array, "N 4"],
    weight: Float[Array, " N"],
) -> Interpolation:
    """Case 2: corrections between updates, interpolated on the rotation group.

    Args:
        measured: ``C_WT/WS`` from Eqs. 6-8 at every sample (only used where ``weight > 0``).
        weight: update weight per sample in [0, 1]; 0/1 on the hard path; 0 on padding.

    Returns:
        The correction at every sample: equal to ``measured`` at hard updates, the slerp between
        the neighbouring updates in between, held before the first and after the last update,
        and the identity if there is no update at all.
    """
    w = weight.astype(measured.dtype)
    keep = 1.0 - w
    # channels: quaternion (4), existence weight h (1), distance tau (1)
    b = jnp.concatenate([w[:, None] * measured, w[:, None], keep[:, None]], axis=-1)
    fwd = _linear_recurrence(keep, b, reverse=False)
    bwd = _linear_recurrence(keep, b, reverse=True)
    p, h_p, tau_p = fwd[:, :4], fwd[:, 4], fwd[:, 5]
    n, h_n, tau_n = bwd[:, :4], bwd[:, 4], bwd[:, 5]
    # fraction towards the next update; 1 when there is none before, 0 when there is none after
    num = h_n * tau_p
    den = num + h_p * tau_n
    frac = jnp.where(den > 0, num / jnp.where(den > 0, den, 1.0), 0.0)
    c = quat_slerp(quat_normalize(p), quat_normalize(n), frac)
    return Interpolation(correction=c, since_update=tau_p, until_update=tau_n)
