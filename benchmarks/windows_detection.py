"""Automatic calibration windows (kneejax.windows) on recordings of every kind: what is found, how fast.

    PYTHONPATH=. .venv/bin/python benchmarks/windows_detection.py [--seeds 1 2 3 4] [--minutes 10]

Prints, per recording: the detected ``hinge_cal`` (or ``none``: no flexion-only movement), the
hinge residual of that window or of the most hinge-like 8 s (a fraction of the RMS rate; at most
3% for 10 s counts as flexion-only), whether the detection matches the recording's own
flexion-only movement where it has one, and the seconds :func:`kneejax.windows.fill_windows` took.

Recordings: the shipped knee-analog sessions (``data/*.npz``, their designed calibration), the
human-leg simulator's movements (``kneejax.sim_human``, where present) without and with a
flexion-only movement, and the qmt example's knees (``../shared/data/qmt``, where present).
``--minutes``: also time a long recording (walking, that many minutes).
"""

from __future__ import annotations

import argparse
import glob
import os
import time
import warnings

import numpy as np

from kneejax import windows
from kneejax.readers import read_qmt_mat

HERE = os.path.dirname(os.path.abspath(__file__))
QMT = os.path.join(HERE, "..", "..", "shared", "data", "qmt", "full_body_example_data.mat")


def _row(name: str, d: dict, true_hinge=None) -> None:
    bare = {k: v for k, v in d.items() if k not in ("still", "hinge_cal")}
    t0 = time.perf_counter()
    try:
        _, rep = windows.fill_windows(bare, source=name)
    except Exception as e:  # a recording without usable movement: say so, go on
        print(f"{name:34s} error: {e}")
        return
    dt = time.perf_counter() - t0
    fs = rep.fs
    h = rep.hinge_cal
    found = "none" if h is None else f"{h[0] / fs:6.1f}-{h[1] / fs:6.1f} s"
    res = "" if rep.hinge_residual is None else f"{100 * rep.hinge_residual:5.1f}%"
    match = ""
    if true_hinge is not None:
        a, b = (int(x) for x in true_hinge)
        overlap = 0 if h is None else max(0, min(b, h[1]) - max(a, h[0])) / (b - a)
        match = f"true {a / fs:5.1f}-{b / fs:5.1f} s, {100 * overlap:3.0f}% found"
    print(f"{name:34s} hinge_cal {found:17s} residual {res:7s} still {rep.still[0] / fs:5.1f}-{rep.still[1] / fs:5.1f} s  "
          f"{dt:5.2f} s  {match}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    p.add_argument("--minutes", type=float, default=0.0)
    args = p.parse_args()
    warnings.simplefilter("ignore")
    for f in sorted(glob.glob(os.path.join(HERE, "..", "data", "*.npz"))):
        with np.load(f) as z:
            d = {k: z[k] for k in z.files}
        _row(f"data/{os.path.basename(f)}", d, d["hinge_cal"])
    try:
        from kneejax import sim_human as sh
    except ImportError:
        sh = None
        print("kneejax.sim_human not in this tree: simulated human recordings skipped")
    if sh is not None:
        for seed in args.seeds:
            for movement in sh.HUMAN_MOVEMENTS:
                _row(f"human {movement} s{seed}", sh.simulate_human(movement, seed=seed, duration_s=30))
            d = sh.simulate_human("walking", seed=seed, duration_s=30, calibration_movement=True)
            _row(f"human flexion+walking s{seed}", d, d["hinge_cal"])
    if os.path.exists(QMT):
        for side in ("left", "right"):
            _row(f"qmt example, {side} knee", read_qmt_mat(QMT, side=side))
    else:
        print(f"{QMT}: not found, the qmt recording skipped")
    if args.minutes > 0 and sh is not None:
        d = sh.simulate_human("walking", seed=1, duration_s=60 * args.minutes)
        _row(f"human walking {args.minutes:g} min", d)


if __name__ == "__main__":
    main()
