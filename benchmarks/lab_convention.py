"""A lab's convention learned once, used for everyone: leave-one-person-out ``kneejax tune`` on
simulated people scored against a lab's landmark truth, and one knee of a real walking recording
held out from the other (issue 26, part 5).

    python benchmarks/lab_convention.py [--seeds 1 2 3 4 5 6] [--duration 30] [--lab-turn [medial-posterior medial-anterior person]]
                                        [--folds lopo|pairs] [--steps 12] [--patience 5] [--superior] [--offsets auto|each|shared-y] [--min-time-constant 1]
                                        [--cross-validate] [--real-walking DIR | --no-real-walking] [--json OUT]

**People.** :func:`kneejax.sim_human.simulate_human` with ``truth="lab"``, consumer sensors (or
``--sensors``, ``--vendor-heading`` and the person's options of
:func:`kneejax.sim_human.add_person_arguments`), no flexion-only movement (the IMU-only
recordings a lab wants angles from for the rest of its people): odd seeds a cutting on the right
knee, even seeds a drop landing on the left knee (the two kinds of sports recording of issue 26),
as the simulator writes them (``sim_side`` names the knee, the truth in kneejax's computed
convention). ``--lab-turn`` (:data:`kneejax.sim_human.LAB_TURNS`):
the lab's landmark ``X`` turned from the flexion axis one way for all its people
(``medial-posterior``, as the real walking's lab frames are from kneejax's axes, docs/human.md;
or ``medial-anterior``), or each person's own way (``person``: people from many labs).

**Per held-out person**: ``kneejax tune`` on all the others with that person as ``--holdout``
(``--folds lopo``), or on one person of the other movement and knee (``--folds pairs``: 1 with 2,
3 with 4, ..., both ways; issue 26's held-back case of one labelled recording), with
``--correction auto``, and ``--steps``, ``--patience``, ``--superior``, ``--offsets``, ``--min-time-constant`` passed on, through kneejax's
command line in a process of its own, as a user runs it (``--cross-validate``: with
``--cross-validate report`` where a fold trains on two or more people; the table then also
says what that found inside the training set, and the held-out change of what ``guard`` writes
from it: the fit where the training people gained held out, the defaults where they did not). From its
PARAMS.json: the held-out person's RMS error over the bouts (FE / IE / AA, deg) with the defaults
(what ``kneejax estimate`` gives) and with the fitted parameters (``kneejax estimate --params
P.json``), the change of their mean, the correlation of IE and AA with the truth both ways
(:func:`held_out_r`, from ``kneejax estimate``'s CSV), and the fitted hinge-axis offsets (deg about the anatomical
``Y`` / ``Z``, thigh and shank, right-knee form, mirrored on a left knee). Pooled per mode: the
mean over the held-out people.

**Real walking** (``../shared/data/gaittoolbox``, benchmarks/real_walking.py; left out with a note
where it is missing, or with ``--no-real-walking``): the left knee (thigh ``00B40C45``, shank
``00B40BA5``) and the right (``00B40C3C``, ``00B40C35``), each as ``kneejax estimate --thigh --shank``
reads it, stored as a lab would (:func:`walking_session`): ``truth_deg`` the Vicon knee angles
signed for the knee, minus their mean over the stand, ``trials`` the walking window with truth,
``knee`` the side. Trained on one knee, the other held out, both ways.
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
from kneejax.angles import knee_signs
from kneejax.corrections.smoother import MIN_TIME_CONSTANT_S
from kneejax.evaluation import trial_mask
from kneejax.metrics import agreement
from kneejax.session import load_session
from tuning.knees import knee_in_file
from tuning.loss import OFFSETS

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import real_walking  # noqa: E402 - a sibling script

#: the mode name of the real walking's folds
REAL = "real walking"
#: seed parity -> (movement, knee): the issue's two sports recordings
KINDS = {1: ("cutting", "right"), 0: ("drop_landing", "left")}


def person(seed: int) -> tuple[str, str]:
    """``(movement, knee)`` of the person ``seed``."""
    return KINDS[seed % 2]


def write_people(folder: str, seeds, duration_s: float, lab_turn, **simulator) -> dict[int, str]:
    """The people's sessions as NPZ files in ``folder``: ``{seed: path}``; ``simulator``: further
    :func:`kneejax.sim_human.simulate_human` options (:func:`kneejax.sim_human.person_options`)."""
    paths = {}
    for seed in seeds:
        movement, knee = person(seed)
        paths[seed] = os.path.join(folder, f"{movement}_{knee}_{seed}.npz")
        sim.save_session(paths[seed], sim_human.simulate_human(movement, seed, side=knee, truth="lab",
                                                               duration_s=duration_s, lab_turn=lab_turn, **simulator))
    return paths


def walking_session(data: str, knee: str, folder: str) -> str:
    """One knee of the real walking as a labelled session NPZ in ``folder`` (module docstring); its path."""
    from scipy.io import loadmat

    _, cols = real_walking.read_vicon_csv(os.path.join(data, "vicon", f"{real_walking.TRIAL}.csv"))
    mat = loadmat(os.path.join(data, "rawvicon", f"{real_walking.TRIAL}.mat"), simplify_cells=True)
    _, _, thigh, shank = next(p for p in real_walking.PAIRS if p[1] == knee)
    d, session, start = real_walking.load_pair(data, thigh, shank)
    truth = real_walking.truth_angles(*(real_walking.quat_matrix(cols[c]) for c in real_walking.CSV_SEGMENTS[knee]), knee)
    stand = real_walking.truth_angles(*(r[slice(*session.still)] for r in real_walking.raw_segments(mat, knee)), knee).mean(axis=0)
    full = np.zeros((len(d["thigh_gyr"]), 3))
    full[start:start + len(truth)] = truth - stand
    keep = {k: v for k, v in d.items() if isinstance(v, np.ndarray) or np.isscalar(v)}
    path = os.path.join(folder, f"walking_{knee}.npz")
    np.savez(path, **keep, truth_deg=full, trials=np.array([[start, start + len(truth)]]), still=np.asarray(session.still), knee=knee)
    return path


def real_walking_folds(data: str, args) -> dict:
    """Trained on one knee of the real walking, the other held out, both ways: ``{held-out knee: fold}``."""
    with tempfile.TemporaryDirectory() as tmp:
        paths = {knee: walking_session(data, knee, tmp) for knee in ("left", "right")}
        return {held: tune_fold([paths[train]], paths[held], os.path.join(tmp, f"P_{held}.json"), args)
                for held, train in (("right", "left"), ("left", "right"))}


def tune_fold(train: list[str], held: str, out: str, args) -> dict:
    """``kneejax tune TRAIN --holdout HELD`` as a user runs it (its own process: the folds' compiled
    programs come from kneejax's cache, and no fold's memory stays); the held-out figures of its
    PARAMS.json. With ``--cross-validate`` (two or more training recordings) also what that found
    inside the training set (``cv``: its gain, recordings better, what ``guard`` writes) and the
    held-out figures of what ``guard`` writes (``guarded``: the defaults' where it found no gain)."""
    cross = args.cross_validate and len(train) > 1
    argv = [sys.executable, "-m", "kneejax", "tune", *train, "--holdout", held, "--out", out,
            "--steps", str(args.steps), "--patience", str(args.patience), "--offsets", args.offsets,
            "--min-time-constant", str(args.min_time_constant)] + (["--superior"] if args.superior else []) + \
        (["--cross-validate", "report"] if cross else [])
    run = subprocess.run(argv, capture_output=True, text=True)
    if run.returncode != 0:
        raise RuntimeError(f"{' '.join(argv[1:])} exited with {run.returncode}:\n{(run.stdout + run.stderr)[-2000:]}")
    with open(out) as f:
        p = json.load(f)
    per = p["meta"]["session_rms_deg"]["held-out"]
    before, after = (np.asarray(per[col][held]) for col in ("paper's defaults", "gradient fit"))
    off = p["calibration"]["hinge_offsets_deg"]
    if cross:
        cv = p["meta"]["cross_validation"]
        cv = {"gain": cv["gain"], "n_better": cv["n_better"], "of": len(train), "learns": cv["learns"],
              "changes": [r["change"] for r in cv["recordings"].values()]}
    return {"defaults": before.tolist(), "tuned": after.tolist(),
            **({"cv": cv, "guarded": (after if cv["learns"] else before).tolist()} if cross else {}),
            "r_defaults": held_out_r(held, None, out + ".csv"), "r_tuned": held_out_r(held, out, out + ".csv"),
            "change_pct": float(100 * (after.mean() - before.mean()) / before.mean()),
            "hinge_offsets_deg": {seg: list(off[seg]) for seg in ("thigh", "shank")}, "correction": p["params"]["correction"],
            "settings": p["params"].get(p["params"]["correction"], {})}


def held_out_r(held: str, params: str | None, csv: str) -> list[float]:
    """The held-out person's correlation of FE / IE / AA with its truth over its trials (pooled, both
    in kneejax's computed convention),
    from ``kneejax estimate HELD [--params P] --out CSV`` as a user runs it: whether the angles
    follow the knee or only sit near its mean (a correction that follows the hinge model sample
    by sample flattens IE and AA: a smaller RMS, r near 0)."""
    argv = [sys.executable, "-m", "kneejax", "estimate", held, "--out", csv] + (["--params", params] if params else [])
    run = subprocess.run(argv, capture_output=True, text=True)
    if run.returncode != 0:
        raise RuntimeError(f"{' '.join(argv[1:])} exited with {run.returncode}:\n{(run.stdout + run.stderr)[-2000:]}")
    knee, session = knee_in_file(held), load_session(held)  # the CSV is signed for the knee, the truth as the file says
    angles = np.loadtxt(csv, delimiter=",", skiprows=1, usecols=(1, 2, 3)) * np.asarray(knee_signs(knee.side))
    return [float(r) for r in agreement(angles, session.truth_deg * knee.truth_signs(), trial_mask(session)).r]


def training_seeds(seed: int, seeds: list[int], folds: str) -> list[int]:
    """Whom the fold that holds ``seed`` out trains on: everyone else (``lopo``), or the one person of
    the other movement and knee next to it (``pairs``: 1 with 2, 3 with 4, ...; the issue's held-back
    case, one labelled recording of one sport and knee, the other held out)."""
    if folds == "lopo":
        return [s for s in seeds if s != seed]
    return [seed + 1 if seed % 2 else seed - 1]


def run(args) -> dict:
    """Every mode's folds: ``{mode: {seed: fold}}``."""
    out = {}
    for mode in args.lab_turn:
        with tempfile.TemporaryDirectory() as tmp:
            paths = write_people(tmp, args.seeds, args.duration, sim_human.LAB_TURNS[mode], **sim_human.person_options(args))
            folds = {}
            for seed in args.seeds:
                t0 = time.perf_counter()
                train = [paths[s] for s in training_seeds(seed, args.seeds, args.folds)]
                folds[seed] = tune_fold(train, paths[seed], os.path.join(tmp, f"P_{seed}.json"), args)
                print(f"  {mode}: held out {seed}, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        out[mode] = folds
    if args.real_walking is not None:
        out[REAL] = real_walking_folds(args.real_walking, args)
    return out


def _three(v) -> str:
    return " / ".join(f"{x:.2f}" for x in v)


def _r(before, after) -> str:
    return " / ".join(f"{before[k]:+.2f} -> {after[k]:+.2f}" for k in (1, 2))


def _change(before, after) -> str:
    before, after = np.mean(before), np.mean(after)
    return f"{100 * (after - before) / before:+.0f}%"


def _guard(f: dict) -> str:
    """A fold's cross-validation cells: its gain inside the training set (recordings better) and the
    held-out change of what ``--cross-validate guard`` writes; blank without one."""
    if "cv" not in f:
        return " | |"
    cv = f["cv"]
    return (f" {100 * cv['gain']:+.0f}% ({cv['n_better']} of {cv['of']}): {'fit' if cv['learns'] else 'defaults'} | "
            f"{_change(f['defaults'], f['guarded'])} |")


def table(res: dict) -> str:
    """One row per held-out person and mode, and each mode's mean; where any fold was
    cross-validated (``--cross-validate``), two more columns (:func:`_guard`)."""
    cross = any("cv" in f for folds in res.values() for f in folds.values())
    lines = ["| landmark X turned | held out | defaults FE / IE / AA | tuned | change | r IE / AA, defaults -> tuned | "
             "fitted hinge offsets about Y / Z, thigh; shank (deg) |"
             + (" cross-validated in the training set: gain (better): guard writes | guarded change |" if cross else ""),
             "|---|---|---|---|---:|---|---|" + ("---|---:|" if cross else "")]
    for mode, folds in res.items():
        for seed, f in folds.items():
            off = "; ".join(" / ".join(f"{x:+.1f}" for x in f["hinge_offsets_deg"][seg]) for seg in ("thigh", "shank"))
            who = f"{seed} knee (trained on the other)" if mode == REAL else f"{seed} ({', '.join(person(seed))})"
            lines.append(f"| {mode} | {who} | {_three(f['defaults'])} | {_three(f['tuned'])} | "
                         f"{f['change_pct']:+.0f}% | {_r(f['r_defaults'], f['r_tuned'])} | {off} |" + (_guard(f) if cross else ""))
        before, after, r0, r1 = (np.mean([f[k] for f in folds.values()], axis=0) for k in ("defaults", "tuned", "r_defaults", "r_tuned"))
        guarded = [f["guarded"] for f in folds.values() if "guarded" in f]
        kept = sum(f["cv"]["learns"] for f in folds.values() if "cv" in f)
        tail = (f" fit on {kept} of {len(guarded)} | {_change(before, np.mean(guarded, axis=0))} |" if guarded and len(guarded) == len(folds)
                else " | |")
        lines.append(f"| {mode} | **mean of {len(folds)}** | {_three(before)} | {_three(after)} | "
                     f"{_change(before, after)} | {_r(r0, r1)} | |" + (tail if cross else ""))
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6], help="the people (at least 2; odd: cutting, right knee)")
    p.add_argument("--duration", type=float, default=30.0, help="movement seconds per person (cutting needs 14)")
    p.add_argument("--lab-turn", nargs="*", default=list(sim_human.LAB_TURNS), choices=list(sim_human.LAB_TURNS),
                   help="the landmark frames turned one way for everyone (one lab), or each person's own way; none: no simulated people")
    sim_human.add_person_arguments(p, "the simulated people: ")
    p.add_argument("--folds", choices=("lopo", "pairs"), default="lopo",
                   help="lopo: each person held out, the others trained on; pairs: trained on one person, held out the "
                        "next of the other movement and knee (1 and 2, 3 and 4, ...), both ways")
    p.add_argument("--steps", type=int, default=12, help="kneejax tune --steps")
    p.add_argument("--patience", type=int, default=5, help="kneejax tune --patience")
    p.add_argument("--superior", action="store_true", help="kneejax tune --superior")
    p.add_argument("--offsets", choices=OFFSETS, default="auto", help="kneejax tune --offsets")
    p.add_argument("--min-time-constant", type=float, default=MIN_TIME_CONSTANT_S, help="kneejax tune --min-time-constant")
    p.add_argument("--cross-validate", action="store_true",
                   help="kneejax tune --cross-validate report in each fold of two or more training recordings (not --folds pairs, "
                   "nor the real walking's): the held-out figures of what --cross-validate guard would write beside the fit's")
    p.add_argument("--real-walking", default=real_walking.DATA, metavar="DIR", help="the gaittoolbox folder (default ../shared/data/gaittoolbox)")
    p.add_argument("--no-real-walking", dest="real_walking", action="store_const", const=None, help="leave the real walking out")
    p.add_argument("--json", help="write the figures here")
    a = p.parse_args(argv)
    if a.real_walking is not None and not os.path.isdir(a.real_walking):
        print(f"{a.real_walking}: not found (the gaittoolbox recording, ../shared/data/README.md): no real-walking rows", file=sys.stderr)
        a.real_walking = None
    a.seeds = list(dict.fromkeys(a.seeds))  # one file per person
    if a.lab_turn and len(a.seeds) < 2:
        p.error("--seeds: at least two people (one held out, the others trained on)")
    if a.folds == "pairs" and a.lab_turn:
        missing = sorted({training_seeds(s, a.seeds, "pairs")[0] for s in a.seeds} - set(a.seeds))
        if missing:
            p.error(f"--folds pairs: each person needs its pair among --seeds; missing {missing}")
    if not a.lab_turn and a.real_walking is None:
        p.error("nothing to run: no --lab-turn and no real walking")
    res = run(a)
    cmd = "python benchmarks/lab_convention.py " + " ".join(argv if argv is not None else sys.argv[1:])
    what = ([f"simulated: {a.sensors} sensors{sim_human.person_description(a)}, {a.duration:g} s, no flexion-only movement"]
            if a.lab_turn else []) + \
           (["real walking: Xsens MTx, over its walking window with Vicon truth"] if REAL in res else [])
    print(f"{table(res)}\n\nRMS error over the bouts against the lab's truth, deg; {'; '.join(what)}. Made by `{cmd.strip()}`.")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({mode: {str(k): v for k, v in folds.items()} for mode, folds in res.items()}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
