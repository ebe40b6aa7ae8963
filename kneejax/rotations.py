"""Rotation algebra: quaternions, direction cosine matrices, Rodrigues' formula (Eq. 8).

Conventions (see ``docs/CONVENTIONS.md``): quaternions are scalar-first ``(w, x, y, z)``, unit norm,
Hamilton product. An orientation quaternion ``q`` maps sensor-frame vectors into its world frame,
``v_W = q ⊗ (0, v_S) ⊗ q*``, and ``quat_to_matrix(q)`` is the DCM with the same meaning
(the paper's ``R_WS/S``). Every function broadcasts over leading axes and is safe to ``jit``,
``vmap`` and ``grad``: values *and* gradients stay finite at the singular points (zero rotation,
opposite vectors, arccos at +-1), using the double-``where`` trick where a branch would produce NaN.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

_EPS = 1e-12


def safe_norm(v: Float[ArrayLike, "... n"], axis: int = -1, keepdims: bool = False) -> Float[Array, "..."]:
    """Euclidean norm whose gradient is finite (zero) at ``v = 0``."""
    v = jnp.asarray(v)
    sq = jnp.sum(v * v, axis=axis, keepdims=keepdims)
    nonzero = sq > _EPS * _EPS
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)


def normalize(v: Float[ArrayLike, "... n"], axis: int = -1) -> Float[Array, "... n"]:
    """Unit vector along ``v``; returns ``v`` unchanged (zero) where ``|v| = 0``."""
    v = jnp.asarray(v)
    n = safe_norm(v, axis=axis, keepdims=True)
    return v / jnp.where(n > 0, n, 1.0)


def cross(a: Float[ArrayLike, "... 3"], b: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3"]:
    """Cross product written per element (cheaper for XLA than ``jnp.cross`` in fused loops)."""
    return jnp.stack(c_cross(split(a), split(b)), axis=-1)


def dot(a: Float[ArrayLike, "... n"], b: Float[ArrayLike, "... n"]) -> Float[Array, "..."]:
    """Inner product over the last axis."""
    return c_dot(split(a), split(b))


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
    return jnp.stack(c_quat_mul(split(p), split(q)), axis=-1)


def quat_conj(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 4"]:
    """Conjugate (the inverse of a unit quaternion): maps world back to sensor."""
    q = jnp.asarray(q)
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_normalize(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 4"]:
    """Unit quaternion along ``q``; the zero quaternion becomes the identity."""
    return jnp.stack(c_quat_normalize(split(q)), axis=-1)


def quat_identity(shape: tuple[int, ...] = (), dtype=jnp.float32) -> Float[Array, "... 4"]:
    """Identity quaternions of the given batch shape."""
    return jnp.zeros(shape + (4,), dtype=dtype).at[..., 0].set(1.0)


def quat_rotate(q: Float[ArrayLike, "... 4"], v: Float[ArrayLike, "... 3"]) -> Float[Array, "... 3"]:
    """Rotate ``v`` by unit ``q``: ``q ⊗ (0, v) ⊗ q*`` (sensor -> world for an orientation).

    Uses ``v + 2 w (u x v) + 2 u x (u x v)`` with ``q = (w, u)``.
    """
    out = c_quat_rotate(split(q), split(v))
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
    return jnp.stack(c_quat_from_rotvec(split(rv)), axis=-1)


def quat_to_rotvec(q: Float[ArrayLike, "... 4"]) -> Float[Array, "... 3"]:
    """Logarithm map: unit quaternion to rotation vector (rad), angle in [0, pi].

    Sign-invariant (``q`` and ``-q`` give the same vector); finite gradient at the identity.
    """
    return jnp.stack(c_quat_to_rotvec(split(q)), axis=-1)


def quat_angle(q: Float[ArrayLike, "... 4"]) -> Float[Array, "..."]:
    """Rotation angle of unit ``q`` in rad, in [0, pi] (sign-invariant)."""
    q = jnp.asarray(q)
    return 2.0 * atan2(safe_norm(q[..., 1:]), jnp.abs(q[..., 0]))


def quat_from_two_vectors(a: Float[ArrayLike, "... 3"], b: Float[ArrayLike, "... 3"]) -> Float[Array, "... 4"]:
    """The minimal rotation that carries direction ``a`` onto direction ``b`` (Eqs. 6-8).

    Eq. 6 gives the axis ``k = a x b``, Eq. 7 the angle ``theta = arccos(a . b)`` and Eq. 8
    Rodrigues' DCM; the same rotation as a quaternion needs no trigonometry:
    ``normalise(|a||b| + a . b, a x b)``. Where ``a`` and ``b`` are (nearly) opposite the minimal
    rotation is not unique: the half-turn is taken about the world vertical ``z`` made
    perpendicular to ``a`` (what two world frames that share the vertical need; ``x`` if ``a``
    itself is vertical). Finite in value and gradient everywhere.
    """
    a, b = jnp.broadcast_arrays(jnp.asarray(a), jnp.asarray(b))
    return jnp.stack(c_quat_from_two_vectors(split(a), split(b)), axis=-1)


def quat_slerp(p: Float[ArrayLike, "... 4"], q: Float[ArrayLike, "... 4"], t: Float[ArrayLike, "..."]) -> Float[Array, "... 4"]:
    """Spherical linear interpolation of unit quaternions from ``p`` (t = 0) to ``q`` (t = 1).

    Along the shorter arc, the same rotation as ``p ⊗ exp(t log(p* ⊗ q))``: interpolation on the
    rotation group (Case 2 of the paper), not element-wise on matrices. Finite gradients when
    ``p == q``.
    """
    p, q = jnp.broadcast_arrays(jnp.asarray(p), jnp.asarray(q))
    return jnp.stack(c_quat_slerp(split(p), split(q), jnp.asarray(t)), axis=-1)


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


# --------------------------------------------------------------------------- fast internals
# Component-wise ("structure of arrays") forms of the functions above, used by the estimator's hot
# path. A vector or quaternion is a tuple of equally shaped arrays (its components); nothing is
# stacked, so XLA keeps every per-sample quantity as its own contiguous array and never recomputes
# a shared intermediate once per output column (see docs/performance.md). Each helper computes
# exactly what its public counterpart computes (same formulas, same guards, same gradients).

_PI = 3.14159265358979323846
_PIO2 = 1.57079632679489661923
_PIO4 = 0.78539816339744830962


def split(x: Float[ArrayLike, "... n"]) -> tuple[Float[Array, "..."], ...]:
    """The components of the last axis as a tuple of arrays."""
    x = jnp.asarray(x)
    return tuple(x[..., i] for i in range(x.shape[-1]))


def _atan_unit(t):
    """``atan(t)`` for ``t`` in [0, 1], to a few ulp (Cephes ``atanf`` / ``atan``)."""
    if t.dtype == jnp.float64:
        big = t > 0.66
        x = jnp.where(big, (t - 1.0) / (t + 1.0), t)
        z = x * x
        p = ((((-8.750608600031904122785e-1 * z - 1.615753718733365076637e1) * z - 7.500855792314704667340e1) * z
              - 1.228866684490136173410e2) * z - 6.485021904942025371773e1)
        q = (((((z + 2.485846490142306297962e1) * z + 1.650270098316988542046e2) * z + 4.328810604912902668951e2) * z
              + 4.853903996359136964868e2) * z + 1.945506571482613964425e2)
        r = x + x * (z * p / q)
        return jnp.where(big, r + (_PIO4 + 0.5 * 6.123233995736765886130e-17), r)
    big = t > 0.4142135623730950
    x = jnp.where(big, (t - 1.0) / (t + 1.0), t)
    z = x * x
    r = (((8.05374449538e-2 * z - 1.38776856032e-1) * z + 1.99777106478e-1) * z - 3.33329491539e-1) * z * x + x
    return jnp.where(big, r + _PIO4, r)


@jax.custom_jvp
def atan2(y: Float[ArrayLike, "..."], x: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
    """``jnp.arctan2`` to a few ulp, from multiplications, one or two divisions and selects.

    XLA's CPU ``atan2`` costs about 27 ns per element (50x an addition); this vectorises. Same
    derivative as ``jnp.arctan2`` (exact, via ``custom_jvp``), same signed zeros and quadrants.
    """
    y, x = jnp.asarray(y), jnp.asarray(x)
    ax, ay = jnp.abs(x), jnp.abs(y)
    mx = jnp.maximum(ax, ay)
    mn = jnp.minimum(ax, ay)
    r = _atan_unit(mn / jnp.where(mx > 0, mx, 1.0))
    r = jnp.where(ay > ax, _PIO2 - r, r)
    r = jnp.where(jnp.signbit(x), _PI - r, r)
    return jnp.copysign(r, y)


@atan2.defjvp
def _atan2_jvp(primals, tangents):
    y, x = primals
    dy, dx = tangents
    r2 = x * x + y * y
    return atan2(y, x), (x * dy - y * dx) / r2


def c_dot(a, b):
    return sum(ai * bi for ai, bi in zip(a, b))


def c_cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def c_safe_norm(v):
    """:func:`safe_norm` of a component tuple."""
    sq = c_dot(v, v)
    nonzero = sq > _EPS * _EPS
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)


def c_normalize(v):
    n = c_safe_norm(v)
    inv = 1.0 / jnp.where(n > 0, n, 1.0)
    return tuple(c * inv for c in v)


def c_quat_mul(p, q):
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


def c_quat_conj(q):
    return (q[0], -q[1], -q[2], -q[3])


def c_quat_rotate(q, v):
    w, u = q[0], q[1:]
    t = tuple(2.0 * c for c in c_cross(u, v))
    ut = c_cross(u, t)
    return tuple(vi + w * ti + ci for vi, ti, ci in zip(v, t, ut))


def c_quat_normalize(q):
    n = c_safe_norm(q)
    ok = n > 0
    inv = 1.0 / jnp.where(ok, n, 1.0)
    return (jnp.where(ok, q[0] * inv, 1.0),) + tuple(jnp.where(ok, c * inv, 0.0) for c in q[1:])


def c_quat_from_two_vectors(a, b):
    """:func:`quat_from_two_vectors` (default fallback axis) of component tuples."""
    na = c_safe_norm(a)
    nb = c_safe_norm(b)
    nab = na * nb
    q = (nab + c_dot(a, b),) + c_cross(a, b)
    degenerate = c_safe_norm(q) < 1e-6 * jnp.maximum(nab, _EPS)
    ahat = c_normalize(a)
    ax, ay, az = ahat
    zero = jnp.zeros_like(ax)
    perp_z = (-az * ax, -az * ay, 1.0 - az * az)  # z - (z . ahat) ahat
    perp_x = (1.0 - ax * ax, -ax * ay, -ax * az)  # x - (x . ahat) ahat
    small = c_safe_norm(perp_z) < 1e-3
    half = c_normalize(tuple(jnp.where(small, px, pz) for px, pz in zip(perp_x, perp_z)))
    qn = c_quat_normalize(tuple(jnp.where(degenerate, 1.0, c) for c in q))
    return tuple(jnp.where(degenerate, h, c) for h, c in zip((zero,) + half, qn))


def c_quat_to_rotvec(q):
    """:func:`quat_to_rotvec` of a component tuple."""
    sgn = jnp.where(q[0] < 0, -1.0, 1.0)
    w = q[0] * sgn
    u = tuple(c * sgn for c in q[1:])
    s2 = c_dot(u, u)
    small = s2 < 1e-12
    s = jnp.sqrt(jnp.where(small, 1.0, s2))
    w_safe = jnp.where(small, w, 1.0)
    scale = jnp.where(small, 2.0 / w_safe * (1.0 - s2 / (3.0 * w * w)), 2.0 * atan2(s, w) / s)
    return tuple(scale * c for c in u)


def c_quat_from_rotvec(rv):
    """:func:`quat_from_rotvec` of a component tuple."""
    th2 = c_dot(rv, rv)
    small = th2 < 1e-8
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    sinc_half = jnp.where(small, 0.5 - th2 / 48.0, jnp.sin(0.5 * th) / th)
    cos_half = jnp.where(small, 1.0 - th2 / 8.0, jnp.cos(0.5 * th))
    return (cos_half,) + tuple(sinc_half * c for c in rv)


def _sin_cos_half_pi(x):
    """``(sin x, cos x)`` for ``x`` in [0, pi/2] by their Taylor series (error below 1 ulp there).

    XLA's CPU ``sin`` and ``cos`` cost 5-7 ns per element; these are multiply-adds that vectorise.
    """
    n_terms = 11 if x.dtype == jnp.float64 else 7
    x2 = x * x
    s = 1.0
    c = 1.0
    for k in range(n_terms, 0, -1):  # Horner: s = 1 - x2/(2*3) (1 - x2/(4*5) (...)), c likewise
        s = 1.0 - x2 / float((2 * k) * (2 * k + 1)) * s
        c = 1.0 - x2 / float((2 * k - 1) * (2 * k)) * c
    return x * s, c


def c_quat_slerp(p, q, t):
    """:func:`quat_slerp` of component tuples, for unit ``p`` and ``q``, without log and exp.

    With ``c = p . q`` (``q`` negated where ``c < 0``: the shorter arc), ``e = q - |c| p`` (the part
    of ``q`` orthogonal to ``p``, of length ``s = sin(phi)``) and ``phi = atan2(s, |c|)``,
    ``slerp = cos(t phi) p + (sin(t phi) / s) e``: the same rotation as
    ``p ⊗ exp(t log(p* ⊗ q))``, from one ``atan2``, one sine and one cosine (polynomials) and one
    division. Near ``s = 0`` the ratio is its series ``t / |c| (1 - (2 + t^2) s^2 / (6 c^2))``, so values
    and gradients stay finite when ``p == q``.
    """
    c = c_dot(p, q)
    sgn = jnp.where(c < 0, -1.0, 1.0)
    qs = tuple(sgn * x for x in q)
    ac = jnp.abs(c)
    e = tuple(x - ac * y for x, y in zip(qs, p))
    s = c_safe_norm(e)
    phi = atan2(s, ac)
    sn, cs = _sin_cos_half_pi(t * phi)
    small = s < 1e-3
    s_safe = jnp.where(small, 1.0, s)
    ac_safe = jnp.where(small, ac, 1.0)
    ratio = jnp.where(small, t / ac_safe * (1.0 - (2.0 + t * t) * s * s / (6.0 * ac_safe * ac_safe)), sn / s_safe)
    return tuple(cs * x + ratio * y for x, y in zip(p, e))
