"""Command line: ``python -m kneejax <command>`` (or the ``kneejax`` console script).

Commands:
  estimate   knee angles of a session NPZ, written as CSV
  reproduce  the paper's Tables 1-2 on the simulated knee analog (the main job)
  simulate   write simulated knee-analog sessions as NPZ
  tune       fit thresholds and hinge-axis offsets to labelled sessions (PARAMS.json)
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import os
import sys
import warnings

import numpy as np

from .params import CORRECTIONS
from .session import SessionError, session_files


class CliError(Exception):
    """A problem to report in one line, with exit status 2."""


# --------------------------------------------------------------------------- estimate
#: default of ``--max-gap`` (s): the Case 2 interpolation bridges a linear heading drift exactly;
#: what it misses grows with the gap (an Opal-like random walk of 0.05 deg/sqrt(s): about 0.15 deg
#: in the middle of a 30 s gap; a consumer-grade 0.2 deg/sqrt(s): about 0.55 deg)
MAX_GAP_S = 30.0


def add_result_arguments(p) -> None:
    """The options ``kneejax estimate`` and ``kneejax plot`` share: the method and what is reported (argparse)."""
    from .angles import KNEES

    p.add_argument("--params", help="PARAMS.json with thresholds (e.g. from kneejax tune)")
    p.add_argument("--correction", choices=CORRECTIONS, help="correction variant (default: paper; see kneejax.correction)")
    p.add_argument("--no-correction", action="store_true", help="Eq. 5: no world-frame correction")
    p.add_argument("--orientation", choices=("vendor", "recompute"), default="vendor",
                   help="vendor: the session's quaternions (computed by kneejax's filter where absent); "
                   "recompute: kneejax's filter replaces them")
    p.add_argument("--max-gap", type=float, default=MAX_GAP_S,
                   help=f"warn (--strict: fail) when the longest time without an update exceeds this (s; default {MAX_GAP_S:g})")
    p.add_argument("--knee", choices=KNEES, default="right",
                   help="which knee: left negates IE and AA, so that positive is internal rotation and abduction on "
                   "either side (default right: the angles as computed; docs/CONVENTIONS.md)")


def for_knee(result, knee: str):
    """``result`` with IE and AA signed for a ``"right"`` or ``"left"`` knee (:func:`kneejax.angles.knee_signs`)."""
    import equinox as eqx

    from .angles import knee_signs

    _, s_ie, s_aa = knee_signs(knee)
    return eqx.tree_at(lambda r: (r.ie, r.aa), result, (s_ie * result.ie, s_aa * result.aa))


def _format_csv(t: np.ndarray, angles: np.ndarray, case1a: np.ndarray, case1b: np.ndarray) -> str:
    buf = io.StringIO()
    buf.write("t,fe,ie,aa,case1a,case1b,update\n")
    c1a = (case1a > 0.5).astype(int)
    c1b = (case1b > 0.5).astype(int)
    data = np.column_stack([t, angles, c1a, c1b, c1a | c1b])
    np.savetxt(buf, data, fmt=["%.6f", "%.4f", "%.4f", "%.4f", "%d", "%d", "%d"], delimiter=",")
    return buf.getvalue()


def _summary_lines(session, calibration, result, correction, args, angles) -> list[str]:
    from .metrics import agreement

    c1a = float(np.mean(np.asarray(result.case1a)))
    c1b = float(np.mean(np.asarray(result.case1b)))
    source = getattr(args, "calibration", None)  # `kneejax plot` has no --calibration
    lines = [
        f"  samples      {session.n} ({session.n / session.fs:.1f} s at {session.fs:g} Hz); correction: {correction}; "
        f"{getattr(args, 'knee', 'right')} knee",
        f"  calibration  {'from ' + source if source else 'from the session'}: "
        f"{'gravity-aided' if bool(calibration.hinge_aided) else 'gyro-only'} hinge fit, residual "
        f"{np.degrees(float(calibration.residual_rms)):.2f} deg/s, identifiability {float(calibration.identifiability):.3f}, "
        f"sign agreement {float(calibration.sign_agreement):.2f}",
        f"  updates      {100 * float(result.update_share):.1f}% of samples (Case 1a {100 * c1a:.1f}%, Case 1b {100 * c1b:.1f}%), "
        f"longest gap {float(result.longest_gap_s):.1f} s",
    ]
    if session.truth_deg is not None:
        mask = np.zeros(session.n, bool)
        if session.trials is not None:
            for a, b in session.trials:
                mask[a:b] = True
        else:
            mask[:] = True
        m = agreement(angles, session.truth_deg, mask).as_dict()
        where = "trial windows" if session.trials is not None else "all samples"
        lines.append("  vs truth_deg (" + where + "): RMS " + ", ".join(f"{ax} {m[ax]['rms']:.2f}" for ax in m) + " deg")
    return lines


def _check_writable(path: str) -> None:
    """:class:`CliError` when ``path`` cannot be written: a folder, below a file, or in a folder without write permission."""
    if os.path.isdir(path):
        raise CliError(f"{path}: is a directory; give a file name")
    parent = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise CliError(f"{path}: cannot write: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise CliError(f"{path}: cannot write: permission denied in {parent}")


def _check_outputs(outputs, inputs) -> None:
    """Before any computation: :class:`CliError` when an output would replace an input (or another
    output) or cannot be written."""
    seen = {os.path.realpath(p) for p in inputs if p}
    for out in outputs:
        if os.path.realpath(out) in seen:
            raise CliError(f"{out}: is an input (or another output) of this run; refusing to overwrite it")
        seen.add(os.path.realpath(out))
        _check_writable(out)


def _figure_format(path: str, source: str) -> str:
    from .plots import figure_format

    try:
        return figure_format(path)
    except RuntimeError as e:  # matplotlib missing
        raise CliError(f"{source}: {e}") from None


#: options that do not change what ``estimate`` writes (left out of :func:`run_record`)
_NOT_RECORDED = frozenset({"sessions", "out", "out_dir", "force", "strict", "max_gap", "plot", "func", "command"})


def run_record(path: str, args) -> dict:
    """What batch mode records next to each output (``NAME.csv.json``) and compares to decide that
    an output is up to date: the input, kneejax's version and every option that changes the result."""
    from . import __version__

    options = {k: v for k, v in sorted(vars(args).items()) if k not in _NOT_RECORDED}
    return json.loads(json.dumps({"input": os.path.abspath(path), "kneejax": __version__, "options": options}, default=str))


def _record_path(out: str) -> str:
    return out + ".json"


def _up_to_date(path: str, out: str, deps, args) -> bool:
    """Batch mode: ``out`` is newer than ``path`` and ``deps`` and was made with the same options."""
    newest_input = max([os.path.getmtime(p) for p in [path, *deps] if os.path.exists(p)], default=0.0)
    if not (os.path.exists(out) and os.path.getmtime(out) >= newest_input):
        return False
    try:
        with open(_record_path(out)) as f:
            return json.load(f) == run_record(path, args)
    except (OSError, ValueError):  # no record (an older run), or unreadable: redo
        return False


def estimate_file(path: str, out: str, args, calibration=None, inputs=(), record: bool = False) -> tuple[list[str], list[str]]:
    """Estimate one session file and write its CSV (and ``--plot`` figure) atomically; returns (summary lines, warnings).

    ``record``: also write :func:`run_record` as ``out + ".json"`` (batch mode), with the CSV.

    Raises :class:`SessionError` / :class:`CliError` (nothing written) when the input is unusable,
    an output would replace an input (``path``, ``inputs``, ``--calibration``, ``--params``,
    ``--columns``) or cannot be written, or, with ``--strict``, the result is unreliable. The CSV
    and the figure are written only once both are ready.
    """
    import kneejax
    from .session import atomic_write_all

    from .io import session_from_args

    plot = getattr(args, "plot", None)
    deps = [getattr(args, k, None) for k in ("calibration", "params", "columns")]
    _check_outputs([p for p in (out, plot) if p], [path, *inputs, *deps])
    fmt = _figure_format(plot, path) if plot else None
    with warnings.catch_warnings(record=True) as caught:  # the input's and the calibration's warnings
        warnings.simplefilter("always")
        session, windows = session_from_args(path, args)  # NPZ, APDM .h5, CSV or qmt .mat; windows detected if missing
        session = kneejax.with_orientation(session, recompute=args.orientation == "recompute")
        given = calibration is not None
        if not given:
            calibration = kneejax.calibrate(session)  # warns about a poor fit
    problems: list[str] = [str(w.message) for w in caught] + (calibration.warnings() if given else [])
    params = kneejax.load_params(args.params) if args.params else kneejax.Params()
    correction = "none" if args.no_correction else (args.correction or params.correction)
    params = dataclasses.replace(params, correction=correction)
    if args.params:  # population calibration offsets fitted by `kneejax tune` (none: unchanged)
        from tuning import adjust_from_json

        calibration = adjust_from_json(args.params, calibration)
    result = for_knee(kneejax.estimate(session, calibration, params), getattr(args, "knee", "right"))
    angles = np.asarray(result.angles, dtype=np.float64)
    if not np.all(np.isfinite(angles)):
        bad = int(np.flatnonzero(~np.isfinite(angles).all(axis=1))[0])
        raise CliError(f"{path}: non-finite angles from sample {bad} on; nothing written")
    if not (result.result == kneejax.RESULTS.successful):
        problems.append(kneejax.RESULTS[result.result])
    elif float(result.longest_gap_s) > args.max_gap:
        problems.append(
            f"longest stretch without a hinge update is {float(result.longest_gap_s):.1f} s (> {args.max_gap:g} s): "
            "the correction is interpolated over long drift"
        )
    if args.strict and problems and correction != "none":
        raise CliError(f"{path}: --strict: " + "; ".join(problems) + "; nothing written")
    files = []
    if out:
        text = _format_csv(session.t, angles, np.asarray(result.case1a), np.asarray(result.case1b))
        files.append((out, lambda f: f.write(text), False))
        if record:
            rec = json.dumps(run_record(path, args), indent=1) + "\n"
            files.append((_record_path(out), lambda f: f.write(rec), False))
    if plot:
        from .plots import render_figure

        figure = render_figure(session, result, calibration, fmt)
        files.append((plot, lambda f: f.write(figure), True))
    try:
        atomic_write_all(files)
    except OSError as e:
        raise CliError(f"{e.filename}: cannot write ({e.strerror}); nothing written") from None
    lines = _summary_lines(session, calibration, result, correction, args, angles)
    if windows is not None:
        lines.insert(1, "  windows      " + windows.describe().replace("\n", "\n               "))
    return lines, problems


def _left_out(paths) -> list[str]:
    """Recordings in the folders among ``paths`` that batch mode leaves out (not ``*.npz``)."""
    from .io import EXTENSIONS

    other = tuple(e for fmt, ext in EXTENSIONS.items() if fmt != "npz" for e in ext)
    return [os.path.join(p, f) for p in paths if os.path.isdir(p) for f in sorted(os.listdir(p)) if f.lower().endswith(other)]


def run_estimate(args) -> int:
    import kneejax

    files = session_files(args.sessions)
    left_out = _left_out(args.sessions)
    if args.plot and (len(files) != 1 or args.out_dir):
        raise CliError("--plot takes exactly one session")
    if args.out and (len(files) != 1 or args.out_dir):
        raise CliError("--out takes exactly one session; use --out-dir for several")
    if not args.out and not args.out_dir:
        raise CliError("give --out ANGLES.csv (one session) or --out-dir DIR (several)")
    if not files:
        hint = (f"; it has {len(left_out)} other recording(s) ({', '.join(left_out[:3])}{', ...' if len(left_out) > 3 else ''}): "
                "folders give only *.npz, name other recordings as files (with their reader options)") if left_out else ""
        raise CliError(f"no session files (*.npz) in {' '.join(args.sessions)}{hint}")
    if left_out:
        print(f"kneejax estimate: note: {len(left_out)} non-NPZ recording(s) in the folder(s) left out (folders give only *.npz; "
              f"name them as files): {', '.join(left_out[:3])}{', ...' if len(left_out) > 3 else ''}", file=sys.stderr)
    if args.out_dir and os.path.exists(args.out_dir) and not os.path.isdir(args.out_dir):
        raise CliError(f"{args.out_dir}: --out-dir is a file, not a directory")
    if args.out:  # before the calibration file is read: fail fast on outputs that cannot be written
        _check_outputs([p for p in (args.out, args.plot) if p], [*files, args.calibration, args.params, args.columns])
        if args.plot:
            _figure_format(args.plot, files[0])
    calibration = None
    if args.calibration:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            from .io import session_from_args

            cal_session = session_from_args(args.calibration, args)[0]
            calibration = kneejax.calibrate(kneejax.with_orientation(cal_session, recompute=args.orientation == "recompute"))

    if args.out:  # one file: errors propagate (exit status 2, nothing written)
        lines, problems = estimate_file(files[0], args.out, args, calibration, files)
        print(f"kneejax estimate: {files[0]} -> {args.out}")
        print("\n".join(lines))
        for p in problems:
            print(f"  warning: {p}")
        return 0

    deps = [p for p in (args.calibration, args.params) if p]
    outs = _batch_outputs(files, args.out_dir)
    rows = []
    for k, (path, out) in enumerate(zip(files, outs)):
        if not args.force and _up_to_date(path, out, deps, args):
            rows.append((path, "skipped", "output up to date (--force to redo)"))
            continue
        print(f"[{k + 1}/{len(files)}] {path}", flush=True)
        try:
            lines, problems = estimate_file(path, out, args, calibration, files, record=True)
            print("\n".join(lines))
            rows.append((path, "ok", "; ".join(problems) if problems else f"-> {out}"))
        except (SessionError, CliError, ValueError) as e:
            _failed(rows, path, str(e))
        except Exception as e:  # a bug or an input nobody foresaw: this file fails, the others go on
            _failed(rows, path, f"{path}: unexpected {type(e).__name__}: {e}")
    width = max(len(r[0]) for r in rows)
    print("\nsummary:")
    for path, status, detail in rows:
        print(f"  {path:{width}s}  {status:8s} {detail}")
    count = {k: sum(r[1] == k for r in rows) for k in ("ok", "skipped", "FAILED")}
    print(f"{count['ok']} ok, {count['skipped']} up to date, {count['FAILED']} failed")
    failed = count["FAILED"]
    return 1 if failed else 0


def _batch_outputs(files, out_dir: str) -> list[str]:
    """Batch mode's ``out_dir/NAME.csv`` per session; :class:`CliError` (before any computation)
    when two different sessions would write the same output (the same name in two folders)."""
    outs, first = [], {}
    for path in files:
        out = os.path.join(out_dir, os.path.splitext(os.path.basename(path))[0] + ".csv")
        other = first.setdefault(out, path)
        if os.path.realpath(other) != os.path.realpath(path):
            raise CliError(f"{other} and {path} would both write {out}; run them into different --out-dir folders")
        outs.append(out)
    return outs


def _failed(rows: list, path: str, message: str) -> None:
    """Batch mode: record a failed file, and say so on stdout (the progress) and stderr."""
    rows.append((path, "FAILED", message))
    print(f"  error: {message}", flush=True)
    print(f"kneejax estimate: error: {message}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- main
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="kneejax", description="3D knee rotations from two IMUs (Vitali et al. 2017).")
    sub = p.add_subparsers(dest="command", required=True)

    e = sub.add_parser("estimate", help="knee angles of session NPZ files, written as CSV")
    e.add_argument("sessions", nargs="+", help="session NPZ files or folders of them (see docs/CONVENTIONS.md)")
    e.add_argument("--out", help="output CSV for one session (t,fe,ie,aa,case1a,case1b,update; degrees)")
    e.add_argument("--out-dir", help="batch mode: one CSV per session here; continues past bad files, summary at the end")
    e.add_argument("--force", action="store_true", help="batch mode: redo outputs that are up to date")
    e.add_argument("--calibration", help="calibrate from this session NPZ (its still and hinge_cal windows) instead")
    e.add_argument("--strict", action="store_true", help="fail (no output) when the calibration or the updates look unreliable")
    add_result_arguments(e)
    e.add_argument("--plot", help="also write a figure (PNG, PDF or SVG; needs matplotlib); one session only")
    from .io import add_reader_arguments
    from .plots import add_plot_command

    add_reader_arguments(e)
    add_plot_command(sub)
    e.set_defaults(func=run_estimate)

    from . import reproduce

    reproduce.add_commands(sub)

    import tuning

    t = sub.add_parser("tune", help="fit thresholds and hinge-axis offsets to labelled sessions (docs/tuning.md)")
    tuning.add_arguments(t)
    t.set_defaults(func=tuning.cli_tune)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (SessionError, CliError, ValueError) as e:
        print(f"kneejax {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
