"""Fitting kneejax's thresholds and calibration offsets to labelled sessions (issue 5).

The soft path of :func:`kneejax.estimate_signals` (a positive gate temperature) is differentiable
in the thresholds of Eqs. 10-13 and in the calibration; :mod:`tuning.loss` turns a set of labelled
sessions into one batched, compiled RMS-error loss, :mod:`tuning.fit` fits it by BFGS with the
temperature annealed and every step scored on the hard path, :mod:`tuning.search` is the grid /
random-search baseline, and :func:`save_tuned` / :func:`load_tuned` write and read ``PARAMS.json``.
See docs/tuning.md.
"""

from kneejax.session import session_files

from .fit import FitResult, fit
from .loss import adjust_from_json, load_tuned, save_tuned, tunable_from_json, tunable_to_json
from .loss import SPAN, TrainingSet, Tunable, adjust_calibration, hard_rms, loss, prepare, session_rms
from .search import SearchResult, grid_search, random_search


__all__ = [
    "SPAN", "FitResult", "SearchResult", "TrainingSet", "Tunable", "add_arguments", "adjust_calibration",
    "adjust_from_json", "cli_tune", "fit", "grid_search", "hard_rms", "load_tuned", "loss", "prepare",
    "random_search", "save_tuned", "session_rms", "tunable_from_json", "tunable_to_json",
]


# --------------------------------------------------------------------------- command line
def add_arguments(p) -> None:
    """Arguments of ``kneejax tune`` (also ``python -m tuning``)."""
    p.add_argument("train", nargs="+", help="labelled training session NPZ files (with trials and truth_deg) or folders of them")
    p.add_argument("--out", required=True, help="write the fitted parameters here (PARAMS.json)")
    p.add_argument("--holdout", nargs="*", default=[], help="labelled sessions to report held-out RMS on (not fitted)")
    p.add_argument("--steps", type=int, default=25, help="BFGS iterations per temperature stage (default 25)")
    p.add_argument("--temperatures", type=float, nargs="+", default=[0.2, 0.05], help="annealing stages (default 0.2 0.05)")
    p.add_argument("--patience", type=int, default=8, help="stop a stage after this many steps without hard-path improvement")
    p.add_argument("--no-axes", action="store_true", help="fit the thresholds only, not the hinge-axis offsets")
    p.add_argument("--superior", action="store_true", help="also fit the superior-axis offsets")
    p.add_argument("--search", choices=("none", "grid", "random"), default="none", help="also run this hard-path search as a baseline")
    p.add_argument("--search-evals", type=int, default=100, help="candidates of --search random (default 100)")


def _axes_line(label, per):
    import numpy as np

    m = np.mean(per, axis=0)
    return f"  {label:28s} mean {float(np.mean(per)):6.3f}   FE {m[0]:6.3f}  IE {m[1]:6.3f}  AA {m[2]:6.3f}  deg"


def cli_tune(args) -> int:
    """``kneejax tune``: fit on the training sessions, report before/after, write PARAMS.json."""
    import time

    import numpy as np

    import kneejax

    t_start = time.perf_counter()
    train_files, hold_files = session_files(args.train), session_files(args.holdout)
    if not train_files:
        raise ValueError("no training sessions (*.npz)")
    print(f"kneejax tune: {len(train_files)} training, {len(hold_files)} held-out sessions", flush=True)
    train = prepare([kneejax.load_session(f) for f in train_files])
    hold = prepare([kneejax.load_session(f) for f in hold_files]) if hold_files else None
    print(f"  training set: {train.signals.valid.shape[0]} trial windows, {train.n_samples} samples", flush=True)
    paper = Tunable.paper()
    res = fit(train, paper, temperatures=tuple(args.temperatures), steps=args.steps, patience=args.patience,
              fit_axes=not args.no_axes, fit_superior=args.superior)
    rows = {"training": (hard_rms(paper, train)[1], hard_rms(res.tunable, train)[1])}
    if hold is not None:
        rows["held-out"] = (hard_rms(paper, hold)[1], hard_rms(res.tunable, hold)[1])
    search = None
    if args.search != "none":
        search = grid_search(train) if args.search == "grid" else random_search(train, n=args.search_evals, axes_deg=0.0 if args.no_axes else 5.0)
        rows["training"] += (hard_rms(search.tunable, train)[1],)
        if hold is not None:
            rows["held-out"] += (hard_rms(search.tunable, hold)[1],)
    print("\nRMS error on the hard path (per-session RMS, mean over sessions):")
    for name, vals in rows.items():
        print(_axes_line(f"{name}, paper's defaults", vals[0]))
        print(_axes_line(f"{name}, gradient fit", vals[1]))
        if search is not None:
            print(_axes_line(f"{name}, {args.search} search", vals[2]))
    before, after = float(np.mean(rows[next(iter(rows))][0])), float(np.mean(rows[next(iter(rows))][1]))
    if hold is not None:
        before, after = float(np.mean(rows["held-out"][0])), float(np.mean(rows["held-out"][1]))
        print(f"  held-out change: {100 * (after - before) / before:+.1f}%")
    print(f"  gradient fit: {res.n_evaluations} pipeline evaluations ({res.n_gradient_evaluations} gradient, "
          f"{res.n_hard_evaluations} hard), {res.seconds:.1f} s")
    if search is not None:
        print(f"  {args.search} search: {search.n_evaluations} pipeline evaluations, {search.seconds:.1f} s")
    p = res.tunable.params(temperature=0.0).to_json_dict()
    print("  fitted: " + ", ".join(f"{k} {v:.4g}" for k, v in p.items() if isinstance(v, float) and k != "temperature")
          + "; hinge offsets (deg) " + np.array2string(np.asarray(res.tunable.hinge_offsets), precision=2).replace("\n", ""))
    meta = {
        "train": train_files, "holdout": hold_files,
        "hard_rms_deg": {name: {"paper": float(np.mean(v[0])), "fit": float(np.mean(v[1]))} for name, v in rows.items()},
        "evaluations": res.n_evaluations, "seconds": time.perf_counter() - t_start,
    }
    save_tuned(args.out, res.tunable, meta)
    print(f"wrote {args.out}")
    return 0
