"""Rotation algebra: quaternions, direction cosine matrices, Rodrigues' formula (Eq. 8).

Conventions (see ``docs/CONVENTIONS.md``): quaternions are scalar-first ``(w, x, y, z)``, unit norm,
Hamilton product. An orientation quaternion ``q`` maps sensor-frame vectors into its world frame,
``v_W = q ⊗ (0, v_S) ⊗ q*``, and ``quat_to_matrix(q)`` is the DCM with the same meaning
(the paper's ``R_WS/S``). Every function broadcasts over leading axes and is safe to ``jit``,
``vmap`` and ``grad``: values *and* gradients stay finite at the singular points (zero rotation,
opposite vectors, arccos at +-1), using the double-``where`` trick where a branch would produce NaN.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from . import soa
from ._numerics import eps
from .soa import atan2, split  # noqa: F401  (re-exported: the array forms use them too)


def safe_norm(v: Float[ArrayLike, "... n"], axis: int = -1, keepdims: bool = False) -> Float[Array, "..."]:
    """Euclidean norm whose gradient is finite (zero) at ``v = 0``."""
    v = jnp.asarray(v)
    sq = jnp.sum(v * v, axis=axis, keepdims=keepdims)
    nonzero = sq > eps(sq.dtype) ** 4
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)


def normalize(v: Float[ArrayLike, "... n"], axis: int = -1) -> Float[Array, "... n"]:
    """Unit vector along ``v``; returns ``v`` unchanged (zero) where ``|v| = 0``."""
    v = jnp.asarray(v)
    n = safe_norm(v, axis=axis, keepdims=True)
    return v / jnp.where(n > 0, n, 1.0)


def cross(a: Float[ArrayLike, "... 3"], b: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3"]:
    """Cross product written per element (cheaper for XLA than ``jnp.cross`` in fused loops)."""
    return jnp.stack(soa.cross(split(a), split(b)), axis=-1)


def dot(a: Float[ArrayLike, "... n"], b: Float[ArrayLike, "... n"]) -> Float[Array, "..."]:
    """Inner product over the last axis."""
    return soa.dot(split(a), split(b))


def angle_between(a: Float[ArrayLike, "... 3"], b: Float[ArrayLike, "... 3"]) -> Float[Array, "..."]:
    """Angle in rad between two (not necessarily unit) vectors, in [0, pi].

    ``atan2(|a x b|, a . b)`` instead of ``arccos`` of the normalised dot product: accurate near 0
    and pi, with finite gradients there (the arccos of Eqs. 7 and 11 has an infinite derivative at
    +-1).
    """
    return atan2(safe_norm(cross(a, b)), dot(a, b))


# --------------------------------------------------------------------------- quaternions
def quat_mul(p: Float[ArrayLike, "... 4"], q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 4"]:
    """Hamilton product ``p ⊗ q`` (apply ``q`` first, then ``p``)."""
    return jnp.stack(soa.quat_mul(split(p), split(q)), axis=-1)


def quat_conj(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 4"]:
    """Conjugate (the inverse of a unit quaternion): maps world back to sensor."""
    q = jnp.asarray(q)
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_normalize(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 4"]:
    """Unit quaternion along ``q``; the zero quaternion becomes the identity."""
    return jnp.stack(soa.quat_normalize(split(q)), axis=-1)


def quat_rotate(q: Float[ArrayLike, "... 4"], v: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3"]:
    """Rotate ``v`` by unit ``q``: ``q ⊗ (0, v) ⊗ q*`` (sensor -> world for an orientation).

    Uses ``v + 2 w (u x v) + 2 u x (u x v)`` with ``q = (w, u)``.
    """
    out = soa.quat_rotate(split(q), split(v))
    return jnp.stack(jnp.broadcast_arrays(*out), axis=-1)


def quat_to_matrix(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 3 3"]:
    """DCM of unit ``q``: ``R @ v == quat_rotate(q, v)`` (the paper's ``R_W/S``)."""
    q = jnp.asarray(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r10 = 2 * (x * y + w * z)
    r11 = 1 - 2 * (x * x + z * z)
    r12 = 2 * (y * z - w * x)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    return jnp.stack(
        [jnp.stack([r00, r01, r02], -1), jnp.stack([r10, r11, r12], -1), jnp.stack([r20, r21, r22], -1)],
        axis=-2,
    )


def matrix_to_quat(R: Float[ArrayLike, "... 3 3"]) -> Float[Array, "... 4"]:
    """Unit quaternion (w >= 0) of a rotation matrix, by Shepperd's method.

    All four candidate forms are computed and the best-conditioned one selected, so the result is
    accurate for every rotation, including half-turns.
    """
    R = jnp.asarray(R)
    r00, r11, r22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = r00 + r11 + r22
    cand = jnp.stack(
        [
            jnp.stack([1 + tr, R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1),
            jnp.stack([R[..., 2, 1] - R[..., 1, 2], 1 + 2 * r00 - tr, R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0]], -1),
            jnp.stack([R[..., 0, 2] - R[..., 2, 0], R[..., 0, 1] + R[..., 1, 0], 1 + 2 * r11 - tr, R[..., 1, 2] + R[..., 2, 1]], -1),
            jnp.stack([R[..., 1, 0] - R[..., 0, 1], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1], 1 + 2 * r22 - tr], -1),
        ],
        axis=-2,
    )
    pivot = jnp.stack([tr, r00, r11, r22], -1)
    idx = jnp.argmax(pivot, axis=-1)
    q = jnp.take_along_axis(cand, idx[..., None, None], axis=-2)[..., 0, :]
    q = quat_normalize(q)
    return q * jnp.where(q[..., :1] < 0, -1.0, 1.0)


def quat_from_axis_angle(axis: Float[ArrayLike, "... 3"], angle: Float[ArrayLike, "..."]) -> Float[Array, "... 4"]:
    """Rotation by ``angle`` (rad, right-handed) about the unit ``axis``."""
    axis = jnp.asarray(axis)
    half = 0.5 * jnp.asarray(angle)[..., None]
    return jnp.concatenate([jnp.cos(half), jnp.sin(half) * axis], axis=-1)


def quat_from_rotvec(rv: Float[ArrayLike, "... 3"]) -> Float[Array, "... 4"]:
    """Exponential map: rotation vector (axis * angle, rad) to unit quaternion.

    ``sin(|r|/2)/|r|`` is evaluated by its Taylor series near zero, so the gradient at ``r = 0``
    is finite and exact.
    """
    return jnp.stack(soa.quat_from_rotvec(split(rv)), axis=-1)


def quat_to_rotvec(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 3"]:
    """Logarithm map: unit quaternion to rotation vector (rad), angle in [0, pi].

    Sign-invariant (``q`` and ``-q`` give the same vector); finite gradient at the identity.
    """
    return jnp.stack(soa.quat_to_rotvec(split(q)), axis=-1)


def quat_angle(q: Float[ArrayLike, "... 4"]) -> Float[Array, "..."]:
    """Rotation angle of unit ``q`` in rad, in [0, pi] (sign-invariant)."""
    q = jnp.asarray(q)
    return 2.0 * atan2(safe_norm(q[..., 1:]), jnp.abs(q[..., 0]))


def quat_from_two_vectors(a: Float[ArrayLike, "... 3"], b: Float[ArrayLike, "... 3"]) -> Float[Array, "... 4"]:
    """The minimal rotation that carries direction ``a`` onto direction ``b`` (Eqs. 6-8).

    Eq. 6 gives the axis ``k = a x b``, Eq. 7 the angle ``theta = arccos(a . b)`` and Eq. 8
    Rodrigues' DCM; the same rotation as a quaternion needs no trigonometry:
    ``normalise(1 + a . b, a x b)`` of the unit vectors, with ``1 + a . b`` computed as
    ``|a + b|^2 / 2`` (exact where the vectors are nearly opposite and ``1 + a . b`` cancels).
    Where ``a`` and ``b`` are (anti)parallel to rounding the minimal rotation is not unique: the
    half-turn is taken about the world vertical ``z`` made perpendicular to ``a`` (what two world
    frames that share the vertical need; ``x`` if ``a`` itself is vertical). Finite in value and
    gradient everywhere.
    """
    a, b = jnp.broadcast_arrays(jnp.asarray(a), jnp.asarray(b))
    return jnp.stack(soa.quat_from_two_vectors(split(a), split(b)), axis=-1)


def quat_slerp(p: Float[ArrayLike, "... 4"], q: Float[ArrayLike, "... 4"], t: Float[ArrayLike, "..."]) -> Float[Array, "... 4"]:
    """Spherical linear interpolation of unit quaternions from ``p`` (t = 0) to ``q`` (t = 1).

    Along the shorter arc, the same rotation as ``p ⊗ exp(t log(p* ⊗ q))``: interpolation on the
    rotation group (Case 2 of the paper), not element-wise on matrices. Finite gradients when
    ``p == q``.
    """
    p, q = jnp.broadcast_arrays(jnp.asarray(p), jnp.asarray(q))
    return jnp.stack(soa.quat_slerp(split(p), split(q), jnp.asarray(t)), axis=-1)


# --------------------------------------------------------------------------- matrices
def skew(k: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3 3"]:
    """Skew-symmetric matrix ``K`` with ``K @ v == k x v`` (the paper's tilde-k)."""
    k = jnp.asarray(k)
    z = jnp.zeros_like(k[..., 0])
    return jnp.stack(
        [
            jnp.stack([z, -k[..., 2], k[..., 1]], -1),
            jnp.stack([k[..., 2], z, -k[..., 0]], -1),
            jnp.stack([-k[..., 1], k[..., 0], z], -1),
        ],
        axis=-2,
    )


def rodrigues(k: Float[ArrayLike, "... 3"], theta: Float[ArrayLike, "..."]) -> Float[Array, "... 3 3"]:
    """Eq. 8: ``C = I + sin(theta) K + (1 - cos(theta)) K^2`` for a unit axis ``k``."""
    K = skew(k)
    th = jnp.asarray(theta)[..., None, None]
    eye = jnp.eye(3, dtype=K.dtype)
    return eye + jnp.sin(th) * K + (1.0 - jnp.cos(th)) * (K @ K)


def _elementary(angle: Float[ArrayLike, "..."], i: int, j: int) -> Float[Array, "... 3 3"]:
    angle = jnp.asarray(angle)
    c, s = jnp.cos(angle), jnp.sin(angle)
    k = 3 - i - j
    rows = [[None] * 3 for _ in range(3)]
    one, zero = jnp.ones_like(c), jnp.zeros_like(c)
    rows[k][k] = one
    rows[i][i] = c
    rows[j][j] = c
    rows[i][j] = -s
    rows[j][i] = s
    for a in range(3):
        for b in range(3):
            if rows[a][b] is None:
                rows[a][b] = zero
    return jnp.stack([jnp.stack(r, -1) for r in rows], axis=-2)


def rot_x(angle: Float[ArrayLike, "..."]) -> Float[Array, "... 3 3"]:
    """Right-handed rotation matrix about x by ``angle`` rad."""
    return _elementary(angle, 1, 2)


def rot_y(angle: Float[ArrayLike, "..."]) -> Float[Array, "... 3 3"]:
    """Right-handed rotation matrix about y by ``angle`` rad."""
    return _elementary(angle, 2, 0)


def rot_z(angle: Float[ArrayLike, "..."]) -> Float[Array, "... 3 3"]:
    """Right-handed rotation matrix about z by ``angle`` rad."""
    return _elementary(angle, 0, 1)
