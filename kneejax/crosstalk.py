"""Cross-talk minimisation of the flexion axis: an optional refinement of the calibration.

A flexion axis turned by ``delta`` about the segments' superior axis from the knee's true one
makes part of the flexion appear as abduction/adduction (and the other way): ``AA ~ -delta sin(FE)``
to first order, the "kinematic cross-talk" of Piazza & Cavanagh 2000. Rivest (2005, *J. Biomech.*
38:1604, "DynaKAD") and Baudet et al. (2014, *PLoS One* 9:e102098) remove it by choosing the axis
orientation that minimises the variance of AA over a dynamic movement, and Marin et al. (2003)
by minimising its correlation with FE. kneejax offers the first: both hinge axes (thigh and shank,
each in its sensor frame) are turned by the same ``delta`` about their segment's anatomical
superior axis ``Z`` (Eqs. 1-4; :func:`kneejax.calibration.adjust_calibration`), ``delta`` in
+-:data:`MAX_DEG`, chosen by a grid then a finer grid around its best point, each candidate
estimated in full (the correction uses the hinge axes too).

When it helps and when it hurts: it removes the AA that follows FE, which is what a misplaced
flexion axis adds, but also a knee's genuine varus/valgus coupling with flexion. It suits
recordings whose true AA stays small while FE is large (walking, running); on a knee with a
strong AA-FE coupling it turns the axis to hide the coupling. docs/calibration.md gives the
measurements.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .api import estimate
from .calibration import Calibration, adjust_calibration
from .params import Params

#: the search range of ``delta`` (deg) and the grid steps (deg) of the coarse and the fine pass
MAX_DEG = 15.0
COARSE_STEP_DEG = 1.0
FINE_STEP_DEG = 0.1


class Crosstalk(NamedTuple):
    """Result of :func:`minimise_crosstalk`."""

    calibration: Calibration  # with both hinge axes turned by ``delta_deg`` about Z
    delta_deg: float  # the turn of the flexion axis about the superior axis, deg (right-knee sign)
    aa_sd_before: float  # standard deviation of AA over the recording, deg, with the given calibration
    aa_sd_after: float  # the same with the turned axes
    at_limit: bool  # the best turn is at +-MAX_DEG: the minimum may lie outside the search range


def turned(calibration: Calibration, delta: float) -> Calibration:
    """``calibration`` with both hinge axes turned by ``delta`` (rad) about their segment's anatomical ``Z``."""
    return adjust_calibration(calibration, np.array([[0.0, delta], [0.0, delta]], np.float32), np.zeros(2, np.float32))


def aa_sd(session, calibration: Calibration, params: Params) -> float:
    """Standard deviation (deg) of AA over every sample of ``session`` estimated with ``calibration``."""
    return float(np.std(np.asarray(estimate(session, calibration, params).aa, np.float64)))


def minimise_crosstalk(session, calibration: Calibration, params: Params | None = None) -> Crosstalk:
    """The flexion-axis turn about the superior axis that minimises AA's variance (see the module docstring).

    Args:
        session: a :class:`~kneejax.Session` with orientations (the recording to estimate).
        calibration: its calibration (:func:`kneejax.calibrate`).
        params: the estimator's parameters (the paper's by default).

    Each candidate is one call of the compiled estimator (milliseconds), about 50 in all: a loop,
    because one call vmapped over the candidates would compile again for every recording length.
    """
    params = Params.default() if params is None else params
    before = aa_sd(session, calibration, params)

    def search(grid_deg):
        costs = [aa_sd(session, turned(calibration, np.radians(d)), params) for d in grid_deg]
        i = int(np.nanargmin(costs))
        return float(grid_deg[i]), float(costs[i])

    coarse = np.arange(-MAX_DEG, MAX_DEG + COARSE_STEP_DEG / 2, COARSE_STEP_DEG)
    best, _ = search(coarse)
    fine = np.clip(np.arange(best - COARSE_STEP_DEG, best + COARSE_STEP_DEG + FINE_STEP_DEG / 2, FINE_STEP_DEG), -MAX_DEG, MAX_DEG)
    best, after = search(fine)
    if not after < before:  # never worse than the given axes
        return Crosstalk(calibration, 0.0, before, before, False)
    return Crosstalk(turned(calibration, np.radians(best)), best, before, after, abs(best) >= MAX_DEG - 1e-6)
