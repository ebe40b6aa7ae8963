"""Shared fixtures: small simulated sessions and their calibrations, built once per test run.

jit compilation dominates the suite's time, so tests share sessions (hence shapes) wherever they
can: one short simulated session per scenario, module- or session-scoped. For the same reason the
suite compiles with most of XLA's optimisation passes off (``JAX_DISABLE_MOST_OPTIMIZATIONS``,
set here unless the environment sets it; the same operations, so the same numbers to rounding):
tests/test_aot.py runs the command line at the default level, as users get it, and compares.
(XLA's classic CPU emitters, ``--xla_cpu_use_fusion_emitters=false``, compile kneejax's programs
20-35% faster, but a vmapped batch then no longer equals its trials one by one bit for bit,
which tests/test_long.py checks: the suite keeps the emitters users get.)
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
import kneejax.aot  # noqa: E402
from kneejax import sim  # noqa: E402

SHARED_DATA = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data")


#: traces and compilations inside a block, from jax.monitoring (a program read from JAX's
#: persistent cache is traced, not compiled): the tests' and the benchmarks' one counter
compilations = kneejax.aot.compilations


def pytest_configure(config):
    config.addinivalue_line("markers", "xla_optimized: the test compiles at XLA's default optimisation level "
                            "(tests/conftest.py: for tests that run the same programs many times)")


@pytest.fixture(autouse=True)
def _xla_optimisation_level(request):
    """A test marked ``xla_optimized`` compiles at XLA's default level: its compiled functions cost
    more to compile and less to run, which pays where the tests so marked run them many times (the
    same programs: the same numbers to rounding; their own entries in jit's caches)."""
    if request.node.get_closest_marker("xla_optimized") is None:
        yield
        return
    was = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", False)
    try:
        yield
    finally:
        jax.config.update("jax_disable_most_optimizations", was)


def pytest_collection_modifyitems(config, items):
    """With ``-n`` (pytest-xdist, ``--dist loadgroup`` in pyproject.toml) the tests of one file run on
    one worker: its module fixtures and compiled functions are built once, not once per worker (the
    files with most tests start first). The benchmarks' smoke runs (``bench_smoke``, one process
    each) stay spread over the workers one by one."""
    for item in items:
        if item.get_closest_marker("bench_smoke") is None and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::", 1)[0]))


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


@pytest.fixture(scope="module")
def session_file(fe_session, tmp_path_factory):
    """:func:`fe_session` saved as a session NPZ, for the command-line tests: (path, dict); one
    session for every test file, so they share its compiled programs."""
    from kneejax.sim import save_session

    d = fe_session[0]
    p = tmp_path_factory.mktemp("session") / "session.npz"
    save_session(p, d)
    return p, d


@pytest.fixture(scope="session")
def combined_session():
    """A short simulated combined-movement session: (dict, Session, Calibration)."""
    return _make("combined", 3, 12)


def trial_mask(d) -> np.ndarray:
    m = np.zeros(len(d["thigh_gyr"]), bool)
    for a, b in d["trials"]:
        m[a:b] = True
    return m
