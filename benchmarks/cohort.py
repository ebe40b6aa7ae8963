"""kneejax as a product: one file through the command line, a cohort in batch mode, the qmt pipeline.

    .venv/bin/python benchmarks/cohort.py [--small] [--recordings 40] [--qmt-sample 8] [--json PATH]

All figures of one run, side by side, on the same simulated files:

1. **One file through the CLI** (``kneejax estimate F.npz --out A.csv`` in a subprocess, wall
   time including Python's start and ``import``): cold (a fresh, empty compilation cache,
   ``KNEEJAX_CACHE_DIR``), warm (the same command again), and with ``--no-cache``. F is the
   cohort's longest recording (10 min at 128 Hz unless ``--small``).
2. **A cohort in batch mode** (``kneejax estimate DIR --out-dir OUT``): ``--recordings`` simulated
   recordings (``kneejax.sim``, combined 3D trials between rests, default sensors and vendor
   orientation) of 1.5-10 min, alternately at 100 and 128 Hz, generated into a temporary folder;
   cold (fresh cache) and warm (the same cache, ``--force``). Samples/s = all samples / wall time.
3. **The qmt pipeline** (where ``qmt`` is installed) on a sample of the same files, as
   benchmarks/qmt_side_by_side.py runs it: Olsson's hinge axes on the ``hinge_cal`` window,
   segment frames from the still gravity, ``qmt.headingCorrection`` (1D joint, :data:`QMT_HEADING`:
   a 16 s window centred on each estimate), Euler angles; in this process, file reading included.
   Its samples/s sets the ratios.
4. **kneejax.estimate(session, calibration)** on one 86,400-sample session in this process:
   median of repeated calls after the first (the session's signals converted once, then reused);
   then the first call on 85,900 of its samples (another length, the same padded length).

``--small``: 4 recordings of 1-2 min and a 2-file qmt sample, about a minute on a quiet machine
(a smoke test of the script, not figures to quote).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import warnings

import numpy as np

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, ROOT)

import kneejax  # noqa: E402
from kneejax import sim  # noqa: E402

#: length of kneejax.sim's "combined" protocol: about 37.5 s of still and calibration movement, then about 16 s per trial (measured: 5 trials 117.5 s, 30 trials 517.8 s)
_FIXED_S, _TRIAL_S = 37.5, 16.0


def _trials_for(minutes: float) -> int:
    return max(1, int(round((minutes * 60 - _FIXED_S) / _TRIAL_S)))


def make_cohort(folder: str, n: int, minutes: tuple[float, float], seed: int = 0) -> list[dict]:
    """``n`` recordings of ``minutes`` (uniform) at 100 and 128 Hz alternately, as session NPZ files."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        fs = 100.0 if i % 2 == 0 else 128.0
        minutes_i = minutes[1] if i == 0 else rng.uniform(*minutes)  # the first: the longest, for the single-file rows
        d = sim.simulate_session("combined", n_trials=_trials_for(minutes_i), seed=seed * 1000 + i, fs=128.0 if i == 0 else fs)
        path = os.path.join(folder, f"rec{i:03d}.npz")
        sim.save_session(path, d)
        out.append({"path": path, "n": int(len(d["thigh_gyr"])), "fs": float(d["fs"])})
    return out


def _cli(argv: list[str], cache_dir: str) -> float:
    """Wall time (s) of ``python -m kneejax ARGV`` in a fresh process."""
    env = dict(os.environ, KNEEJAX_CACHE_DIR=cache_dir, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("KNEEJAX_NO_CACHE", None)
    # Python's default, as a user's installation has it: modules' bytecode kept in __pycache__
    # (some sandboxes and CI images switch it off, which costs every run 0.2 s of compiling source)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-m", "kneejax", *argv, "--quiet"], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if run.returncode not in (0, 1):
        raise RuntimeError(f"kneejax {' '.join(argv)} failed ({run.returncode}):\n{run.stdout[-2000:]}\n{run.stderr[-2000:]}")
    return wall


#: qmt.headingCorrection's settings in the qmt row (a 1D joint, as qmt_side_by_side): those most
#: accurate on the knee-analog sessions (issue 27: a 16 s window centred on each estimate; its
#: default data rate of 5 Hz, 4 Hz at 128 Hz)
QMT_HEADING = {"windowTime": 16.0, "alignment": "center"}


def _qmt_side_by_side():
    spec = importlib.util.spec_from_file_location("qmt_side_by_side", os.path.join(os.path.dirname(__file__), "qmt_side_by_side.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def qmt_rate(files: list[dict]) -> tuple[float, int] | None:
    """(wall s, samples) of the qmt pipeline on ``files``, or ``None`` without qmt."""
    try:
        import qmt
    except ImportError:
        return None
    side = _qmt_side_by_side()
    t0 = time.perf_counter()
    samples = 0
    for f in files:
        with np.load(f["path"]) as z:
            d = {k: z[k] for k in z.files}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            side.qmt_knee(qmt, d, tuple(d["still"]), tuple(d["hinge_cal"]), side.OLSSON_KNEE, QMT_HEADING)
        samples += len(d["thigh_gyr"])
    return time.perf_counter() - t0, samples


def estimate_rate(n: int = 86_400, repeats: int = 50) -> dict:
    """kneejax.estimate(session, calibration) on one ``n``-sample session: median and best ms; then
    the first call on the same session cut by 500 samples (another length in the same
    :func:`kneejax.shapes.fine_bucket_length` bucket: the compiled estimator again, with a new pad
    and cut), in s."""
    d = sim.simulate_session("combined", n_trials=int(n / 128.0 / 17) + 2, seed=7)  # a little longer than n, then cut
    d = {k: (v[:n] if isinstance(v, np.ndarray) and v.ndim >= 1 and len(v) == len(d["thigh_gyr"]) else v) for k, v in d.items()}
    d["trials"] = np.asarray([t for t in d["trials"] if t[1] <= n])
    if len(d["thigh_gyr"]) < n:
        raise RuntimeError(f"simulated {len(d['thigh_gyr'])} samples, fewer than {n}")
    s = kneejax.validate_session(d, "sim")
    # the simulator's own hinge axes and still gravity: the estimator's speed does not depend on
    # the calibration, and this keeps the hinge fit out of this row
    a, b = d["still"]
    cal = kneejax.Calibration(a0_thigh=np.mean(d["thigh_acc"][a:b], axis=0).astype(np.float32),
                              a0_shank=np.mean(d["shank_acc"][a:b], axis=0).astype(np.float32),
                              n_thigh=np.asarray(d["sim_hinge_thigh"], np.float32), n_shank=np.asarray(d["sim_hinge_shank"], np.float32))
    t0 = time.perf_counter()
    kneejax.estimate(s, cal).fe.block_until_ready()
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        kneejax.estimate(s, cal).fe.block_until_ready()
        times.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    for _ in range(repeats):
        kneejax.Signals.from_session(s)
    convert = (time.perf_counter() - t0) / repeats
    shorter = kneejax.Signals.from_session(s, 0, s.n - 500)
    t0 = time.perf_counter()
    kneejax.estimate(shorter, cal).fe.block_until_ready()
    other = time.perf_counter() - t0
    return {"samples": s.n, "first_s": first, "median_ms": 1e3 * float(np.median(times)), "best_ms": 1e3 * float(np.min(times)),
            "from_session_ms": 1e3 * convert, "other_length_first_s": other}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--small", action="store_true", help="a smoke test of about a minute")
    p.add_argument("--recordings", type=int, default=40)
    p.add_argument("--qmt-sample", type=int, default=8, help="files of the cohort the qmt pipeline runs on")
    p.add_argument("--json", help="also write the figures here")
    p.add_argument("--keep", help="generate the cohort here and keep it (default: a temporary folder)")
    args = p.parse_args(argv)
    n_rec, minutes, n_qmt = (4, (1.0, 2.0), 2) if args.small else (args.recordings, (1.5, 10.0), args.qmt_sample)

    work = tempfile.mkdtemp(prefix="kneejax-cohort-")
    data = args.keep or os.path.join(work, "in")
    os.makedirs(data, exist_ok=True)
    try:
        t0 = time.perf_counter()
        files = make_cohort(data, n_rec, minutes)
        gen_s = time.perf_counter() - t0
        total = sum(f["n"] for f in files)
        one = files[0]
        print(f"cohort: {n_rec} recordings, {total:,} samples ({total / 1e6:.2f} M), "
              f"{min(f['n'] for f in files):,}-{max(f['n'] for f in files):,} samples each; generated in {gen_s:.0f} s", flush=True)

        rows = []
        cold = os.path.join(work, "cache-single")
        out_csv = os.path.join(work, "one.csv")
        single = [one["path"], "--out", out_csv]
        rows.append(("one file, CLI, cold cache", one["n"], _cli(["estimate", *single], cold)))
        rows.append(("one file, CLI, warm cache (median of 3)", one["n"], float(np.median([_cli(["estimate", *single], cold) for _ in range(3)]))))
        rows.append(("one file, CLI, --no-cache", one["n"], _cli(["estimate", *single, "--no-cache"], cold)))
        print(*(f"  {r[0]}: {r[2]:.1f} s" for r in rows), sep="\n", flush=True)

        cache_b = os.path.join(work, "cache-batch")
        out_dir = os.path.join(work, "out")
        rows.append((f"{n_rec} recordings, batch, cold cache", total, _cli(["estimate", data, "--out-dir", out_dir], cache_b)))
        rows.append((f"{n_rec} recordings, batch, warm cache", total, _cli(["estimate", data, "--out-dir", out_dir, "--force"], cache_b)))
        # the same warm batch with one calibration for all (--calibration): the pipeline without the
        # per-recording calibration, to tell the two costs apart
        rows.append((f"{n_rec} recordings, batch, warm, one --calibration for all", total,
                     _cli(["estimate", data, "--out-dir", out_dir, "--force", "--calibration", one["path"]], cache_b)))
        print(*(f"  {r[0]}: {r[2]:.1f} s" for r in rows[-3:]), sep="\n", flush=True)

        sample = files[1:1 + n_qmt] if len(files) > n_qmt else files
        q = qmt_rate(sample)
        if q is not None:
            rows.append((f"qmt pipeline, {len(sample)} of the recordings", q[1], q[0]))
        os.environ["KNEEJAX_CACHE_DIR"] = os.path.join(work, "cache-library")  # its first call: cold
        est = estimate_rate()
        rows.append((f"kneejax.estimate(session), {est['samples']:,} samples (median of 50)", est["samples"], est["median_ms"] / 1e3))

        qmt_rate_s = q[1] / q[0] if q is not None else None
        print()
        print(f"Machine: {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}, Python {platform.python_version()}, "
              f"jax {__import__('jax').__version__}, devices {__import__('jax').devices()}; load average {os.getloadavg()[0]:.1f}")
        print()
        print("| case | samples | wall s | samples/s | x qmt |")
        print("|---|---:|---:|---:|---:|")
        for name, samples, wall in rows:
            rate = samples / wall
            ratio = f"{rate / qmt_rate_s:.1f}" if qmt_rate_s else ""
            print(f"| {name} | {samples:,} | {wall:.3f} | {rate:,.0f} | {ratio} |")
        print()
        print(f"kneejax.estimate: first call {est['first_s']:.2f} s, median {est['median_ms']:.1f} ms, best {est['best_ms']:.1f} ms "
              f"({est['samples'] / est['median_ms'] / 1e3:.1f} M samples/s median, {est['samples'] / est['best_ms'] / 1e3:.1f} best); "
              f"Signals.from_session of the same session again: {est['from_session_ms']:.3f} ms; "
              f"first call on {est['samples'] - 500:,} samples (another length): {est['other_length_first_s']:.2f} s")
        if args.json:
            with open(args.json, "w") as f:
                json.dump({"rows": [{"case": r[0], "samples": r[1], "wall_s": r[2]} for r in rows], "estimate": est,
                           "recordings": files, "load_average": os.getloadavg()}, f, indent=1)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
