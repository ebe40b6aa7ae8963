"""A lab's convention learned once, used for everyone: leave-one-person-out ``kneejax tune`` on
simulated people scored against a lab's landmark truth (issue 26, part 5).

    python benchmarks/lab_convention.py [--seeds 1 2 3 4 5 6] [--duration 30] [--lab-turn medial-posterior medial-anterior person]
                                        [--steps 12] [--patience 5] [--superior] [--json OUT]

**People.** :func:`kneejax.sim_human.simulate_human` with ``truth="lab"``, consumer sensors, no
flexion-only movement (the IMU-only recordings a lab wants angles from for the rest of its people):
odd seeds a cutting on the right knee, even seeds a drop landing on the left knee (the two kinds
of sports recording of issue 26), as the simulator writes them (``sim_side`` names the knee, the
truth in kneejax's computed convention). ``--lab-turn`` (:data:`kneejax.sim_human.LAB_TURNS`):
the lab's landmark ``X`` turned from the flexion axis one way for all its people
(``medial-posterior``, as the real walking's lab frames are from kneejax's axes, docs/human.md;
or ``medial-anterior``), or each person's own way (``person``: people from many labs).

**Per held-out person**: ``kneejax tune`` on all the others with that person as ``--holdout``
(``--correction auto``, ``--steps``, ``--patience``, ``--superior`` passed on), through kneejax's
command line in a process of its own, as a user runs it. From its
PARAMS.json: the held-out person's RMS error over the bouts (FE / IE / AA, deg) with the defaults
(what ``kneejax estimate`` gives) and with the fitted parameters (``kneejax estimate --params
P.json``), the change of their mean, and the fitted hinge-axis offsets (deg about the anatomical
``Y`` / ``Z``, thigh and shank, right-knee form, mirrored on a left knee). Pooled per mode: the
mean over the held-out people.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from kneejax import sim, sim_human

#: seed parity -> (movement, knee): the issue's two sports recordings
KINDS = {1: ("cutting", "right"), 0: ("drop_landing", "left")}


def person(seed: int) -> tuple[str, str]:
    """``(movement, knee)`` of the person ``seed``."""
    return KINDS[seed % 2]


def write_people(folder: str, seeds, duration_s: float, lab_turn) -> dict[int, str]:
    """The people's sessions as NPZ files in ``folder``: ``{seed: path}``."""
    paths = {}
    for seed in seeds:
        movement, knee = person(seed)
        paths[seed] = os.path.join(folder, f"{movement}_{knee}_{seed}.npz")
        sim.save_session(paths[seed], sim_human.simulate_human(movement, seed, side=knee, truth="lab",
                                                               duration_s=duration_s, lab_turn=lab_turn))
    return paths


def tune_fold(train: list[str], held: str, out: str, args) -> dict:
    """``kneejax tune TRAIN --holdout HELD`` as a user runs it (its own process: the folds' compiled
    programs come from kneejax's cache, and no fold's memory stays); the held-out figures of its
    PARAMS.json."""
    argv = [sys.executable, "-m", "kneejax", "tune", *train, "--holdout", held, "--out", out,
            "--steps", str(args.steps), "--patience", str(args.patience)] + (["--superior"] if args.superior else [])
    run = subprocess.run(argv, capture_output=True, text=True)
    if run.returncode != 0:
        raise RuntimeError(f"{' '.join(argv[1:])} exited with {run.returncode}:\n{(run.stdout + run.stderr)[-2000:]}")
    with open(out) as f:
        p = json.load(f)
    per = p["meta"]["session_rms_deg"]["held-out"]
    before, after = (np.asarray(per[col][held]) for col in ("paper's defaults", "gradient fit"))
    off = p["calibration"]["hinge_offsets_deg"]
    return {"defaults": before.tolist(), "tuned": after.tolist(),
            "change_pct": float(100 * (after.mean() - before.mean()) / before.mean()),
            "hinge_offsets_deg": {seg: list(off[seg]) for seg in ("thigh", "shank")}, "correction": p["params"]["correction"]}


def run(args) -> dict:
    """Every mode's folds: ``{mode: {seed: fold}}``."""
    out = {}
    for mode in args.lab_turn:
        with tempfile.TemporaryDirectory() as tmp:
            paths = write_people(tmp, args.seeds, args.duration, sim_human.LAB_TURNS[mode])
            folds = {}
            for seed in args.seeds:
                t0 = time.perf_counter()
                train = [paths[s] for s in args.seeds if s != seed]
                folds[seed] = tune_fold(train, paths[seed], os.path.join(tmp, f"P_{seed}.json"), args)
                print(f"  {mode}: held out {seed}, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        out[mode] = folds
    return out


def _three(v) -> str:
    return " / ".join(f"{x:.2f}" for x in v)


def table(res: dict) -> str:
    """One row per held-out person and mode, and each mode's mean."""
    lines = ["| landmark X turned | held out | defaults FE / IE / AA | tuned on the others | change | "
             "fitted hinge offsets about Y / Z, thigh; shank (deg) |", "|---|---|---|---|---:|---|"]
    for mode, folds in res.items():
        for seed, f in folds.items():
            movement, knee = person(seed)
            off = "; ".join(" / ".join(f"{x:+.1f}" for x in f["hinge_offsets_deg"][seg]) for seg in ("thigh", "shank"))
            lines.append(f"| {mode} | {seed} ({movement}, {knee}) | {_three(f['defaults'])} | {_three(f['tuned'])} | "
                         f"{f['change_pct']:+.0f}% | {off} |")
        before = np.mean([f["defaults"] for f in folds.values()], axis=0)
        after = np.mean([f["tuned"] for f in folds.values()], axis=0)
        lines.append(f"| {mode} | **mean of {len(folds)}** | {_three(before)} | {_three(after)} | "
                     f"{100 * (after.mean() - before.mean()) / before.mean():+.0f}% | |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6], help="the people (at least 2; odd: cutting, right knee)")
    p.add_argument("--duration", type=float, default=30.0, help="movement seconds per person (cutting needs 14)")
    p.add_argument("--lab-turn", nargs="+", default=list(sim_human.LAB_TURNS), choices=list(sim_human.LAB_TURNS),
                   help="the landmark frames turned one way for everyone (one lab), or each person's own way")
    p.add_argument("--steps", type=int, default=12, help="kneejax tune --steps")
    p.add_argument("--patience", type=int, default=5, help="kneejax tune --patience")
    p.add_argument("--superior", action="store_true", help="kneejax tune --superior")
    p.add_argument("--json", help="write the figures here")
    a = p.parse_args(argv)
    a.seeds = list(dict.fromkeys(a.seeds))  # one file per person
    if len(a.seeds) < 2:
        p.error("--seeds: at least two people (one held out, the others trained on)")
    res = run(a)
    cmd = "python benchmarks/lab_convention.py " + " ".join(argv if argv is not None else sys.argv[1:])
    print(f"{table(res)}\n\nRMS error over the bouts against the lab's truth, deg; consumer sensors, {a.duration:g} s, "
          f"no flexion-only movement. Made by `{cmd.strip()}`.")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({mode: {str(k): v for k, v in folds.items()} for mode, folds in res.items()}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
