"""The world-frame correction variants, one per module on :class:`~kneejax.corrections.base.AbstractCorrection`.

:data:`VARIANTS` maps a name (``Params.correction``, ``--correction``) to its variant;
:data:`PRESETS` maps a preset name to the variant it uses and the criteria option it switches on:
``"robust"`` is the ``"paper"`` correction with the stationary rate condition of
:mod:`kneejax.criteria` (``Params.still_rate_max``; docs/corrections.md); ``"standing"`` is
``"robust"`` with updates only where the person stands still (``Params.still_gyr_max``, the
tilt-rate condition, no Case 1b). :func:`variant` resolves either.
"""

from __future__ import annotations

from .absolute import Absolute
from .base import AbstractCorrection, hinge_axes_in_world, hinge_axes_in_world_soa
from .heading import Heading, heading_alignment
from .none import NoCorrection
from .paper import Paper, aligned_correction
from .smoother import Smoother
from .tracked import Tracked
from .windowed import Windowed

#: every variant by name
VARIANTS: dict[str, AbstractCorrection] = {v.name: v for v in (Paper(), Absolute(), Heading(), Windowed(), Smoother(), Tracked(), NoCorrection())}
#: preset name -> the variant it uses (the criteria options it sets: kneejax.params.Params.still_rate_limit)
PRESETS: dict[str, str] = {"robust": "paper", "standing": "paper"}
#: every name ``Params.correction`` accepts
CORRECTIONS = ("paper", "absolute", "heading", "windowed", "robust", "standing", "smoother", "tracked", "none")


def variant(name: str) -> AbstractCorrection:
    """The variant of a correction or preset name (``KeyError`` for an unknown one)."""
    return VARIANTS[PRESETS.get(name, name)]


__all__ = [
    "AbstractCorrection", "Absolute", "CORRECTIONS", "Heading", "NoCorrection", "PRESETS", "Paper", "Smoother", "Tracked", "VARIANTS", "Windowed",
    "aligned_correction", "heading_alignment", "hinge_axes_in_world", "hinge_axes_in_world_soa", "variant",
]
