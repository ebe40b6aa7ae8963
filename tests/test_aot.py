"""Compiled programs kept across processes (:mod:`kneejax.aot`): same results, read back, fall back safely."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kneejax import aot, cache
from kneejax.cli import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def folder(tmp_path, monkeypatch):
    """The compilation cache 'on' in ``tmp_path`` for :mod:`kneejax.aot` (JAX's own cache untouched)."""
    monkeypatch.setattr(cache, "programs_dir", lambda: str(tmp_path))
    return tmp_path


def _fn(x, pair):
    a, b = pair
    return {"sum": x + a, "chol": jnp.linalg.cholesky(b), "same": x}  # "same" is an input: forwarded by jit


def test_results_equal_the_jitted_function_and_entries_are_reused(folder):
    f = aot.persistent(jax.jit(_fn), "test_fn")
    x, pair = np.arange(3, dtype=np.float32), (np.float32(2.0), np.eye(2, dtype=np.float32) * 4)
    out = f(x, pair)
    ref = jax.jit(_fn)(x, pair)
    assert jax.tree.structure(out) == jax.tree.structure(ref)
    for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(ref), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    entries = list((folder / cache.EXPORTED).iterdir())
    assert len(entries) == 1 and entries[0].name.startswith("test_fn-")
    # a new wrapper of a new function object (as a new process would have) reads the entry: it never
    # traces nor compiles (the name and the arguments, not the object, name the entry)
    g = aot.persistent(jax.jit(lambda x, pair: _fn(x, pair)), "test_fn")
    np.testing.assert_array_equal(np.asarray(g(x, pair)["chol"]), np.asarray(ref["chol"]))
    assert g.fn._cache_size() == 0 and g._cache_size() == 1
    # another shape or dtype is another entry; the same one again adds none
    g(np.arange(4, dtype=np.float32), pair)
    g(x, pair)
    assert len(list((folder / cache.EXPORTED).iterdir())) == 2


def test_tracers_and_no_cache_call_the_function_itself(folder, monkeypatch):
    f = aot.persistent(jax.jit(_fn), "test_fn_traced")
    pair = (np.float32(1.0), np.eye(2, dtype=np.float32))
    out = jax.jit(lambda x: f(x, pair)["sum"])(np.zeros(3, np.float32))  # inside a trace: no entry
    np.testing.assert_array_equal(np.asarray(out), np.ones(3))
    assert not (folder / cache.EXPORTED).exists()
    monkeypatch.setattr(cache, "programs_dir", lambda: None)
    f(np.zeros(3, np.float32), pair)
    assert not (folder / cache.EXPORTED).exists()


def test_a_damaged_entry_warns_and_is_replaced(folder):
    x, pair = np.arange(3, dtype=np.float32), (np.float32(2.0), np.eye(2, dtype=np.float32))
    aot.persistent(jax.jit(_fn), "test_fn_damaged")(x, pair)
    (entry,) = (folder / cache.EXPORTED).iterdir()
    entry.write_bytes(entry.read_bytes()[:100])  # a truncated file
    with pytest.warns(UserWarning, match="unreadable compiled-program cache entry"):
        out = aot.persistent(jax.jit(_fn), "test_fn_damaged")(x, pair)
    np.testing.assert_array_equal(np.asarray(out["sum"]), x + 2)
    blob = aot._loads(entry.read_bytes())  # written again, whole
    assert set(blob) == {"executable", "flat_trees", "out_tree", "custom_calls"}


def test_cache_clear_removes_the_entries(folder):
    aot.persistent(jax.jit(_fn), "test_fn_clear")(np.zeros(3, np.float32), (np.float32(0.0), np.eye(2, dtype=np.float32)))
    assert cache.clear(str(folder)) == 1
    assert not list((folder / cache.EXPORTED).iterdir())


def test_a_fresh_process_loads_the_calibration_and_estimator_with_the_same_angles(tmp_path):
    """Cold run (compiles, writes entries), then a fresh process that loads every program: the same
    CSV byte for byte, and no program compiled again. The
    calibration's program calls LAPACK, which a loaded program needs initialised. Both processes
    compile at XLA's default optimisation level, as users run it; the in-process command line
    (compiled as the rest of the suite, tests/conftest.py) gives the same angles to rounding."""
    env = dict(os.environ, KNEEJAX_CACHE_DIR=str(tmp_path / "cache"), PYTHONPATH=str(ROOT))
    env.pop("KNEEJAX_NO_CACHE", None)
    env.pop("JAX_DISABLE_MOST_OPTIMIZATIONS", None)

    def run(out):
        cmd = [sys.executable, "-m", "kneejax", "estimate", str(ROOT / "data" / "pure_fe.npz"), "--out", str(out), "--quiet"]
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-3000:]
        assert "does not run here" not in done.stderr and "unreadable" not in done.stderr, done.stderr[-3000:]
        return out.read_bytes()

    def files():
        return {str(p.relative_to(tmp_path)): p.stat().st_size for p in (tmp_path / "cache").rglob("*") if p.is_file()}

    cold = run(tmp_path / "cold.csv")
    before = files()
    # one recording's programs: their run-once variants (aot.run_once)
    assert any(cache.EXPORTED in f and "calibrate_window-once" in f for f in before)
    assert any(cache.EXPORTED in f and "estimate_one-once" in f for f in before)
    assert run(tmp_path / "warm.csv") == cold
    new = {f: size for f, size in files().items() if f not in before}
    # no program kept again, and nothing compiled but small host-side conversions (kilobytes,
    # where the calibration's and the estimator's executables are megabytes)
    assert not [f for f in new if cache.EXPORTED in f] and all(size < 100_000 for size in new.values()), new
    here = tmp_path / "here.csv"
    assert main(["estimate", str(ROOT / "data" / "pure_fe.npz"), "--out", str(here), "--quiet", "--no-cache"]) == 0
    a, b = (np.loadtxt(p, delimiter=",", skiprows=1) for p in (tmp_path / "cold.csv", here))
    np.testing.assert_allclose(a, b, atol=2e-3)


def test_a_program_that_does_not_run_is_dropped_and_compiled_again(folder):
    """An entry whose program fails on its first call (here: another shape's program under this
    shape's name) warns, is deleted and replaced by a freshly compiled program."""
    f = aot.persistent(jax.jit(_fn), "test_fn_wrong")
    pair = (np.float32(1.0), np.eye(2, dtype=np.float32))
    f(np.zeros(3, np.float32), pair)
    (three,) = (folder / cache.EXPORTED).iterdir()
    g = aot.persistent(jax.jit(lambda x, p: _fn(x, p)), "test_fn_wrong")
    x4 = np.zeros(4, np.float32)
    four = g._entry(str(folder), jax.tree.structure((x4, pair)), tuple(aot._aval(v) for v in jax.tree.leaves((x4, pair))))
    four.write_bytes(three.read_bytes())
    with pytest.warns(UserWarning, match="does not run here"):
        out = g(x4, pair)
    np.testing.assert_array_equal(np.asarray(out["sum"]), np.ones(4))
    assert four.exists() and four.read_bytes() != three.read_bytes()


def test_entries_are_keyed_on_the_compiler_settings(folder, monkeypatch):
    """A program compiled with XLA's passes off (the suite, tests/conftest.py) or under other
    ``XLA_FLAGS`` is another entry: a process at other settings never loads it."""
    f = aot.persistent(jax.jit(_fn), "test_fn_settings")
    pair = (np.float32(1.0), np.eye(2, dtype=np.float32))
    leaves = jax.tree.leaves((np.zeros(3, np.float32), pair))
    tree, avals = jax.tree.structure((np.zeros(3, np.float32), pair)), tuple(aot._aval(v) for v in leaves)
    here = f._entry(str(folder), tree, avals)
    was = jax.config.read("jax_disable_most_optimizations")
    try:
        jax.config.update("jax_disable_most_optimizations", not was)
        other = f._entry(str(folder), tree, avals)
    finally:
        jax.config.update("jax_disable_most_optimizations", was)
    flags = os.environ.get("XLA_FLAGS")
    monkeypatch.setenv("XLA_FLAGS", (flags or "") + " --xla_cpu_enable_fast_math=false")
    flagged = f._entry(str(folder), tree, avals)
    assert len({here, other, flagged}) == 3
    if flags is None:
        monkeypatch.delenv("XLA_FLAGS")
    else:
        monkeypatch.setenv("XLA_FLAGS", flags)
    assert f._entry(str(folder), tree, avals) == here


def test_programs_to_keep_compile_past_jax_s_cache(monkeypatch):
    """JAX decides once per process that its persistent cache is used; while a program to keep is
    compiled that answer is off (a program read back from JAX's cache does not serialise whole: a
    new kneejax beside an old JAX cache wrote entries that failed in the next process), and
    restored after."""
    from jax._src import compilation_cache as jax_cache

    backend = jax.devices()[0].client
    monkeypatch.setattr(jax_cache, "_cache_checked", True)
    monkeypatch.setattr(jax_cache, "_cache_used", True)
    with aot._no_compilation_cache():
        assert not jax_cache.is_cache_used(backend)
    assert jax_cache.is_cache_used(backend)


def test_compiler_options_this_xla_does_not_know_are_left_out():
    """XLA's options are a speed or rounding choice: an XLA without one compiles with its defaults."""
    assert aot.usable({"xla_no_such_option_here": True}) is None
    assert aot.usable(aot.RUN_ONCE) == aot.RUN_ONCE  # this jaxlib knows the classic emitters' and LLVM's switches
    f = aot.jit(lambda x: 2.0 * x, {"xla_no_such_option_here": True})
    np.testing.assert_array_equal(np.asarray(f(np.ones(3, np.float32))), 2.0)


def test_run_once_calls_the_variant_compiled_for_its_compile_time(folder):
    """Inside ``aot.run_once`` (the command line's one recording) a program with a run-once variant
    calls that one, kept under its own name; outside, and in a thread started inside, its own."""
    import threading

    f = aot.persistent_jit(lambda x, pair: _fn(x, pair), "test_once", aot.CLASSIC_EMITTERS, once=aot.RUN_ONCE)
    x, pair = np.arange(3, dtype=np.float32), (np.float32(2.0), np.eye(2, dtype=np.float32) * 4)
    ref = jax.jit(_fn)(x, pair)
    with aot.run_once():
        out = f(x, pair)
        names = sorted(p.name.split("-")[0] + ("-once" if "-once-" in p.name else "") for p in (folder / cache.EXPORTED).iterdir())
        assert names == ["test_once-once"]
        seen = []
        worker = threading.Thread(target=lambda: seen.append(aot._RUN_ONCE.get()))
        worker.start()
        worker.join()
        assert seen == [False]
    np.testing.assert_allclose(np.asarray(out["chol"]), np.asarray(ref["chol"]), rtol=1e-6)
    assert f.once._cache_size() == 1 and f._calls == {}
    f(x, pair)  # outside: the program with its own options, a second entry
    assert len(list((folder / cache.EXPORTED).iterdir())) == 2 and len(f._calls) == 1
