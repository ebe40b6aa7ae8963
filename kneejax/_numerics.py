"""Precision-aware small numbers: :func:`eps`, the machine epsilon of the dtype being computed in.

Every guard of the numerics (a norm that counts as zero, a floor under a divisor, the switch to a
series near a removable singularity) is a power of ``eps(dtype)`` instead of a fixed constant, so
it means the same in float32 and float64 (as jaxlib's ``get_epsilon``, here the machine epsilon
itself). The powers, by what a guard protects:

* ``eps**4``: a squared norm below it is zero (the norm is below ``eps**2``), far below rounding of
  unit-scale quantities and far above underflow of the square root's gradient;
* ``eps**2``: a floor under a divisor that is a norm or a sum of weights (0 exactly when unused);
* ``eps``: a relative tolerance or a floor of a unit-scale quantity (a threshold, a time constant);
* ``eps ** 0.25`` (or ``eps ** 0.5`` for a squared argument): where a series truncated after its
  ``x^2`` term is exact to rounding (its error is ``O(x^4)``).
"""

from __future__ import annotations

import jax.numpy as jnp


def eps(dtype) -> float:
    """Machine epsilon of a floating ``dtype`` (float32: 1.19e-7, float64: 2.22e-16); float32's for
    other dtypes (integers, booleans: what JAX promotes them to in arithmetic with Python floats)."""
    dtype = jnp.dtype(dtype)
    return float(jnp.finfo(dtype if jnp.issubdtype(dtype, jnp.floating) else jnp.float32).eps)
