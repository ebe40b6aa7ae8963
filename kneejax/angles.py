"""Eq. 9 (and Eq. 5): the shank-to-thigh anatomical rotation, and its FE / IE / AA decomposition.

``R_AT/AS = R_AT/T R_T/WT C_WT/WS R_WS/S R_S/AS`` (Eq. 9); with ``C = I`` it is Eq. 5. It maps
shank-anatomical coordinates into thigh-anatomical coordinates and is decomposed as
``R_AT/AS = Rx(FE) Rz(IE) Ry(AA)``: the knee analog's serial chain applies AA first, IE second, FE
last (Section 2.3). With ``r_ij`` the elements of ``R_AT/AS``::

    r01 = -sin(IE)               -> IE = atan2(-r01, sqrt(r11^2 + r21^2))
    r21 / r11 = tan(FE)          -> FE = atan2(r21, r11)
    r02 / r00 = tan(AA)          -> AA = atan2(r02, r00)

IE is computed with ``atan2`` rather than ``arcsin`` so that its gradient stays finite at +-90 deg
(gimbal lock), where FE and AA are individually undefined; :func:`safe_atan2` keeps their
gradients finite there too.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from . import soa
from ._numerics import eps
from .soa import atan2, split


def safe_atan2(y: Float[Array, "..."], x: Float[Array, "..."]) -> Float[Array, "..."]:
    """``atan2(y, x)`` with a finite gradient at ``x = y = 0`` (value 0 there)."""
    zero = (x * x + y * y) < eps(jnp.result_type(x, y)) ** 4
    return jnp.where(zero, 0.0, atan2(jnp.where(zero, 0.0, y), jnp.where(zero, 1.0, x)))


def safe_sqrt(x: Float[Array, "..."]) -> Float[Array, "..."]:
    """``sqrt(max(x, 0))`` with a finite gradient at 0."""
    pos = x > eps(jnp.result_type(x)) ** 4
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def knee_rotation(
    thigh_quat: Float[Array, "N 4"],
    shank_quat: Float[Array, "N 4"],
    q_at_t: Float[Array, "4"],
    q_as_s: Float[Array, "4"],
    correction: Float[Array, "N 4"] | None,
) -> Float[Array, "N 4"]:
    """Eq. 9 as a quaternion: ``q_AT/AS = q_AT/T ⊗ q_WT/T* ⊗ C_WT/WS ⊗ q_WS/S ⊗ q_AS/S*``.

    Args:
        thigh_quat, shank_quat: ``q_WT/T`` and ``q_WS/S`` (sensor -> own world).
        q_at_t, q_as_s: constant anatomical frames ``q_AT/T``, ``q_AS/S`` (sensor -> anatomical
            coordinates; the quaternions of Eqs. 3-4's DCMs).
        correction: ``C_WT/WS`` per sample, or ``None`` for Eq. 5 (no correction).
    """
    q = knee_rotation_soa(split(thigh_quat), split(shank_quat), split(q_at_t), split(q_as_s),
                        None if correction is None else split(correction))
    return jnp.stack(q, axis=-1)


def knee_rotation_soa(thigh_quat, shank_quat, q_at_t, q_as_s, correction):
    """:func:`knee_rotation` on component tuples (the estimator's hot path; nothing stacked)."""
    shank_in_ws = soa.quat_mul(shank_quat, soa.quat_conj(q_as_s))  # AS -> WS
    if correction is not None:
        shank_in_ws = soa.quat_mul(correction, shank_in_ws)  # AS -> WT
    thigh_anat = soa.quat_mul(q_at_t, soa.quat_conj(thigh_quat))  # WT -> AT
    return soa.quat_mul(thigh_anat, shank_in_ws)


def decompose_xzy(q: Float[Array, "*N 4"]) -> tuple[Float[Array, " *N"], Float[Array, " *N"], Float[Array, " *N"]]:
    """FE, IE, AA in rad from ``q_AT/AS`` with ``R = Rx(FE) Rz(IE) Ry(AA)``.

    Only the five needed DCM elements are formed. Returned as three separate arrays: stacking them
    inside a jitted function makes XLA recompute the whole per-sample chain for each column.
    """
    return decompose_xzy_soa(split(q))


def decompose_xzy_soa(q):
    """:func:`decompose_xzy` of a component tuple ``(w, x, y, z)``."""
    w, x, y, z = q
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r11 = 1 - 2 * (x * x + z * z)
    r21 = 2 * (y * z + w * x)
    fe = safe_atan2(r21, r11)
    ie = safe_atan2(-r01, safe_sqrt(r11 * r11 + r21 * r21))
    aa = safe_atan2(r02, r00)
    return fe, ie, aa


#: the knees :func:`knee_signs` knows
KNEES = ("right", "left")


def knee_signs(knee: str) -> tuple[float, float, float]:
    """Signs for ``[FE, IE, AA]`` that give clinical angles for a ``"right"`` or ``"left"`` knee.

    The anatomical frames put ``X`` (the hinge, signed so that flexion is positive) to the body's
    left on either leg and ``Z`` up, so the computed angles are right-knee angles: positive IE is
    internal rotation and positive AA abduction on a right knee, external rotation and adduction
    on a left one (docs/CONVENTIONS.md). For a left knee IE and AA are negated; FE never is.
    """
    if knee not in KNEES:
        raise ValueError(f"knee must be one of {KNEES}, not {knee!r}")
    return (1.0, 1.0, 1.0) if knee == "right" else (1.0, -1.0, -1.0)
