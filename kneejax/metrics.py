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
from jaxtyping import Array, ArrayLike, Float, Shaped

AXES = ("FE", "IE", "AA")


class AxisMetrics(eqx.Module):
    """Tables 1-2 columns for each axis (leading axis of length 3: FE, IE, AA)."""

    rom: Float[Array, " 3"]
    rms: Float[Array, " 3"]
    r: Float[Array, " 3"]
    slope: Float[Array, " 3"]
    b: Float[Array, " 3"]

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


def rms_error(estimate: Float[ArrayLike, "... 3"], truth: Float[ArrayLike, "... 3"], mask: Shaped[ArrayLike, "..."]) -> Float[Array, " 3"]:
    """RMS of the wrapped ``estimate - truth`` per axis over the masked samples (differentiable)."""
    m = jnp.asarray(mask).astype(estimate.dtype)[..., None]
    n = jnp.maximum(jnp.sum(m), 1.0)
    se = jnp.sum(m * angle_error(estimate, truth) ** 2, axis=tuple(range(estimate.ndim - 1)))
    return jnp.sqrt(se / n + 1e-12)


@jax.jit  # one program instead of some thirty small ones when called on the host
def agreement(estimate: Float[ArrayLike, "... 3"], truth: Float[ArrayLike, "... 3"], mask: Shaped[ArrayLike, "..."]) -> AxisMetrics:
    """ROM, RMS error, r, slope and intercept per axis (degrees) over the masked samples."""
    estimate = jnp.asarray(estimate)
    truth = jnp.asarray(truth, estimate.dtype)
    m = jnp.asarray(mask).astype(estimate.dtype)[..., None]
    red = tuple(range(estimate.ndim - 1))
    n = jnp.maximum(jnp.sum(m), 1.0)
    big = jnp.asarray(jnp.finfo(estimate.dtype).max, estimate.dtype)
    rom = jnp.max(jnp.where(m > 0, truth, -big), axis=red) - jnp.min(jnp.where(m > 0, truth, big), axis=red)
    mt = jnp.sum(m * truth, axis=red) / n
    me = jnp.sum(m * estimate, axis=red) / n
    dt = (truth - mt) * m
    de = (estimate - me) * m
    stt = jnp.sum(dt * dt, axis=red)
    see = jnp.sum(de * de, axis=red)
    ste = jnp.sum(dt * de, axis=red)
    eps = 1e-12
    r = jnp.where((stt > eps) & (see > eps), ste / jnp.sqrt(jnp.maximum(stt * see, eps)), jnp.nan)
    slope = jnp.where(stt > eps, ste / jnp.maximum(stt, eps), jnp.nan)
    b = me - slope * mt
    return AxisMetrics(rom=rom, rms=rms_error(estimate, truth, m[..., 0]), r=r, slope=slope, b=b)
