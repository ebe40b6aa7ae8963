"""The movement calibration's hinge axes, ``axes="fit"`` against ``"sagittal"``, on simulated people (docs/calibration.md).

    PYTHONPATH=. python benchmarks/movement_axes.py [--movements walking drop_landing ...] [--seeds 1 2 ...]
                                                    [--correction tracked] [--truth functional|mocap] [--side right|left]

Sessions: :func:`kneejax.sim_human.simulate_human` without a calibration movement (consumer
sensors, 30 s), windows as ``kneejax estimate`` fills them (``benchmarks/human.py``), then
``kneejax.calibrate(session, axes=...)`` and ``kneejax.estimate`` with ``--correction``. Per
movement: hinge-axis errors (deg, thigh / shank, mean over the subjects), RMS FE / IE / AA over the
movement bouts (root mean square over the subjects), and in how many subjects AA got better by
``"sagittal"`` (and worse by more than 0.3 deg). ``"auto"``, the default, picks ``"sagittal"`` for
every one of these sessions (their fit residuals are 4-11% of the rates).
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from human import axis_error_deg, bout_mask, estimate_padded, with_windows  # noqa: E402

import kneejax  # noqa: E402
from kneejax import sim_human  # noqa: E402
from kneejax.corrections import CORRECTIONS  # noqa: E402


def session_errors(d: dict, axes: str, correction: str) -> tuple[np.ndarray, tuple[float, float]]:
    """RMS FE / IE / AA over the bouts and the hinge-axis errors (thigh, shank) of one calibration."""
    dd, _ = with_windows(d)
    s = kneejax.validate_session(dd, source="human")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = kneejax.calibrate(s, axes=axes)
    ang = np.asarray(estimate_padded(s, cal, kneejax.Params(correction=correction)).angles, np.float64)
    m = bout_mask(d)
    rms = np.sqrt(np.mean((ang[m] - np.asarray(d["truth_deg"])[m]) ** 2, axis=0))
    return rms, (axis_error_deg(cal.n_thigh, d["true_n_thigh"]), axis_error_deg(cal.n_shank, d["true_n_shank"]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--movements", nargs="+", default=["walking", "drop_landing", "cutting", "stairs", "sit_to_stand"],
                   choices=sim_human.HUMAN_MOVEMENTS)
    p.add_argument("--seeds", type=int, nargs="+", default=list(range(1, 11)))
    p.add_argument("--correction", default="tracked", choices=CORRECTIONS)
    p.add_argument("--truth", default="functional", choices=["functional", "mocap"])
    p.add_argument("--side", default="right", choices=["right", "left"])
    a = p.parse_args(argv)
    print("| movement | axes | hinge err T / S | RMS FE / IE / AA | AA better / worse (subjects) |")
    print("|---|---|---|---|---|")
    for mv in a.movements:
        res = {"fit": [], "sagittal": []}
        for seed in a.seeds:
            d = sim_human.simulate_human(mv, seed, duration_s=30.0, truth=a.truth, side=a.side)
            for axes in res:
                res[axes].append(session_errors(d, axes, a.correction))
            print(f"  {mv} seed {seed}", file=sys.stderr, flush=True)
        aa = {k: np.array([r[0][2] for r in v]) for k, v in res.items()}
        for axes, rows in res.items():
            rms = np.sqrt(np.mean([r[0] ** 2 for r in rows], axis=0))
            ax = np.mean([r[1] for r in rows], axis=0)
            tally = "" if axes == "fit" else f"{int(np.sum(aa['sagittal'] < aa['fit']))} / {int(np.sum(aa['sagittal'] > aa['fit'] + 0.3))} of {len(rows)}"
            print(f"| {mv} | {axes} | {ax[0]:.1f} / {ax[1]:.1f} | {rms[0]:.2f} / {rms[1]:.2f} / {rms[2]:.2f} | {tally} |")
    print(f"\nConsumer sensors, no calibration movement, 30 s, truth {a.truth}, {a.side} knee, correction {a.correction}, "
          f"seeds {a.seeds}. Made by `python benchmarks/movement_axes.py {' '.join(argv if argv is not None else sys.argv[1:])}`.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
