"""Agreement with truth: the columns of the paper's Tables 1-2.

Per axis: range of motion of the truth (ROM), RMS error, Pearson's r, and the slope and intercept
``b`` of the least-squares line ``estimate = slope * truth + b`` (the paper's Fig. 8). All in
degrees, over the samples selected by ``mask`` (pooled over trials, as the paper pools sessions).
Written with ``jax.numpy`` so the same code serves tables (on the host) and the tuning loss
(differentiable); statistics that are undefined (r of a constant signal) come back as NaN, which the
table printers show as "n/a".
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float, Shaped

AXES = ("FE", "IE", "AA")


class AxisMetrics(eqx.Module):
    """Tables 1-2 columns for each axis (leading axis of length 3: FE, IE, AA)."""

    rom: Float[ArrayLike, " 3"]
    rms: Float[ArrayLike, " 3"]
    r: Float[ArrayLike, " 3"]
    slope: Float[ArrayLike, " 3"]
    b: Float[ArrayLike, " 3"]

    def as_dict(self) -> dict:
        """``{"FE": {"rom":.., "rms":.., "r":.., "slope":.., "b":..}, "IE": ..., "AA": ...}``;
        undefined values are ``None``."""
        out = {}
        for i, ax in enumerate(AXES):
            out[ax] = {}
            for k in ("rom", "rms", "r", "slope", "b"):
                v = float(np.asarray(getattr(self, k))[i])
                out[ax][k] = v if np.isfinite(v) else None
        return out


def angle_error(estimate, truth):
    """``estimate - truth`` in degrees, wrapped to [-180, 180)."""
    return (estimate - truth + 180.0) % 360.0 - 180.0


def _namespace(*arrays):
    """``numpy`` where no argument is a JAX array (host code: nothing to compile), else ``jax.numpy``."""
    return jnp if any(isinstance(x, jax.Array) for x in arrays) else np


def rms_error(estimate: Float[ArrayLike, "... 3"], truth: Float[ArrayLike, "... 3"], mask: Shaped[ArrayLike, "..."]) -> Float[ArrayLike, " 3"]:
    """RMS of the wrapped ``estimate - truth`` per axis over the masked samples (differentiable;
    NumPy in, NumPy out, as :func:`agreement`)."""
    xp = _namespace(estimate, truth, mask)
    m = xp.asarray(mask).astype(estimate.dtype)[..., None]
    n = xp.maximum(xp.sum(m), 1.0)
    se = xp.sum(m * angle_error(estimate, truth) ** 2, axis=tuple(range(estimate.ndim - 1)))
    return xp.sqrt(se / n + 1e-12)


def agreement(estimate: Float[ArrayLike, "... 3"], truth: Float[ArrayLike, "... 3"], mask: Shaped[ArrayLike, "..."]) -> AxisMetrics:
    """ROM, RMS error, r, slope and intercept per axis (degrees) over the masked samples.

    In NumPy where no argument is a JAX array (a summary on the host: no program to compile for
    each recording's length), else in JAX (traceable, differentiable as :func:`rms_error`).
    """
    xp = _namespace(estimate, truth, mask)
    estimate = xp.asarray(estimate)
    if not xp.issubdtype(estimate.dtype, xp.floating):
        estimate = estimate.astype(xp.float32)
    truth = xp.asarray(truth, estimate.dtype)
    m = xp.asarray(mask).astype(estimate.dtype)[..., None]
    red = tuple(range(estimate.ndim - 1))
    n = xp.maximum(xp.sum(m), 1.0)
    big = xp.asarray(xp.finfo(estimate.dtype).max, estimate.dtype)
    rom = xp.max(xp.where(m > 0, truth, -big), axis=red) - xp.min(xp.where(m > 0, truth, big), axis=red)
    mt = xp.sum(m * truth, axis=red) / n
    me = xp.sum(m * estimate, axis=red) / n
    dt = (truth - mt) * m
    de = (estimate - me) * m
    stt = xp.sum(dt * dt, axis=red)
    see = xp.sum(de * de, axis=red)
    ste = xp.sum(dt * de, axis=red)
    eps = 1e-12
    with np.errstate(invalid="ignore", divide="ignore"):  # the NaN branches of the wheres below
        r = xp.where((stt > eps) & (see > eps), ste / xp.sqrt(xp.maximum(stt * see, eps)), xp.nan)
        slope = xp.where(stt > eps, ste / xp.maximum(stt, eps), xp.nan)
    b = me - slope * mt
    return AxisMetrics(rom=rom, rms=rms_error(estimate, truth, m[..., 0]), r=r, slope=slope, b=b)


def beyond_fe_share(values: Float[ArrayLike, "N K"], fe: Float[ArrayLike, " N"], mask: Shaped[ArrayLike, " N"],
                    degree: int = 3) -> Float[np.ndarray, " K"]:
    """The share of each column's SD that no polynomial in FE explains (host NumPy, not traced).

    Over the masked samples, the SD of what is left of each column of ``values`` after its
    least-squares polynomial of ``degree`` in ``fe``, over the column's SD: 0 for IE or AA that are
    a function of flexion (screw-home, a varus / valgus coupling, the cross-talk of a misplaced
    axis), near 1 for IE or AA of their own. Pass the truth's FE as ``fe`` for a truth, an
    estimate or their difference alike.

    Args:
        values: ``(N, K)`` deg (e.g. IE and AA columns of a truth, an estimate or the error).
        fe: ``(N,)`` deg, the flexion the columns are explained by.
        mask: ``(N,)`` the samples to use.
        degree: of the polynomial.

    Returns:
        ``(K,)``; NaN for a column that does not vary over the mask.
    """
    m = np.asarray(mask, bool)
    x, f = np.asarray(values, np.float64)[m], np.asarray(fe, np.float64)[m]
    fit = np.polynomial.polynomial.polyvander(f, degree)
    left = x - fit @ np.linalg.lstsq(fit, x, rcond=None)[0]
    sd = x.std(axis=0)
    return np.where(sd > 1e-12, left.std(axis=0) / np.where(sd > 1e-12, sd, 1.0), np.nan)
