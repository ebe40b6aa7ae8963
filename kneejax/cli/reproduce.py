"""``kneejax reproduce`` (the main job: Tables 1-2 on the simulated knee analog) and ``kneejax simulate``."""

from __future__ import annotations

import json
import os

from .. import sim, sim_human
from ..evaluation import DATA_DIR, MOVEMENTS, evaluate_session, format_tables, load_sessions, results_json
from ..figures import write_figures  # matplotlib is imported when figures are made
from ..files import atomic_write


def run_reproduce(args) -> int:
    print("kneejax reproduce: Vitali et al. 2017, Tables 1-2, on the simulated knee analog", flush=True)
    sessions = load_sessions(args.data, args.simulate, args.trials, args.seed, args.orientation)
    results = {}
    for k, (mv, s) in enumerate(sessions.items()):
        print(f"[{k + 1}/{len(sessions)}] {mv}: {len(s.trials)} trials ({s.source}) ...", end=" ", flush=True)
        results[mv] = evaluate_session(s)
        r = results[mv]
        print(f"{r['seconds']:.1f} s, updates {100 * r['update_share']:.0f}% of samples", flush=True)
    print()
    print(format_tables(results))
    if args.json:
        text = json.dumps(results_json(results), indent=2)
        atomic_write(args.json, lambda f: f.write(text))
        print(f"\nwrote {args.json}")
    if args.figures:
        paths = write_figures(sessions, results, args.figures)
        print(f"wrote {len(paths)} figures to {args.figures}")
    return 0


def run_simulate(args) -> int:
    os.makedirs(args.out_dir, exist_ok=True)
    if args.human:
        return _simulate_human(args)
    fs = 128.0 if args.fs is None else args.fs
    for k, mv in enumerate(args.movements):
        d = sim.simulate_session(mv, n_trials=args.trials, seed=args.seed + k, fs=fs)
        path = os.path.join(args.out_dir, f"{mv}.npz")
        sim.save_session(path, d)
        print(f"wrote {path}: {args.trials} trials, {len(d['thigh_gyr'])} samples at {fs:g} Hz")
    return 0


def _simulate_human(args) -> int:
    """``simulate --human MOVEMENT ...``: one recording of a simulated person per movement."""
    fs = 100.0 if args.fs is None else args.fs
    for k, mv in enumerate(args.human):
        d = sim_human.simulate_human(mv, args.seed + k, fs=fs, duration_s=args.duration, calibration_movement=args.calibration_movement,
                                     side=args.side, loose_strap=args.loose_strap, truth=args.truth,
                                     lab_turn=sim_human.LAB_TURNS[args.lab_turn], **sim_human.person_options(args))
        path = os.path.join(args.out_dir, f"human_{mv}_{args.seed + k}.npz")
        sim.save_session(path, d)
        cal = "with" if "hinge_cal" in d else "without"
        print(f"wrote {path}: {len(d['trials'])} bouts, {len(d['thigh_gyr'])} samples at {fs:g} Hz, {cal} a calibration movement")
    return 0


def add_command(sub) -> None:
    r = sub.add_parser("reproduce", help="the paper's Tables 1-2 on the simulated knee analog (the main job)")
    r.add_argument("--data", default=DATA_DIR, help="folder with pure_fe.npz, pure_ie.npz, pure_aa.npz, combined.npz (default: the shipped data/)")
    r.add_argument("--simulate", action="store_true", help="simulate the sessions afresh instead of reading --data")
    r.add_argument("--trials", type=int, default=50, help="trials per session with --simulate (default 50, as the paper)")
    r.add_argument("--seed", type=int, default=100, help="seed of the first simulated session (default 100)")
    r.add_argument("--orientation", choices=("vendor", "filter"), default="vendor",
                   help="vendor: the sessions' modelled vendor quaternions; filter: kneejax's own filter on the raw data")
    r.add_argument("--json", help="write the numbers as JSON here")
    r.add_argument("--figures", help="write the paper's figures (PNG) into this folder")
    r.set_defaults(func=run_reproduce)

    s = sub.add_parser("simulate", help="write simulated knee-analog sessions (NPZ)")
    s.add_argument("--out-dir", required=True)
    s.add_argument("--movements", nargs="+", default=list(MOVEMENTS), choices=MOVEMENTS)
    s.add_argument("--trials", type=int, default=50)
    s.add_argument("--seed", type=int, default=100)
    s.add_argument("--fs", type=float, default=None, help="sample rate, Hz (default 128; 100 with --human)")
    s.add_argument("--human", nargs="+", choices=sim_human.HUMAN_MOVEMENTS, metavar="MOVEMENT",
                   help=f"simulated people instead of the knee analog, one recording per movement ({', '.join(sim_human.HUMAN_MOVEMENTS)})")
    s.add_argument("--calibration-movement", action="store_true", help="--human: a flexion-only movement (hinge_cal) after the still stand")
    s.add_argument("--side", choices=("right", "left"), default="right", help="--human: which leg")
    s.add_argument("--loose-strap", type=float, default=0.0, metavar="DEG", help="--human: loose-strap oscillation of the thigh IMU, deg (10 Hz)")
    s.add_argument("--truth", choices=sim_human.TRUTHS, default="functional",
                   help="--human: truth_deg in the functional frames, a marker model's, or a lab's landmark frames (kneejax.sim_human.TRUTHS)")
    s.add_argument("--lab-turn", choices=list(sim_human.LAB_TURNS), default="person",
                   help="--human --truth lab: the landmark X turned from the flexion axis each person's own way, or one way for all (one lab's convention)")
    sim_human.add_person_arguments(s, "--human: ")
    s.add_argument("--duration", type=float, default=None, help="--human: seconds of movement (default per movement)")
    s.set_defaults(func=run_simulate)

