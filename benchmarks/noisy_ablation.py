"""Where the ``noisy`` scenario's error comes from: one error source at a time (failure 4 of docs/corrections.md).

    .venv/bin/python benchmarks/noisy_ablation.py [--seeds 1 2] [--factors NAME ...]

Each row simulates ``scenarios.noisy``'s sessions (combined 3D trials, 4 per session) with one
field of :meth:`kneejax.sim.SensorProfile.consumer` set to the ideal (or Opal-like) value; the motion,
mounting and random draws are the same (the simulator seeds each stream separately). For each row,
four calibrations: kneejax's own, and with the true hinge axes, the true superior axes (the
still-period mean specific force turned onto the true superior axis, its magnitude kept) or both
from the simulator. Each is scored with the ``paper`` correction and with the true correction
(``exact C``, as in ``benchmarks/corrections.py``). RMS FE / IE / AA in degrees over the trials,
pooled over the seeds; ``cal err``: angle of the estimated hinge / superior axes from the true ones,
thigh / shank, degrees (mean over the seeds).
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from corrections import score_exact

import kneejax
from kneejax import evaluation as reproduce
from kneejax import sim
from kneejax.calibration import Calibration

C = sim.SensorProfile.consumer()
OPAL = sim.SensorProfile()
FACTORS = {
    "consumer (noisy)": C,
    "gyro bias 0": C._replace(gyr_bias=0.0, gyr_bias_rw=0.0),
    "gyro scale, misalignment 0": C._replace(gyr_scale=0.0, gyr_misalign=0.0),
    "acc bias 0": C._replace(acc_bias=0.0),
    "acc scale, misalignment 0": C._replace(acc_scale=0.0, acc_misalign=0.0),
    "gyro, acc noise Opal-like": C._replace(gyr_noise=OPAL.gyr_noise, acc_noise=OPAL.acc_noise),
    "vendor tilt 0": C._replace(vendor_tilt=0.0),
    "vendor drift, random walk Opal-like": C._replace(vendor_heading_drift=OPAL.vendor_heading_drift,
                                                      vendor_heading_rw=OPAL.vendor_heading_rw),
    "vendor: heading offset only": C._replace(vendor_tilt=0.0, vendor_heading_drift=(0.0, 0.0), vendor_heading_rw=0.0),
}
CALS = ("kneejax", "true hinge", "true superior", "true both")


def with_true_axes(d, cal, hinge, superior):
    """``cal`` with the simulator's hinge and/or superior axes (sensor frames)."""
    def f(k):
        return jnp.asarray(d[k], jnp.float32)
    nt, ns = (f("sim_hinge_thigh"), f("sim_hinge_shank")) if hinge else (cal.n_thigh, cal.n_shank)
    at, as_ = cal.a0_thigh, cal.a0_shank
    if superior:
        at, as_ = jnp.linalg.norm(at) * f("sim_superior_thigh"), jnp.linalg.norm(as_) * f("sim_superior_shank")
    return Calibration(a0_thigh=at, a0_shank=as_, n_thigh=nt, n_shank=ns)


def _deg(u, v):
    u, v = np.asarray(u, np.float64), np.asarray(v, np.float64)
    return float(np.degrees(np.arccos(np.clip(abs(u @ v) / np.linalg.norm(u) / np.linalg.norm(v), -1, 1))))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    p.add_argument("--factors", nargs="+", default=list(FACTORS), choices=list(FACTORS))
    a = p.parse_args(argv)
    def fmt(v):
        return " / ".join(f"{x:.2f}" for x in np.sqrt(np.mean(np.square(v), axis=0)))
    print("| error source changed | calibration | paper | exact C | cal err hinge T / S, superior T / S |")
    print("|---|---|---|---|---|")
    for name in a.factors:
        rows = {}
        for seed in a.seeds:
            d = sim.simulate_session("combined", n_trials=4, seed=seed, profile=FACTORS[name])
            s = kneejax.validate_session(d, source=f"{name}:{seed}")
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cal = kneejax.calibrate(s)
            rows.setdefault("err", []).append([_deg(cal.n_thigh, d["sim_hinge_thigh"]), _deg(cal.n_shank, d["sim_hinge_shank"]),
                                               _deg(cal.a0_thigh, d["sim_superior_thigh"]), _deg(cal.a0_shank, d["sim_superior_shank"])])
            for c in CALS:
                cc = with_true_axes(d, cal, c in ("true hinge", "true both"), c in ("true superior", "true both"))
                m = reproduce.evaluate_session(s, params=kneejax.Params(correction="paper"), calibration=cc)["corrected"].as_dict()
                rows.setdefault((c, "paper"), []).append([m[x]["rms"] for x in ("FE", "IE", "AA")])
                rows.setdefault((c, "exact"), []).append(score_exact(d, cc))
        err = " / ".join(f"{x:.2f}" for x in np.mean(rows["err"], axis=0))
        for c in CALS:
            print(f"| {name} | {c} | {fmt(rows[(c, 'paper')])} | {fmt(rows[(c, 'exact')])} | {err if c == 'kneejax' else ''} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
