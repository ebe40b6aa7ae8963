"""No correction (Eq. 5): the world frames taken as one, ``C_WT/WS = I``."""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp

from .base import AbstractCorrection


class NoCorrection(AbstractCorrection):
    """Eq. 5: ``R_AT/AS`` from the orientations as they are; the reported correction is the identity."""

    name: ClassVar[str] = "none"
    applied: ClassVar[bool] = False

    def measure(self, a, b, weight, tau_samples, token):
        one, zero = jnp.ones_like(a[0]), jnp.zeros_like(a[0])
        return (one, zero, zero, zero)
