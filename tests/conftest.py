"""Shared fixtures: small simulated sessions and their calibrations, built once per test run.

jit compilation dominates the suite's time, so tests share sessions (hence shapes) wherever they
can: one short simulated session per scenario, module- or session-scoped. For the same reason the
suite compiles with most of XLA's optimisation passes off (``JAX_DISABLE_MOST_OPTIMIZATIONS``,
set here unless the environment sets it; the same operations, so the same numbers to rounding):
tests/test_aot.py runs the command line at the default level, as users get it, and compares.
"""

from __future__ import annotations

import os
import warnings

os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")  # inherited by the tests' subprocesses

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_disable_most_optimizations", os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"].lower() not in ("", "0", "false", "no"))

import kneejax  # noqa: E402
from kneejax import sim  # noqa: E402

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
