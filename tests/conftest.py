"""Shared fixtures: small simulated sessions and their calibrations, built once per test run.

jit compilation dominates the suite's time, so tests share sessions (hence shapes) wherever they
can: one short simulated session per scenario, module- or session-scoped.
"""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest

import kneejax
from kneejax import sim

SHARED_DATA = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data")


def _make(movement, n_trials, seed, profile=None):
    d = sim.simulate_session(movement, n_trials=n_trials, seed=seed, profile=profile)
    s = kneejax.validate_session(d, source=f"sim:{movement}:{seed}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = kneejax.calibrate(s)
    return d, s, cal


@pytest.fixture(scope="session")
def fe_session():
    """A short simulated pure-FE session with realistic sensor errors: (dict, Session, Calibration)."""
    return _make("pure_fe", 3, 11)


@pytest.fixture(scope="session")
def combined_session():
    """A short simulated combined-movement session: (dict, Session, Calibration)."""
    return _make("combined", 3, 12)


def trial_mask(d) -> np.ndarray:
    m = np.zeros(len(d["thigh_gyr"]), bool)
    for a, b in d["trials"]:
        m[a:b] = True
    return m
