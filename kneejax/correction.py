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
* ``"heading"`` (:func:`heading_correction_c`): the heading rotation ``H`` alone, no tilt term.
* ``"windowed"`` (:func:`smoothed_correction_c`): the ``"paper"`` corrections averaged over a
  two-sided exponential window of update samples (``Params.window_s``), weighted by the update
  weights, projected back onto a heading plus a small tilt.
* ``"robust"``: the ``"paper"`` correction, with the stationary-case rate condition of
  :mod:`kneejax.criteria` switched on (``docs/corrections.md``).

Case 2 consumes update *weights* ``w`` in [0, 1] through three linear recurrences that share the
coefficient ``1 - w``:

* ``P_t = w_t c_t + (1 - w_t) P_{t-1}``: the correction of the last update (hard path) or a
  weighted average of recent updates (soft path), run forward; ``N_t`` the same run backward;
* ``h_t = w_t + (1 - w_t) h_{t-1}``: whether a previous update exists (its weight);
* ``tau_t = (1 - w_t)(tau_{t-1} + 1)``: samples since the last update.

With 0/1 weights these are exactly "previous update", "next update" and the sample distances to
them, and ``C_t = slerp(P_t, N_t, tau_p / (tau_p + tau_n))`` is the paper's interpolation. All
recurrences run in one two-level scan (:func:`_linear_recurrences`: a sequential ``lax.scan`` over
the position within chunks of about ``sqrt(N)`` samples, vectorised over the chunks, then one over
the chunks), and the whole stage is differentiable in the weights. A long recording can be
processed in pieces with the same result: :func:`case2_summary` gives a piece's effect on the
recurrences, :class:`Case2State` chains the summaries into the exact states at the borders, and
:func:`interpolate_corrections_c` takes them as ``before`` / ``after``
(:func:`kneejax.pipeline.estimate_long`).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._xla import stage
from .rotations import (
    c_quat_from_rotvec,
    c_quat_from_two_vectors,
    c_quat_mul,
    c_quat_normalize,
    c_quat_rotate,
    c_quat_slerp,
    c_safe_norm,
    split,
)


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
    a, b = hinge_axes_in_world_c(split(thigh_quat), split(shank_quat), split(n_thigh), split(n_shank))
    return jnp.stack(a, axis=-1), jnp.stack(b, axis=-1)


def hinge_axes_in_world_c(thigh_quat, shank_quat, n_thigh, n_shank):
    """:func:`hinge_axes_in_world` on component tuples (the estimator's hot path)."""
    return c_quat_rotate(shank_quat, n_shank), c_quat_rotate(thigh_quat, n_thigh)


def heading_alignment(a: Float[Array, "... 3"], b: Float[Array, "... 3"]) -> Float[Array, "... 4"]:
    """The rotation about the vertical that turns the horizontal projection of ``a`` onto ``b``'s.

    Well-conditioned at any heading difference (the half-turn at exactly 180 deg); the identity
    where either axis is vertical (no heading information).
    """
    cw, cz = _heading_c(split(a), split(b))
    zero = jnp.zeros_like(cw)
    return jnp.stack([cw, zero, zero, cz], axis=-1)


def _heading_c(a, b):
    """:func:`heading_alignment` as ``(w, z)`` of the quaternion ``(w, 0, 0, z)``, component tuples.

    With ``d`` and ``x`` the dot and cross products of the horizontal projections (lengths
    ``n_a``, ``n_b``; heading ``psi`` between them), ``(n_a n_b + d, x)`` and ``(x, n_a n_b - d)``
    both point along ``(cos psi/2, sin psi/2)`` (the second up to its sign, the same rotation); the
    first loses every digit to cancellation near ``psi = 180`` deg (in float32, 0.6 deg of heading
    noise 1e-5 rad from it), the second near 0, so each is used where it is exact (``d >= 0`` /
    ``d < 0``): at least ``n_a n_b`` long, no degenerate case at 180 deg.
    """
    ax, ay, _ = a
    bx, by, _ = b
    na = c_safe_norm((ax, ay))
    nb = c_safe_norm((bx, by))
    ok = (na > 1e-3) & (nb > 1e-3)
    sx, sy, ns = jnp.where(ok, ax, bx), jnp.where(ok, ay, by), jnp.where(ok, na, nb)
    nab = ns * nb
    d = sx * bx + sy * by
    x = sx * by - sy * bx
    near = d >= 0
    hw = jnp.where(near, nab + d, x)
    hz = jnp.where(near, x, nab - d)
    inv = 1.0 / jnp.where(ok, c_safe_norm((hw, hz)), 1.0)
    cw = jnp.where(ok, hw * inv, 1.0)
    cz = jnp.where(ok, hz * inv, 0.0)
    return cw, cz


def aligned_correction(a: Float[Array, "... 3"], b: Float[Array, "... 3"]) -> Float[Array, "... 4"]:
    """The ``"paper"`` correction ``C_WT/WS`` at each sample: heading alignment, then Eqs. 6-8.

    Args:
        a: ``R_WS/S n_S``, the shank hinge axis in the shank world frame.
        b: ``R_WT/T n_T``, the thigh hinge axis in the thigh world frame.

    Returns:
        Unit quaternions (shank world -> thigh world) that carry ``a`` onto ``b``; exact when the
        frames differ by a heading only, whatever the heading and the hinge elevation.
    """
    return jnp.stack(aligned_correction_c(split(a), split(b)), axis=-1)


def aligned_correction_c(a, b):
    """:func:`aligned_correction` on component tuples, with the heading rotation kept planar.

    The heading alignment ``H = (c, 0, 0, s)`` (a turn about z, :func:`_heading_c`) turns ``a`` in
    the plane, and ``R(H a -> b) H`` is multiplied out with the zero components of ``H`` dropped
    (XLA keeps multiplications by zero).
    """
    ax, ay, az = a
    cw, cz = _heading_c(a, b)
    # turn a by H about z, then the minimal rotation onto b (Eqs. 6-8), composed with H
    c2, s2, cs = cw * cw, cz * cz, cw * cz
    ha = ((c2 - s2) * ax - 2.0 * cs * ay, 2.0 * cs * ax + (c2 - s2) * ay, az)
    rw, rx, ry, rz = c_quat_from_two_vectors(ha, b)
    return (rw * cw - rz * cz, rx * cw + ry * cz, ry * cw - rx * cz, rw * cz + rz * cw)


def continuous_signs_c(measured, ref=None):
    """The per-sample corrections with their signs chained: each ``c_t`` in ``c_{t-1}``'s hemisphere.

    ``q`` and ``-q`` are one rotation, and a measured correction comes with the sign of its
    construction: the heading alignment's ``w >= 0`` (:func:`_heading_c`) flips the sign of ``z``
    as the heading offset between the world frames crosses 180 deg. Case 2's soft path averages
    the quaternions of neighbouring updates (its recurrences are linear), where opposite signs
    cancel; chained, neighbouring samples lie in one hemisphere. ``c_t`` is negated where
    ``c_t . c_{t-1} < 0`` (``c_{t-1}`` as chained), ``c_0`` where ``c_0 . ref < 0`` (``ref``: the
    last corrected sample before these, when they are one piece of a longer recording,
    :func:`kneejax.pipeline.estimate_long`; none: kept). The rotations, and the hard path's
    angles, are unchanged (the slerp takes the shorter arc); the signs are piecewise constant (no
    gradient), their running product one more :func:`_linear_recurrences`.
    """
    ref = tuple(jnp.zeros((), m.dtype) for m in measured) if ref is None else ref
    prev = tuple(jnp.concatenate([jnp.reshape(r, (1,)).astype(m.dtype), m[:-1]]) for m, r in zip(measured, ref))
    step = jax.lax.stop_gradient(jnp.where(sum(m * p for m, p in zip(measured, prev)) < 0, -1.0, 1.0))
    _, sign = _linear_recurrences(step.astype(measured[0].dtype), ())
    return tuple(sign * m for m in measured)


def _chunk_length(n: int) -> int:
    """Chunk length of the two-level scan of :func:`_linear_recurrences` for ``n`` samples: about
    ``sqrt(n)`` (a multiple of 16, at least 16), so that the scan over the positions and the scan
    over the chunks both take about ``sqrt(n)`` sequential steps."""
    return max(16, 16 * round(math.sqrt(n) / 16))


def _linear_recurrences(a: Float[Array, " N"], b: tuple[Float[Array, " N"], ...], reverse: bool = False, init=None):
    """``x_t = a_t x_{t-1} + b_t`` with ``x_{-1} = init`` (or run from the end when ``reverse``), per channel.

    ``init`` (one scalar per channel, default 0) is the value carried in from the samples before
    (after, when ``reverse``): a recording processed in pieces gives the same result as in one.
    Returns ``(x, P)`` with ``P_t = a_0 ... a_t`` (or ``a_t ... a_{N-1}``) the running product. Two
    levels, O(N) work, about ``2 sqrt(N)`` sequential steps: the series is cut into chunks of
    :func:`_chunk_length` samples; one sequential ``lax.scan`` over the position in the chunk runs
    every chunk and channel at once as a vector operation, a second one over the chunks' end
    values gives each chunk its incoming value, and a last element-wise pass adds it, scaled by the
    running product. The same recurrence as a single scan in a different order of association
    (exact for 0/1 coefficients). Nothing is reversed in memory: both directions read the samples
    in place. Differentiated by its adjoint, the same recurrence run the other way
    (:func:`_recurrences_bwd`), not by JAX's transposition of the scans: a smaller program (the
    soft path's compile time) and no per-step residuals.
    """
    b = tuple(b)
    init = tuple(jnp.zeros((), a.dtype) for _ in b) if init is None else tuple(jnp.asarray(v, a.dtype) for v in init)
    return _recurrences(a, b, init, reverse)


@functools.partial(jax.custom_vjp, nondiff_argnums=(3,))
def _recurrences(a, b, init, reverse):
    return _recurrences_scan(a, b, init, reverse)


def _recurrences_scan(a, b, init, reverse):
    """The two-level scan of :func:`_linear_recurrences` (``init``: one scalar per channel)."""
    n = a.shape[-1]
    k = min(_chunk_length(n), n)
    c = -(-n // k)
    pad = c * k - n

    def chunks(x, fill):
        x = jnp.pad(x, (0, pad), constant_values=fill) if pad else x
        return x.reshape(c, k).T  # (k, c): position in chunk, chunk

    A = chunks(a, 1.0)
    B = tuple(chunks(x, 0.0) for x in b)

    def step(carry, xs):
        p, xv = carry
        ak, bk = xs
        p = ak * p
        xv = tuple(ak * x + y for x, y in zip(xv, bk))
        return (p, xv), (p, xv)

    start = (jnp.ones_like(A[0]), tuple(jnp.zeros_like(x[0]) for x in B))
    _, (P, X) = jax.lax.scan(step, start, (A, B), reverse=reverse)
    # value carried into each chunk: the recurrence over the chunks' end values, shifted by one
    last = 0 if reverse else -1

    def carry(state, ends):
        pe, xe = ends
        p, xv = state
        return (pe * p, tuple(pe * x + y for x, y in zip(xv, xe))), state  # emit the value into the chunk

    state0 = (jnp.ones((), A.dtype), tuple(jnp.zeros((), x.dtype) for x in B))
    _, (into_p, into_x) = jax.lax.scan(carry, state0, (P[last], tuple(x[last] for x in X)), reverse=reverse)
    back = lambda x: x.T.reshape(c * k)[:n]  # noqa: E731
    prod = back(P * into_p)
    x = tuple(back(x + P * i) for x, i in zip(X, into_x))
    x = tuple(v + prod * v0 for v, v0 in zip(x, init))
    return x, prod


def _recurrences_fwd(a, b, init, reverse):
    x, prod = _recurrences_scan(a, b, init, reverse)
    return (x, prod), (a, x, prod, init)


def _recurrences_bwd(reverse, res, cts):
    """The adjoint of ``x_t = a_t x_{t-1} + b_t``: ``g_t = xbar_t + a_{t+1} g_{t+1}``, run the other
    way (one more channel for the running product); then ``bbar = g``, ``abar_t = sum g_t x_{t-1}``
    (over the channels, the product's included, with ``x_{-1} = init`` and ``P_{-1} = 1``) and
    ``initbar = a_0 g_0`` (mirrored when ``reverse``)."""
    a, x, prod, init = res
    xbar, prodbar = cts
    zero = jnp.zeros((1,), a.dtype)
    if reverse:  # x_t = a_t x_{t+1} + b_t: the adjoint runs forward with a_{t-1}
        a_adj = jnp.concatenate([zero, a[:-1]])
        before = lambda v, v0: jnp.concatenate([v[1:], jnp.reshape(v0, (1,))])  # noqa: E731
        first = -1
    else:
        a_adj = jnp.concatenate([a[1:], zero])
        before = lambda v, v0: jnp.concatenate([jnp.reshape(v0, (1,)), v[:-1]])  # noqa: E731
        first = 0
    zeros = tuple(jnp.zeros((), a.dtype) for _ in range(len(xbar) + 1))
    g, _ = _recurrences_scan(a_adj, tuple(xbar) + (prodbar,), zeros, not reverse)
    abar = g[-1] * before(prod, jnp.ones((), a.dtype))
    for gc, xc, x0 in zip(g[:-1], x, init):
        abar = abar + gc * before(xc, x0)
    initbar = tuple(a[first] * gc[first] for gc in g[:-1])
    return abar, tuple(g[:-1]), initbar


_recurrences.defvjp(_recurrences_fwd, _recurrences_bwd)


class Case2State(NamedTuple):
    """Case 2's recurrences at a border between two pieces of one recording.

    ``x``: the five channels (the weighted correction ``w, x, y, z`` and the distance ``tau``);
    ``prod``: the running product of ``1 - weight`` (1 while no update has been seen). Running
    the recurrences over a piece from :meth:`empty` gives the piece's *summary*; :meth:`then`
    carries a state across a piece from its summary, so pieces of a long recording can be
    summarised in any order and then processed with the exact states at their borders.
    """

    x: tuple
    prod: Float[Array, ""]

    @classmethod
    def empty(cls, dtype=jnp.float32) -> "Case2State":
        """The state before a recording's first sample (after its last): no update seen."""
        return cls(tuple(jnp.zeros((), dtype) for _ in range(5)), jnp.ones((), dtype))

    def then(self, summary: "Case2State") -> "Case2State":
        """The state after a piece with ``summary``, entered in this state."""
        return Case2State(tuple(summary.prod * v + s for v, s in zip(self.x, summary.x)), summary.prod * self.prod)


def _case2_recurrences(measured, weight, before: Case2State | None, after: Case2State | None, valid=None):
    """The forward and backward recurrences of Case 2 (module docstring), each ``(x, prod)``.

    ``before`` / ``after``: the states carried in from the samples before / after these (default:
    none, the recording starts / ends here). ``valid`` (default: all 1): padding (0) neither
    updates nor counts towards the distances ``tau``.
    """
    w = weight.astype(measured[0].dtype)
    keep = 1.0 - w
    # channels: the quaternion (4) and the distance tau (1); the existence weight h of an update
    # is 1 - (running product of keep)
    b = tuple(w * m for m in measured) + (keep if valid is None else keep * valid.astype(keep.dtype),)
    fwd, prod_f = _linear_recurrences(keep, b, reverse=False, init=None if before is None else before.x)
    bwd, prod_b = _linear_recurrences(keep, b, reverse=True, init=None if after is None else after.x)
    if before is not None:
        prod_f = prod_f * before.prod
    if after is not None:
        prod_b = prod_b * after.prod
    return (fwd, prod_f), (bwd, prod_b)


def case2_summary(measured, weight, valid=None) -> tuple[Case2State, Case2State]:
    """A piece's summaries: the forward state at its last sample and the backward state at its
    first, each run from :meth:`Case2State.empty` (see :class:`Case2State`)."""
    (fwd, prod_f), (bwd, prod_b) = _case2_recurrences(measured, weight, None, None, valid)
    return Case2State(tuple(v[-1] for v in fwd), prod_f[-1]), Case2State(tuple(v[0] for v in bwd), prod_b[0])


def interpolate_corrections_c(measured, weight, before: Case2State | None = None, after: Case2State | None = None,
                              valid=None, token=None):
    """:func:`interpolate_corrections` on a component tuple; returns ``(correction, tau_p, tau_n)``.

    ``before`` / ``after``: Case 2 states at the borders when these samples are one piece of a
    longer recording (:class:`Case2State`); the result then equals that of the whole recording.
    ``valid``: 0 on padding, which then does not count towards the distances. ``token``: computes
    the normalisation and the slerp as stages (:func:`kneejax._xla.stage`; the same values).
    """
    (fwd, prod_f), (bwd, prod_b) = _case2_recurrences(measured, weight, before, after, valid)
    p, tau_p, h_p = fwd[:4], fwd[4], 1.0 - prod_f
    n, tau_n, h_n = bwd[:4], bwd[4], 1.0 - prod_b
    # fraction towards the next update; 1 when there is none before, 0 when there is none after
    num = h_n * tau_p
    den = num + h_p * tau_n
    frac = jnp.where(den > 0, num / jnp.where(den > 0, den, 1.0), 0.0)
    p, n = stage(lambda p, n: (c_quat_normalize(p), c_quat_normalize(n)), p, n, token=token)
    c = stage(c_quat_slerp, p, n, frac, token=token)
    return c, tau_p, tau_n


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
    c, tau_p, tau_n = interpolate_corrections_c(split(measured), weight)
    return Interpolation(correction=jnp.stack(c, axis=-1), since_update=tau_p, until_update=tau_n)


# --------------------------------------------------------------------------- variants (issue 9)
def ew_two_sided_sums(x: tuple, tau_samples) -> tuple:
    """``sum_k lam^|t-k| x_k`` per channel, ``lam = exp(-1 / tau_samples)``: forward + backward - x.

    Runs on :func:`_linear_recurrences` (the Case 2 machinery) with a constant coefficient.
    """
    lam = jnp.exp(-1.0 / jnp.maximum(tau_samples, 1e-6))
    coef = jnp.full_like(x[0], 1.0) * lam
    fwd, _ = _linear_recurrences(coef, x, reverse=False)
    bwd, _ = _linear_recurrences(coef, x, reverse=True)
    return tuple(f + b - v for f, b, v in zip(fwd, bwd, x))


def ew_two_sided_mean(x: tuple, weight, tau_samples) -> tuple:
    """Weighted two-sided exponential-window mean of each channel of ``x`` (0 where no weight)."""
    sums = ew_two_sided_sums(tuple(weight * v for v in x) + (weight,), tau_samples)
    wsum = sums[-1]
    ok = wsum > 1e-12
    inv = 1.0 / jnp.where(ok, wsum, 1.0)
    return tuple(jnp.where(ok, s * inv, 0.0) for s in sums[:-1])


def heading_correction_c(a, b):
    """The ``"heading"`` correction on component tuples: the rotation about the shared vertical
    that turns the horizontal projection of ``a`` onto that of ``b`` (:func:`heading_alignment`),
    with no tilt term. Well-conditioned at any heading offset, 180 deg included."""
    cw, cz = _heading_c(a, b)
    zero = jnp.zeros_like(cw)
    return (cw, zero, zero, cz)


def smoothed_correction_c(measured, weight, tau_samples):
    """The per-sample corrections ``measured``, fitted over a window of updates: heading and tilt.

    The weighted two-sided exponential-window mean ``M`` of the corrections' rotation matrices
    (quadratic in the quaternion, so blind to its sign) is projected back onto rotations of the
    form ``C = exp(theta) Rz(psi)`` (the frames share the vertical up to a small tilt): ``psi``
    from the 2D Kabsch of ``M``'s horizontal block, ``(cos, sin) ~ (M_xx + M_yy, M_yx - M_xy)``
    (well-conditioned at any heading), then ``theta = (theta_x, theta_y, 0)`` from the
    antisymmetric part of ``M Rz(psi)^T``. This is the least-squares (Wahba) rotation of the window
    for the shared-vertical model; noise averages out, and the result is smooth in the weights.
    """
    w, x, y, z = measured
    ww, xx, yy, zz = w * w, x * x, y * y, z * z
    wx, wy, wz, xy, xz, yz = w * x, w * y, w * z, x * y, x * z, y * z
    Rm = (
        ww + xx - yy - zz, 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), ww - xx + yy - zz, 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), ww - xx - yy + zz,
    )
    Mxx, Mxy, Mxz, Myx, Myy, Myz, Mzx, Mzy, Mzz = ew_two_sided_mean(Rm, weight.astype(w.dtype), tau_samples)
    one, zero = jnp.ones_like(w), jnp.zeros_like(w)
    hw, hz = _heading_c((one, zero, zero), (Mxx + Myy, Myx - Mxy, zero))
    c, s = hw * hw - hz * hz, 2.0 * hw * hz
    # T = M Rz^T: T_iz = M_iz, T_ix = c M_ix - s M_iy, T_iy = s M_ix + c M_iy
    t_zy = s * Mzx + c * Mzy
    t_zx = c * Mzx - s * Mzy
    tx = 0.5 * (t_zy - Myz)
    ty = 0.5 * (Mxz - t_zx)
    return c_quat_mul(c_quat_from_rotvec((tx, ty, zero)), (hw, zero, zero, hz))
