"""The anatomical frames of each segment (Section 2.2, Eqs. 1-4).

* Superior axis ``Z``: the direction of the mean specific force in the still period (segments
  vertical), in each sensor frame.
* Hinge (medial-lateral) axis ``X = n``: from the hinge fit (:mod:`kneejax.hinge_fit`).
* Eqs. 1-4: ``Y = Z x X`` (normalised), ``Z = X x Y``; the DCM ``R_A/S`` has rows ``X, Y, Z``.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .rotations import cross, normalize


def superior_axis(acc_still: Float[Array, "N 3"]) -> Float[Array, "3"]:
    """Unit superior axis (sensor frame) from the still period: the mean specific force's direction."""
    return normalize(jnp.mean(acc_still, axis=0))


def anatomical_frame(superior: Float[Array, "3"], hinge: Float[Array, "3"]) -> Float[Array, "3 3"]:
    """Eqs. 1-4: DCM ``R_A/S`` (sensor -> anatomical coordinates), rows ``X, Y, Z``.

    ``X`` is the hinge axis, ``Y = Z x X`` (Eq. 1, normalised because ``Z`` and ``X`` are only
    nearly orthogonal) and ``Z = X x Y`` (Eq. 2). ``superior`` need not be unit.
    """
    x = normalize(hinge)
    y = normalize(cross(normalize(superior), x))
    z = cross(x, y)
    return jnp.stack([x, y, z], axis=0)


def axis_direction(superior: Float[Array, "3"], hinge: Float[Array, "3"], axis: Float[Array, "3"]) -> Float[Array, "2"]:
    """Where ``axis`` points in the anatomical frame of Eqs. 1-4 (:func:`anatomical_frame`), rad.

    All three vectors are in one sensor frame and need not be unit. Returns ``(turn, elevation)``:
    ``turn`` about ``Z`` from ``X`` towards ``Y`` (``atan2``, in ``(-pi, pi]``), ``elevation``
    above the ``X``-``Y`` plane (in ``[-pi/2, pi/2]``). With ``X`` the body's left and ``Y``
    posterior, a positive turn has the right knee's medial end of ``axis`` posterior, a positive
    elevation its medial end up. A left knee is the mirror image (``x -> -x``), which negates
    both: multiply by -1 there to read a mirrored convention the same on both knees.
    """
    c = anatomical_frame(superior, hinge) @ normalize(axis)
    return jnp.stack([jnp.arctan2(c[1], c[0]), jnp.arcsin(jnp.clip(c[2], -1.0, 1.0))])
