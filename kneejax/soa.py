"""Rotation algebra on component tuples ("structure of arrays"): the estimator's hot path.

A vector or quaternion is a tuple of equally shaped arrays, its components (``(w, x, y, z)`` for
quaternions, scalar-first, Hamilton product, as in :mod:`kneejax.rotations`). Nothing is stacked,
so XLA keeps every per-sample quantity as its own contiguous array and never recomputes a shared
intermediate once per output column (docs/performance.md). Each function computes exactly what
its stacked counterpart in :mod:`kneejax.rotations` computes (same formulas, same guards, same
gradients); functions elsewhere that take or return component tuples carry a ``_soa`` suffix.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from ._numerics import eps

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

    XLA's CPU ``atan2`` is a scalar library call per element; this vectorises (docs/performance.md). Same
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


def dot(a, b):
    return sum(ai * bi for ai, bi in zip(a, b))


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def safe_norm(v):
    """:func:`kneejax.rotations.safe_norm` of a component tuple."""
    sq = dot(v, v)
    nonzero = sq > eps(sq.dtype) ** 4
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)


def normalize(v):
    n = safe_norm(v)
    inv = 1.0 / jnp.where(n > 0, n, 1.0)
    return tuple(c * inv for c in v)


def quat_mul(p, q):
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


def quat_conj(q):
    return (q[0], -q[1], -q[2], -q[3])


def quat_rotate(q, v):
    w, u = q[0], q[1:]
    t = tuple(2.0 * c for c in cross(u, v))
    ut = cross(u, t)
    return tuple(vi + w * ti + ci for vi, ti, ci in zip(v, t, ut))


def quat_normalize(q):
    n = safe_norm(q)
    ok = n > 0
    inv = 1.0 / jnp.where(ok, n, 1.0)
    return (jnp.where(ok, q[0] * inv, 1.0),) + tuple(jnp.where(ok, c * inv, 0.0) for c in q[1:])


def quat_from_two_vectors(a, b):
    """:func:`kneejax.rotations.quat_from_two_vectors` (default fallback axis) of component tuples."""
    ahat, bhat = normalize(a), normalize(b)
    # (1 + a.b, a x b) of the unit vectors, with 1 + a.b as |a + b|^2 / 2: near opposite vectors the
    # sum's small components are exact where 1 + a.b cancels (float32: a 0.01 deg error at 179.99 deg)
    h = tuple(x + y for x, y in zip(ahat, bhat))
    q = (0.5 * dot(h, h),) + cross(ahat, bhat)
    e = eps(h[0].dtype)
    degenerate = (safe_norm(q) < 8.0 * e) | (safe_norm(a) * safe_norm(b) <= 0.0)  # (anti)parallel to rounding, or a zero vector
    ax, ay, az = ahat
    zero = jnp.zeros_like(ax)
    perp_z = (-az * ax, -az * ay, 1.0 - az * az)  # z - (z . ahat) ahat
    perp_x = (1.0 - ax * ax, -ax * ay, -ax * az)  # x - (x . ahat) ahat
    small = safe_norm(perp_z) < 1e-3
    half = normalize(tuple(jnp.where(small, px, pz) for px, pz in zip(perp_x, perp_z)))
    qn = quat_normalize(tuple(jnp.where(degenerate, 1.0, c) for c in q))
    return tuple(jnp.where(degenerate, h, c) for h, c in zip((zero,) + half, qn))


def quat_to_rotvec(q):
    """:func:`kneejax.rotations.quat_to_rotvec` of a component tuple."""
    sgn = jnp.where(q[0] < 0, -1.0, 1.0)
    w = q[0] * sgn
    u = tuple(c * sgn for c in q[1:])
    s2 = dot(u, u)
    small = s2 < eps(s2.dtype) ** 0.5  # the series' error is O(s2^2)
    s = jnp.sqrt(jnp.where(small, 1.0, s2))
    w_safe = jnp.where(small, w, 1.0)
    scale = jnp.where(small, 2.0 / w_safe * (1.0 - s2 / (3.0 * w * w)), 2.0 * atan2(s, w) / s)
    return tuple(scale * c for c in u)


def quat_from_rotvec(rv):
    """:func:`kneejax.rotations.quat_from_rotvec` of a component tuple."""
    th2 = dot(rv, rv)
    small = th2 < eps(th2.dtype) ** 0.5  # the series' error is O(th2^2)
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    sinc_half = jnp.where(small, 0.5 - th2 / 48.0, jnp.sin(0.5 * th) / th)
    cos_half = jnp.where(small, 1.0 - th2 / 8.0, jnp.cos(0.5 * th))
    return (cos_half,) + tuple(sinc_half * c for c in rv)


def _sin_cos_half_pi(x):
    """``(sin x, cos x)`` for ``x`` in [0, pi/2] by their Taylor series (error below 1 ulp there).

    XLA's CPU ``sin`` and ``cos`` are scalar library calls; these are multiply-adds that vectorise.
    """
    n_terms = 11 if x.dtype == jnp.float64 else 7
    x2 = x * x
    s = 1.0
    c = 1.0
    for k in range(n_terms, 0, -1):  # Horner: s = 1 - x2/(2*3) (1 - x2/(4*5) (...)), c likewise
        s = 1.0 - x2 / float((2 * k) * (2 * k + 1)) * s
        c = 1.0 - x2 / float((2 * k - 1) * (2 * k)) * c
    return x * s, c


def quat_slerp(p, q, t):
    """:func:`kneejax.rotations.quat_slerp` of component tuples, for unit ``p`` and ``q``, without log and exp.

    With ``c = p . q`` (``q`` negated where ``c < 0``: the shorter arc), ``e = q - |c| p`` (the part
    of ``q`` orthogonal to ``p``, of length ``s = sin(phi)``) and ``phi = atan2(s, |c|)``,
    ``slerp = cos(t phi) p + (sin(t phi) / s) e``: the same rotation as
    ``p ⊗ exp(t log(p* ⊗ q))``, from one ``atan2``, one sine and one cosine (polynomials) and one
    division. Near ``s = 0`` the ratio is its series ``t / |c| (1 - (2 + t^2) s^2 / (6 c^2))``, so values
    and gradients stay finite when ``p == q``.
    """
    c = dot(p, q)
    sgn = jnp.where(c < 0, -1.0, 1.0)
    qs = tuple(sgn * x for x in q)
    ac = jnp.abs(c)
    e = tuple(x - ac * y for x, y in zip(qs, p))
    s = safe_norm(e)
    phi = atan2(s, ac)
    sn, cs = _sin_cos_half_pi(t * phi)
    small = s < eps(s.dtype) ** 0.25  # the series' error is O(s^4)
    s_safe = jnp.where(small, 1.0, s)
    ac_safe = jnp.where(small, ac, 1.0)
    ratio = jnp.where(small, t / ac_safe * (1.0 - (2.0 + t * t) * s * s / (6.0 * ac_safe * ac_safe)), sn / s_safe)
    return tuple(cs * x + ratio * y for x, y in zip(p, e))
