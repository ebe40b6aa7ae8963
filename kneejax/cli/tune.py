"""``kneejax tune``: fit thresholds and calibration offsets to labelled sessions (docs/tuning.md)."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np

from tuning import (
    Knee,
    Tunable,
    calibrate_sessions,
    cross_validate,
    fit,
    grid_search,
    hard_rms,
    knee_in_file,
    prepare,
    random_search,
    save_tuned,
    session_knee,
    training_correction,
    update_agreements,
    windows_whole,
)
from tuning.fit import WORSE_MIN_DEG, WORSE_SHARE, made_worse
from tuning.loss import OFFSETS, shared_y
from tuning.population import simulate_population

from .. import progress, sim
from ..angles import KNEES
from ..api import NOT_A_HINGE_CORRECTION
from ..corrections import names_with_settings
from ..corrections.smoother import MIN_TIME_CONSTANT_S
from ..files import session_files
from ..hinge_agreement import WINDOW_S
from ..readers.c3d import with_c3d_truth
from ..session import load_session
from .common import CliError


def add_command(sub) -> None:
    t = sub.add_parser("tune", help="fit thresholds and hinge-axis offsets to labelled sessions (docs/tuning.md)")
    add_arguments(t)
    t.set_defaults(func=cli_tune)


def add_arguments(p) -> None:
    """Arguments of ``kneejax tune`` (also ``python -m tuning``)."""
    p.add_argument("train", nargs="+", help="labelled training session NPZ files (with trials and truth_deg) or folders of them")
    p.add_argument("--out", required=True, help="write the fitted parameters here (PARAMS.json)")
    p.add_argument("--holdout", nargs="*", default=[], help="labelled sessions to report held-out RMS on (not fitted)")
    p.add_argument("--steps", type=int, default=25, help="BFGS iterations per temperature stage (default 25)")
    p.add_argument("--temperatures", type=float, nargs="+", default=[0.2, 0.05], help="annealing stages (default 0.2 0.05; a 0 stage fits the axis offsets alone on the hard path)")
    p.add_argument("--patience", type=int, default=8, help="stop a stage after this many steps without hard-path improvement")
    p.add_argument("--no-axes", action="store_true", help="fit the thresholds only, not the hinge-axis offsets")
    p.add_argument("--superior", action="store_true", help="also fit the superior-axis offsets")
    p.add_argument("--offsets", choices=OFFSETS, default="auto",
                   help="shared-y: the hinge offsets about Y one for both segments (the standing knee's AA not fitted); "
                        "each: the thigh's and the shank's own; auto (default): shared-y on one training recording, each on more")
    p.add_argument("--calibration-method", choices=("auto", "paper", "movement"), default="auto",
                   help="how each session is calibrated before the population offsets are fitted (kneejax.calibrate; "
                   "docs/calibration.md)")
    p.add_argument("--knee", action="append", default=[], metavar="[FILE=]SIDE",
                   help="the knee (right or left) of sessions whose NPZ names none (no 'knee' or 'sim_side' key; unnamed is an "
                   "error): SIDE for all of them, FILE=SIDE for one file or the files under a folder (repeat it; a FILE=SIDE "
                   "that contradicts the file's key is an error); the truth of a file named here is signed as 'kneejax "
                   "estimate --knee SIDE' writes it (a lab's clinical angles; docs/tuning.md)")
    p.add_argument("--truth", action="append", default=[], metavar="FILE=TRUTH.c3d",
                   help="the truth of session FILE from a motion-capture C3D instead of its truth_deg: the point "
                   "RKneeAngles / LKneeAngles for its knee (Plug-in Gait's flexion, varus, internal rotation), interpolated "
                   "at its samples with the C3D's first frame at its first sample, over its trials (else the span the C3D "
                   "covers); repeat it per file; needs kneejax[c3d] (docs/tuning.md)")
    p.add_argument("--screen", type=int, default=16,
                   help="hard-path points of a Latin hypercube scored before the fit, which starts from the best (default 16; 0: none)")
    p.add_argument("--no-still-rate", action="store_true",
                   help="leave the stationary rate condition (still_rate_max, window_s; an extension) off, as in the paper")
    p.add_argument("--search", choices=("none", "grid", "random", "both"), default="none",
                   help="also run this hard-path search as a baseline, over the parameters the fit moves (grid: thresholds "
                        "and the rate condition's limit; random: all of them)")
    p.add_argument("--search-evals", type=int, default=100, help="candidates of --search random (default 100)")
    p.add_argument("--correction", choices=("auto", "paper", NOT_A_HINGE_CORRECTION) + names_with_settings(), default="auto",
                   help="correction the fit runs; smoother, tracked: also fit the smoother's noise and weight parameters "
                   "(docs/corrections.md); auto (default): what kneejax estimate runs without one, paper for sessions with "
                   f"a flexion-only hinge_cal ({NOT_A_HINGE_CORRECTION} where the paper's updates disagree as no hinge's do "
                   "on any of them), tracked for sessions calibrated from their ordinary movement")
    p.add_argument("--min-time-constant", type=float, default=MIN_TIME_CONSTANT_S, metavar="S",
                   help=f"smoother, tracked: the fitted track follows the hinge no faster than this (s; default "
                   f"{MIN_TIME_CONSTANT_S:g}: a faster one flattens real IE / AA; 0: the settings' box alone; docs/tuning.md)")
    p.add_argument("--cross-validate", choices=CROSS_VALIDATE, default=None,
                   help="also fit once per training recording with it held out and score it (at least 2 recordings; "
                   "tuning.cross_validation): report prints the held-out change and writes the fit; guard writes the "
                   "defaults unless the held-out recordings gained on the whole and most of them gained")
    p.add_argument("--per-session", action="store_true", help="also print each session's RMS (FE, IE, AA)")


#: ``--cross-validate``'s modes: the held-out figures reported, the fit written either way; or the
#: defaults written where the held-out recordings did not gain (:attr:`tuning.CrossValidation.learns`)
CROSS_VALIDATE = ("report", "guard")


def parse_knees(values) -> tuple[str | None, dict[str, str]]:
    """``--knee`` values -> ``(side for every file that names none, {real path: side})``.

    A value is ``right`` / ``left`` (all files) or ``PATH=right`` / ``PATH=left`` (a session file,
    or a folder: the files under it). :class:`CliError` for anything else, or one path (or the
    default) given two sides.
    """
    default, by_path = None, {}
    for value in values or ():
        path, sep, side = str(value).rpartition("=")
        if side not in KNEES or (sep and not path):
            raise CliError(f"--knee {value}: expected right, left, or FILE=right / FILE=left")
        if not sep:
            if default not in (None, side):
                raise CliError(f"--knee given as both {default} and {side} for all files; give one (FILE=SIDE for single files)")
            default = side
            continue
        key = os.path.realpath(path)
        if by_path.get(key, side) != side:
            raise CliError(f"--knee {path}: given as both {by_path[key]} and {side}")
        by_path[key] = side
    return default, by_path


def _and_above(path: str) -> list[str]:
    """``path`` made real, and every folder above it, nearest first."""
    out = [os.path.realpath(path)]
    while os.path.dirname(out[-1]) != out[-1]:
        out.append(os.path.dirname(out[-1]))
    return out


def given_knee(path: str, default: str | None, by_path: dict[str, str]) -> str | None:
    """The side ``--knee`` gives session file ``path``: its own entry, else that of the nearest
    folder above it, else ``default`` where the file names no knee itself (``None``: none given)."""
    own = next((by_path[p] for p in _and_above(path) if p in by_path), None)
    if own is not None:
        return own
    return default if knee_in_file(path) is None else None


def session_knees(files, values) -> list[Knee]:
    """The :class:`~tuning.Knee` of each session file: its NPZ's key or ``--knee`` (``values``);
    a ``ValueError`` naming the file where neither names one or a ``FILE=SIDE`` contradicts its
    key, and a :class:`CliError` for a ``FILE=SIDE`` that names none of ``files``."""
    default, by_path = parse_knees(values)
    covered = {p for f in files for p in _and_above(f)}
    for key in by_path:
        if key not in covered:
            raise CliError(f"--knee {key}=...: not a training or held-out session, nor a folder of them")
    return [session_knee(f, given_knee(f, default, by_path)) for f in files]


def parse_truths(values, files) -> dict[str, str]:
    """``--truth`` values (``FILE=TRUTH.c3d``) -> ``{real path of a session in files: C3D path}``;
    :class:`CliError` for a value without ``=``, a FILE that is none of ``files``, or one FILE given twice."""
    out: dict[str, str] = {}
    known = {os.path.realpath(f) for f in files}
    for value in values or ():
        path, sep, c3d = str(value).partition("=")
        if not (sep and path and c3d):
            raise CliError(f"--truth {value}: expected FILE=TRUTH.c3d (a session and its motion-capture file)")
        key = os.path.realpath(path)
        if key not in known:
            raise CliError(f"--truth {path}=...: not a training or held-out session")
        if key in out:
            raise CliError(f"--truth {path}: given twice ({out[key]} and {c3d})")
        out[key] = c3d
    return out


def with_truths(files, sessions, knees, truths: dict[str, str]):
    """``(sessions, knees)`` with the C3D truth of each file named in ``truths``
    (:func:`kneejax.readers.c3d.with_c3d_truth`, for the file's knee), whose truth is then signed
    for that knee (``Knee.truth == "knee"``: a lab's clinical angles)."""
    out_s, out_k = [], []
    for f, s, k in zip(files, sessions, knees):
        c3d = truths.get(os.path.realpath(f))
        out_s.append(s if c3d is None else with_c3d_truth(s, c3d, k.side))
        out_k.append(k if c3d is None else k._replace(truth="knee"))
    return out_s, out_k


def _knee_counts(knees) -> str:
    return ", ".join(f"{sum(k.side == side for k in knees)} {side}" for side in KNEES if any(k.side == side for k in knees))


def describe(t) -> str:
    """One line: a :class:`Tunable`'s hard-path values in the units of PARAMS.json."""
    params = t.params(temperature=0.0)
    p = params.to_json_dict()
    keys = ["acc_tol_g", "tilt_max_deg", "rate_min_dps", "align_min"] + (["still_rate_max_dps", "window_s"] if t.rate_condition_on else [])
    own, taus = params.correction.settings(), params.correction.time_constants()
    taus = " (time constants heading / tilt {:.3g} / {:.3g} s)".format(*map(float, taus)) if taus else ""
    return (", ".join(f"{k} {p[k]:.4g}" for k in keys) + ("" if t.rate_condition_on else ", rate condition off")
            + "; hinge offsets (deg) " + np.array2string(np.asarray(t.hinge_offsets_deg()), precision=2).replace("\n", "")
            + (f"; {p['correction']}: " + ", ".join(f"{k} {float(v):.4g}" for k, v in own.items()) + taus if own else ""))


def _axes_line(label, per):
    m = np.mean(per, axis=0)
    return f"  {label:28s} mean {float(np.mean(per)):6.3f}   FE {m[0]:6.3f}  IE {m[1]:6.3f}  AA {m[2]:6.3f}  deg"


def per_session_table(names: list[str], columns: dict[str, np.ndarray]) -> list[str]:
    """``--per-session``: one row per session, and per column of ``columns`` (name -> (S, 3) RMS,
    deg) its FE, IE and AA; the full column names over a header of the three angles."""
    width = max(len(n) for n in [*names, "session"])
    group = max(20, *(len(c) for c in columns))  # three 6.3f values and their separators: 20 characters
    head = "    " + " " * width + "  " + "  ".join(f"{c:^{group}s}" for c in columns)
    axes = "    " + f"{'session':{width}s}" + "  " + "  ".join(f"{'FE':>6s} {'IE':>6s} {'AA':>6s}".rjust(group) for _ in columns)
    rows = ["    " + f"{n:{width}s}" + "  " + "  ".join(" ".join(f"{x:6.3f}" for x in per[k]).rjust(group) for per in columns.values())
            for k, n in enumerate(names)]
    return [head, axes, *rows]


def worse_sessions(names: list[str], before: np.ndarray, after: np.ndarray, share: float = WORSE_SHARE,
                   min_deg: float = WORSE_MIN_DEG) -> list[str]:
    """The sessions the fit made worse: those whose RMS over FE, IE and AA (``before``, ``after``:
    (S, 3), deg) rose by more than ``share`` of it and by more than ``min_deg``
    (:func:`tuning.fit.made_worse`), one line each. The fit admits no such training session; a
    held-out one it cannot see."""
    b, a = np.mean(before, axis=1), np.mean(after, axis=1)
    worse = made_worse(before, after, share, min_deg)
    return [f"{n}: {b[k]:.2f} -> {a[k]:.2f} deg (FE / IE / AA {' / '.join(f'{x:.2f}' for x in before[k])} -> "
            f"{' / '.join(f'{x:.2f}' for x in after[k])})"
            for k, n in enumerate(names) if worse[k]]


def auto_correction(sessions, calibrations) -> str:
    """The correction to tune without ``--correction``: :func:`tuning.training_correction`, the
    paper's updates judged on each training session where the calibrations are the paper's; says
    which sessions' updates disagree where that turns the correction from ``paper``."""
    names = [os.path.basename(str(s.source)) for s in sessions]
    if (correction := training_correction(calibrations, names=names)) != "paper":
        return correction
    agreements = update_agreements(sessions, calibrations)
    correction = training_correction(calibrations, agreements, names)
    if correction != "paper":
        off = [f"{os.path.basename(str(s.source))} {a.rms_deg:.1f} deg" for s, a in zip(sessions, agreements) if not a.agrees]
        print(f"  correction {correction}: the paper's updates disagree as no hinge's do on {len(off)} of {len(sessions)} "
              f"training sessions ({', '.join(off)} RMS within {WINDOW_S:g} s; docs/corrections.md); --correction paper: the paper's",
              flush=True)
    return correction


def cli_tune(args) -> int:
    """``kneejax tune``: fit on the training sessions, report before/after, write PARAMS.json."""
    t_start = time.perf_counter()
    train_files, hold_files = session_files(args.train), session_files(args.holdout)
    if not train_files:
        raise ValueError("no training sessions (*.npz)")
    floor = getattr(args, "min_time_constant", MIN_TIME_CONSTANT_S)
    if not np.isfinite(floor) or floor < 0:
        raise CliError(f"--min-time-constant must be a finite number of seconds, at least 0; got {floor}")
    cross = getattr(args, "cross_validate", None)
    if cross is not None and len(train_files) < 2:
        raise CliError(f"--cross-validate: at least 2 training recordings (one held out, the others fitted); got {len(train_files)}")
    # each session's knee first: an unnamed side fails before anything is computed or written
    knees = session_knees(train_files + hold_files, getattr(args, "knee", []))
    truths = parse_truths(getattr(args, "truth", []), train_files + hold_files)
    train_knees, hold_knees = knees[:len(train_files)], knees[len(train_files):]
    print(f"kneejax tune: {len(train_files)} training ({_knee_counts(train_knees)} knees), {len(hold_files)} held-out sessions"
          + (f" ({_knee_counts(hold_knees)})" if hold_knees else "") + (f"; {len(truths)} truths from C3D" if truths else ""),
          flush=True)
    method = getattr(args, "calibration_method", "auto")
    sessions, knees = with_truths(train_files + hold_files, [load_session(f) for f in train_files + hold_files], knees, truths)
    train_sessions, hold_sessions = sessions[:len(train_files)], sessions[len(train_files):]
    train_knees, hold_knees = knees[:len(train_files)], knees[len(train_files):]
    train_cals = calibrate_sessions(train_sessions, method)
    correction = getattr(args, "correction", "auto")
    if correction == "auto":
        correction = auto_correction(train_sessions, train_cals)
    whole = windows_whole(correction)
    train = prepare(train_sessions, train_cals, knees=train_knees, whole=whole)
    hold = prepare(hold_sessions, calibrate_sessions(hold_sessions, method), knees=hold_knees, whole=whole) if hold_sessions else None
    print(f"  training set: {train.n_windows} {'whole recordings' if whole else 'trial windows'} in {len(train.groups)} "
          f"batches, {train.n_samples} samples; correction {correction}", flush=True)
    paper = dataclasses.replace(Tunable.paper(), correction=correction, shared_y=shared_y(getattr(args, "offsets", "auto"), train_files),
                                min_time_constant_s=float(floor))
    if paper.shared_y and not args.no_axes:
        print("  hinge offsets about Y: one for both segments (a single training recording cannot tell a person's standing AA "
              "from a convention; --offsets each fits each segment's)", flush=True)
    still = not args.no_still_rate
    fit_options = dict(temperatures=tuple(args.temperatures), steps=args.steps, patience=args.patience, fit_axes=not args.no_axes,
                       fit_superior=args.superior, fit_still_rate=still, screen=args.screen)
    res = fit(train, paper, **fit_options, print_fn=progress.write)
    cv = None
    if cross is not None:
        print(f"  cross-validation: {train.n_sessions} fits, each with one training recording held out", flush=True)
        cv = cross_validate(train, paper, say=progress.write, **fit_options)
    sets = {"training": train} if hold is None else {"training": train, "held-out": hold}
    columns = {"paper's defaults": paper, "gradient fit": res.tunable}
    searches = {}
    runs = {"random search": lambda: random_search(train, n=args.search_evals, axes_deg=0.0 if args.no_axes else 5.0, still_rate=still,
                                                   base=paper),
            "grid search": lambda: grid_search(train, still_rate=still, base=paper)}
    for col, run in runs.items():
        if args.search in (col.split()[0], "both"):
            searches[col] = sr = run()
            line = ", ".join(f"{name} {float(np.mean(hard_rms(sr.tunable, d)[1])):.3f}" for name, d in sets.items())
            print(f"  {col}: {sr.n_evaluations} evaluations, {sr.seconds:.1f} s; best: {line} deg", flush=True)
    columns.update({k: v.tunable for k, v in searches.items()})
    rows = {name: {col: hard_rms(t, d)[1] for col, t in columns.items()} for name, d in sets.items()}
    print("\nRMS error on the hard path (per-session RMS, mean over sessions):")
    for name, vals in rows.items():
        for col, per in vals.items():
            print(_axes_line(f"{name}, {col}", per))
        if args.per_session:
            print("\n".join(per_session_table([os.path.basename(str(src)) for src in sets[name].names], vals)))
    for name, vals in rows.items():
        worse = worse_sessions([os.path.basename(str(src)) for src in sets[name].names], vals["paper's defaults"], vals["gradient fit"])
        if worse:
            print(f"  warning: the fit made {len(worse)} {name} session(s) worse by more than {100 * WORSE_SHARE:.0f}%: "
                  + "; ".join(worse), flush=True)
    key = "held-out" if hold is not None else "training"
    before = float(np.mean(rows[key]["paper's defaults"]))
    for col in columns:
        if col != "paper's defaults":
            after = float(np.mean(rows[key][col]))
            print(f"  {key} change, {col}: {100 * (after - before) / before:+.1f}%")
    print(f"  gradient fit: {res.n_evaluations} pipeline evaluations ({res.n_gradient_evaluations} gradient, "
          f"{res.n_hard_evaluations} hard), {res.seconds:.1f} s")
    for col, sr in searches.items():
        print(f"  {col}: {sr.n_evaluations} pipeline evaluations, {sr.seconds:.1f} s; best training RMS {sr.hard_loss:.3f} "
              f"(after {res.n_evaluations} evaluations: {sr.history[min(res.n_evaluations, sr.n_evaluations) - 1]:.3f})")
    for col, t in columns.items():
        if col != "paper's defaults":
            print(f"  {col}: " + describe(t))
    meta = {
        "train": train_files, "holdout": hold_files,
        "knees": {f: {"side": k.side, "truth": k.truth, "from": k.origin} for f, k in zip(train_files + hold_files, knees)},
        "truth_files": {f: truths[os.path.realpath(f)] for f in train_files + hold_files if os.path.realpath(f) in truths},
        "hard_rms_deg": {name: {col: float(np.mean(per)) for col, per in v.items()} for name, v in rows.items()},
        "session_rms_deg": {name: {col: {str(src): [float(x) for x in rms] for src, rms in zip(sets[name].names, np.asarray(per))}
                                   for col, per in v.items()} for name, v in rows.items()},
        "evaluations": res.n_evaluations, "seconds": time.perf_counter() - t_start, "min_time_constant_s": float(floor),
    }
    keep = cv is None or cross == "report" or cv.learns
    if cv is not None:
        print(f"  cross-validation: held out, the fit on the others changed the RMS by {100 * cv.gain:+.1f}% "
              f"({cv.n_better} of {len(cv.names)} recordings better): "
              + ("a convention to learn" if cv.learns else "nothing these recordings share to learn")
              + ("" if keep else f"; {args.out} holds the defaults (--cross-validate report: the fit)"), flush=True)
        meta["cross_validation"] = {
            "mode": cross, "written": "fit" if keep else "defaults", "learns": cv.learns, "gain": cv.gain, "n_better": cv.n_better,
            "recordings": {str(n): {"defaults": [float(x) for x in b], "held_out": [float(x) for x in a], "change": float(c)}
                           for n, b, a, c in zip(cv.names, cv.defaults, cv.held_out, cv.change)}}
    save_tuned(args.out, res.tunable if keep else paper, meta)
    print(f"wrote {args.out}")
    return 0


# --------------------------------------------------------------------------- python -m tuning
def add_population_arguments(p) -> None:
    """Arguments of ``python -m tuning population`` (:func:`tuning.population.simulate_population`)."""
    p.add_argument("--out-dir", required=True)
    p.add_argument("--movement", nargs="+", default=["gait", "vertical_ie"], choices=sim.MOVEMENTS + sim.EXTRA_MOVEMENTS,
                   help="movements of the population (default: gait and vertical_ie)")
    p.add_argument("--train", type=int, nargs="+", default=[5], help="training sessions per movement (one number for all, or one per movement)")
    p.add_argument("--holdout", type=int, nargs="+", default=[3], help="held-out sessions per movement (as --train)")
    p.add_argument("--trials", type=int, default=2)
    p.add_argument("--trial-s", type=float, nargs=2, default=None,
                   help="trial duration range, s, for every movement (default: 40-60 s walking bouts for gait, 10.5-13.5 s otherwise)")
    p.add_argument("--seed", type=int, default=5000, help="first training seed (held out: +1000; vertical_ie: +100)")
    p.add_argument("--analog", action="store_true", help="the rigid knee analog with Opal-like sensors instead of the human profile")


def _per_movement(counts: list[int], movements: list[str], name: str) -> list[int]:
    """``--train`` / ``--holdout``: one number for every movement, or one per movement (else :class:`CliError`)."""
    if len(counts) == 1:
        return counts * len(movements)
    if len(counts) != len(movements):
        raise CliError(f"--{name}: one number, or one per movement ({len(movements)})")
    return counts


def cli_population(args) -> int:
    """``python -m tuning population``: write the simulated population's sessions."""
    simulate_population(args.out_dir, args.movement, _per_movement(args.train, args.movement, "train"),
                        _per_movement(args.holdout, args.movement, "holdout"), trials=args.trials,
                        trial_s=tuple(args.trial_s) if args.trial_s else None, seed=args.seed, analog=args.analog,
                        print_fn=lambda line: print(line, flush=True))
    return 0


def tuning_main(argv: list[str]) -> int:
    """``python -m tuning``: ``population ...`` (:func:`cli_population`), else the arguments of
    ``kneejax tune`` (:func:`cli_tune`); errors in one line, exit status 2."""
    population = argv[:1] == ["population"]
    prog = "python -m tuning population" if population else "python -m tuning"
    if population:
        parser = argparse.ArgumentParser(prog=prog, description="simulate human-like labelled sessions (docs/tuning.md)")
        add_population_arguments(parser)
        parser.set_defaults(func=cli_population)
        argv = argv[1:]
    else:
        parser = argparse.ArgumentParser(prog=prog, description="fit kneejax's thresholds and axis offsets to labelled sessions")
        add_arguments(parser)
        parser.set_defaults(func=cli_tune)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (CliError, ValueError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
