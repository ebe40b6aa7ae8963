"""What XLA's options do to the programs of a first run: compile time against run time.

    PYTHONPATH=. .venv/bin/python benchmarks/compile_options.py [--minutes 10] [--repeats 5]
        [--programs calibrate_window movement_fit estimate_one] [--options default classic o0 both] [--json OUT]

A first run of ``kneejax estimate`` waits for the calibration's program and the estimator's to
compile, and then runs each once (docs/performance.md, "Compiling what runs once"). This script
simulates one recording (``kneejax.sim``'s ``combined`` protocol, ``--minutes`` long at 128 Hz),
calibrates and estimates it through the library once to capture the arguments of each program,
then for each set of XLA options compiles that program anew (``jax.jit(...,
compiler_options=...)``, a fresh function each time, no cache) and runs it ``--repeats`` times.
Reported per program and option set: the compile time (s, tracing and lowering apart), the median
run time (ms), and the largest difference of its outcome from the first option set's (the hinge
axes, unit vectors; the estimator's angles, deg).

Option sets (:data:`OPTIONS`): ``default``; ``classic`` (XLA's classic CPU emitters,
``xla_cpu_use_fusion_emitters=False``: :data:`kneejax.aot.CLASSIC_EMITTERS`); ``o0`` (LLVM's
optimisations off, as ``jax_disable_most_optimizations`` sets them); ``both``
(:data:`kneejax.aot.RUN_ONCE`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import time
import warnings

os.environ["KNEEJAX_NO_CACHE"] = "1"  # every program compiled here, none read or written

import jax  # noqa: E402
import numpy as np  # noqa: E402

import kneejax  # noqa: E402
import kneejax.batching as batching_module  # noqa: E402
import kneejax.calibration as calibration_module  # noqa: E402
import kneejax.estimator as estimator_module  # noqa: E402
import kneejax.movement_calibration as movement_module  # noqa: E402
from kneejax import sim  # noqa: E402

_O0 = {k: v for k, v in kneejax.aot.RUN_ONCE.items() if k not in kneejax.aot.CLASSIC_EMITTERS}
#: name -> XLA compiler options
OPTIONS = {"default": {}, "classic": kneejax.aot.CLASSIC_EMITTERS, "o0": _O0, "both": kneejax.aot.RUN_ONCE}
#: program -> (module, its kept wrapper's name there, the traced function, the calibration method that calls it)
PROGRAMS = {
    "calibrate_window": (calibration_module, "_calibrate_fixed", calibration_module._calibrate_window, "paper"),
    "movement_fit": (movement_module, "_fit_fixed", movement_module._fit, "movement"),
    "estimate_one": (batching_module, "estimate_one", estimator_module.estimate_signals, "paper"),
}


@contextlib.contextmanager
def captured(module, name: str):
    """The arguments of every call of ``module.name`` while the block runs (a list, filled in)."""
    calls, original = [], getattr(module, name)

    def spy(*args):
        calls.append(args)
        return original(*args)

    setattr(module, name, spy)
    try:
        yield calls
    finally:
        setattr(module, name, original)


def program_args(session, program: str) -> tuple:
    """The arguments ``kneejax.calibrate`` (and ``kneejax.estimate``) give ``program`` for ``session``."""
    module, name, _, method = PROGRAMS[program]
    with captured(module, name) as calls, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        calibration = kneejax.calibrate(session, method)
        kneejax.estimate(session, calibration)
    return calls[0]


def outcome_of(out) -> np.ndarray:
    """What a program gives: the hinge axes of a calibration, the angles (deg) of an estimate."""
    if hasattr(out, "angles"):
        return np.asarray(out.angles, np.float64).ravel()
    return np.concatenate([np.asarray(out.n_thigh, np.float64), np.asarray(out.n_shank, np.float64)])


def measure(program: str, args: tuple, options: dict, repeats: int) -> dict:
    """Compile ``program`` with ``options`` (a fresh function: nothing cached), run it ``repeats`` times."""
    fn = PROGRAMS[program][2]
    f = jax.jit(lambda *a: fn(*a), compiler_options=options or None)
    t0 = time.perf_counter()
    lowered = f.lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t)
    return {"lower_s": t1 - t0, "compile_s": t2 - t1, "run_ms": 1e3 * float(np.median(runs)), "outcome": outcome_of(out)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--minutes", type=float, default=10.0, help="length of the simulated recording")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--programs", nargs="+", default=list(PROGRAMS), choices=list(PROGRAMS))
    p.add_argument("--options", nargs="+", default=list(OPTIONS), choices=list(OPTIONS))
    p.add_argument("--json", help="write the figures here")
    args = p.parse_args(argv)
    trials = max(1, int(round((args.minutes * 60 - 37.5) / 16.0)))  # benchmarks/cohort.py's lengths
    d = sim.simulate_session("combined", n_trials=trials, seed=0, fs=128.0)
    session = kneejax.with_orientation(kneejax.validate_session(d, source="sim:combined"))
    print(f"{session.n} samples at {session.fs:g} Hz; {jax.devices()[0].device_kind}, {os.cpu_count()} CPUs\n")
    print(f"| program | options | lower s | compile s | run ms (median) | largest difference from {args.options[0]}'s |")
    print("|---|---|---:|---:|---:|---|")
    rows = []
    for program in args.programs:
        call_args = program_args(session, program)
        reference = None
        for name in args.options:
            r = measure(program, call_args, OPTIONS[name], args.repeats)
            outcome = r.pop("outcome")
            reference = outcome if reference is None else reference
            diff = float(np.max(np.abs(outcome - reference)))
            print(f"| {program} | {name} | {r['lower_s']:.2f} | {r['compile_s']:.2f} | {r['run_ms']:.1f} | {diff:.1e} |", flush=True)
            rows.append({"program": program, "options": name, **r, "largest_difference": diff})
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"samples": session.n, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
