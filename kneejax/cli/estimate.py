"""``kneejax estimate``: knee angles of recordings, written as CSV (one file, or a batch into a folder)."""

from __future__ import annotations

import os
import sys

from .. import aot, progress
from ..api import calibrate, with_orientation
from ..batch_mode import COHORT_TABLE, batch_outputs, estimate_files, left_out, plan_batch
from ..cohort import cohort_writer
from ..files import session_files
from ..formats import supported_extensions
from ..movement_calibration import AXES
from ..outputs import (
    EstimateOptions,
    check_angles_format,
    check_outputs,
    estimate_file,
    figure_format_of,
    movement_options,
    write_files,
)
from ..readers import load_with_options
from .common import CliError, add_reader_arguments, add_result_arguments, xsens_pair


def add_command(sub) -> None:
    e = sub.add_parser("estimate", help="knee angles of session NPZ files, written as CSV")
    e.add_argument("sessions", nargs="*", help="session NPZ files or folders of them (see docs/CONVENTIONS.md); "
                   "none for an Xsens pair given as --thigh THIGH.txt --shank SHANK.txt")
    e.add_argument("--out", help="angles file for one session; its extension picks the format: .csv (t,fe,ie,aa,case1a,"
                   "case1b,update,used; degrees), .mot / .sto (OpenSim), .c3d (needs kneejax[c3d]), .parquet (needs "
                   "kneejax[parquet]); docs/CONVENTIONS.md")
    e.add_argument("--out-dir", help="batch mode: one angles file per session here (--out-format); continues past bad "
                   "files, summary at the end")
    e.add_argument("--out-format", choices=[x.lstrip(".") for x in supported_extensions()], default="csv",
                   help="batch mode: the angles files' format, as --out's extension picks it (default csv)")
    e.add_argument("--force", action="store_true", help="batch mode: redo outputs that are up to date")
    e.add_argument("--table", help="batch mode: the cohort table, one row per recording (.csv, or .parquet: needs "
                   "kneejax[parquet]; docs/report.md); default OUT_DIR/cohort.csv")
    e.add_argument("--calibration", help="calibrate from this session NPZ (its still and hinge_cal windows) instead")
    e.add_argument("--strict", action="store_true", help="fail (no output) when the calibration or the updates look unreliable, "
                   "or the IE/AA uncertainty exceeds --max-ie-aa-sigma")
    e.add_argument("--calibration-method", choices=("auto", "paper", "movement"), default="auto",
                   help="paper: the flexion-only hinge_cal window; movement: all of the recording's movement "
                   "(docs/calibration.md); auto (default): paper where hinge_cal is given, else movement")
    e.add_argument("--movement-axes", choices=AXES, default=None,
                   help="hinge axes of the movement calibration: auto (default: sagittal where the knee is no rigid hinge), "
                   "fit (both from the hinge fit), sagittal (the thigh's from the plane it swings in, the shank's turned "
                   "back by the movement's mean IE: people, whose knees couple IE to FE) or swing (both segments' from the "
                   "planes they swing in); for orientations in one world, as a 9D vendor's on one magnetic north are: helical (both "
                   "from the finite helical axis of the knee's rotation since the stand) or stand (the thigh's from its swing plane, "
                   "the shank's the same line through the knee's pose at the stand); docs/calibration.md, docs/human.md")
    e.add_argument("--max-ie-aa-sigma", type=float, default=None,
                   help="IE/AA uncertainty (deg RMS, 1 sigma) above which the summary warns and --strict refuses (default 2.5)")
    add_result_arguments(e)
    e.add_argument("--plot", help="also write a figure (PNG, PDF or SVG; needs matplotlib); one session only")
    add_reader_arguments(e)
    e.add_argument("--scheduler", metavar="ADDRESS",
                   help="batch mode on a Dask cluster (tcp://HOST:PORT of its scheduler; needs kneejax[dask]); the "
                   "workers read the inputs, this process writes the outputs (docs/performance.md)")
    e.set_defaults(func=run_estimate)


def run_estimate(args) -> int:
    pair = xsens_pair(args.sessions, args)
    files = pair if pair is not None else session_files(args.sessions)
    shank_file = [args.shank] if pair is not None else []  # an input too: never overwritten
    left = left_out(args.sessions)
    if args.plot and (len(files) != 1 or args.out_dir):
        raise CliError("--plot takes exactly one session")
    if args.out and (len(files) != 1 or args.out_dir):
        raise CliError("--out takes exactly one session; use --out-dir for several")
    if not args.out and not args.out_dir:
        raise CliError("give --out ANGLES.csv (one session) or --out-dir DIR (several)")
    if not files:
        hint = (f"; it has {len(left)} other recording(s) ({', '.join(left[:3])}{', ...' if len(left) > 3 else ''}): "
                "folders give only *.npz, name other recordings as files (with their reader options)") if left else ""
        raise CliError(f"no session files (*.npz) in {' '.join(args.sessions)}{hint}")
    if left:
        print(f"kneejax estimate: note: {len(left)} non-NPZ recording(s) in the folder(s) left out (folders give only *.npz; "
              f"name them as files): {', '.join(left[:3])}{', ...' if len(left) > 3 else ''}", file=sys.stderr)
    if args.out_dir and os.path.exists(args.out_dir) and not os.path.isdir(args.out_dir):
        raise CliError(f"{args.out_dir}: --out-dir is a file, not a directory")
    if args.table and not args.out_dir:
        raise CliError("--table is batch mode's cohort table: give --out-dir too")
    if args.out_dir:  # the format's extra must import, before any work
        check_angles_format(os.path.join(args.out_dir, f"*.{args.out_format}"))
        table = args.table or os.path.join(args.out_dir, COHORT_TABLE)
        write_table = cohort_writer(table)
    if args.out:  # before the calibration file is read: fail fast on outputs that cannot be written
        check_outputs([p for p in (args.out, args.plot) if p], [*files, args.calibration, args.params, args.columns, *shank_file])
        check_angles_format(args.out)  # the extension picks the format; its extra must import
        if args.plot:
            figure_format_of(args.plot, files[0])
    options = EstimateOptions.from_mapping(vars(args))
    calibration = None
    if args.calibration:
        cal_session = load_with_options(args.calibration, options.reader)[0]
        with aot.run_once():  # one calibration for every recording
            calibration = calibrate(with_orientation(cal_session, recompute=options.reader.orientation == "recompute"),
                                    options.calibration_method, **movement_options(options))

    if args.out:  # one file: errors propagate (exit status 2, nothing written)
        with aot.run_once():  # its programs run once in this process: compiled for their compile time
            lines, problems = estimate_file(files[0], args.out, options, calibration, [*files, *shank_file])
        print(f"kneejax estimate: {files[0]} -> {args.out}")
        print("\n".join(lines))
        for p in problems:
            print(f"  warning: {p}")
        return 0

    deps = [p for p in (args.calibration, args.params) if p]
    outs = batch_outputs(files, args.out_dir, f".{args.out_format}")
    check_outputs([table], [*files, *outs, *deps])  # not an input, nor one of the angles files
    rows, cohort, jobs, todo = plan_batch(files, outs, deps, options, args.force)
    if getattr(args, "scheduler", None):
        from ..distributed import estimate_files_dask  # dask, distributed

        outcomes = estimate_files_dask(args.scheduler, jobs, options, calibration, [*files, *shank_file], no_cache=args.no_cache)
    else:
        outcomes = estimate_files(jobs, options, calibration, [*files, *shank_file])
    with progress.bar(len(jobs), "kneejax estimate", unit="file") as bar:
        for done in outcomes:
            k = todo[done.index]
            cohort[k] = done.row
            bar.update(1)
            progress.write(f"[{k + 1}/{len(files)}] {done.path}")
            if done.status == "ok":
                progress.write("\n".join(done.lines))
                rows[k] = (done.path, "ok", done.detail)
            else:
                _failed(rows, k, done.path, done.detail)
    rows = [r for r in rows if r is not None]
    write_files([(table, write_table([r for r in cohort if r is not None]))])
    width = max(len(r[0]) for r in rows)
    print("\nsummary:")
    for path, status, detail in rows:
        print(f"  {path:{width}s}  {status:8s} {detail}")
    count = {k: sum(r[1] == k for r in rows) for k in ("ok", "skipped", "FAILED")}
    print(f"{count['ok']} ok, {count['skipped']} up to date, {count['FAILED']} failed; cohort table -> {table}")
    failed = count["FAILED"]
    return 1 if failed else 0


def _failed(rows: list, k: int, path: str, message: str) -> None:
    """Batch mode: record a failed file, and say so on stdout (the progress) and stderr."""
    rows[k] = (path, "FAILED", message)
    progress.write(f"  error: {message}")
    progress.write(f"kneejax estimate: error: {message}", file=sys.stderr)



