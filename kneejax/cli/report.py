"""``kneejax report RECORDING --out report.html`` (one recording) or ``kneejax report FOLDER --out cohort.html`` (a cohort)."""

from __future__ import annotations

import os

from .. import aot, progress
from ..cohort import cohort_row, cohort_writer
from ..files import session_files
from ..outputs import EstimateOptions, OutputError, check_outputs, write_files
from ..report import cohort_html, recording_report, report_html
from ..session import SessionError
from .common import CliError, add_reader_arguments, add_result_arguments, xsens_pair


def add_command(sub) -> None:
    r = sub.add_parser("report", help="one self-contained HTML page: a recording's summary, strides or landings and "
                       "figures, or a folder's cohort table (docs/report.md)")
    r.add_argument("recordings", nargs="*", help="one recording (session NPZ, APDM .h5, CSV, qmt .mat; none for an Xsens "
                   "pair as --thigh THIGH.txt --shank SHANK.txt): its report; a folder of session NPZ files (or several "
                   "files): the cohort report, one row per recording")
    r.add_argument("--out", required=True, help="the HTML page (.html): figures, style and tables inside it, nothing "
                   "fetched from the network")
    r.add_argument("--table", help="also write the cohort table, one row per recording: .csv, or .parquet (needs "
                   "kneejax[parquet])")
    r.add_argument("--calibration-method", choices=("auto", "paper", "movement"), default="auto",
                   help="as for kneejax estimate (docs/calibration.md)")
    add_result_arguments(r)
    add_reader_arguments(r)
    r.set_defaults(func=run_report, strict=False, plot=None)


def _failed_row(path: str, error: Exception) -> dict:
    """A recording that fails is a row with its one-line error (an unforeseen error named by its type)."""
    expected = isinstance(error, (SessionError, OutputError, ValueError))
    return cohort_row(path, error=str(error) if expected else f"{path}: unexpected {type(error).__name__}: {error}")


def run_report(args) -> int:
    pair = xsens_pair(args.recordings, args)
    cohort = pair is None and (len(args.recordings) > 1 or os.path.isdir(args.recordings[0]))
    files = pair if pair is not None else session_files(args.recordings)
    if not files:
        raise CliError(f"no session files (*.npz) in {' '.join(args.recordings)}")
    if os.path.splitext(args.out)[1].lower() not in (".html", ".htm"):
        raise CliError(f"{args.out}: --out is the report's HTML page; give a .html file")
    outs = [p for p in (args.out, args.table) if p]
    check_outputs(outs, [*files, args.params, args.columns, *([args.shank] if pair else [])])
    write_table = cohort_writer(args.table) if args.table else None  # a missing extra: an error before any work
    options = EstimateOptions.from_mapping(vars(args))

    if not cohort:  # one recording: its errors propagate (exit status 2, nothing written)
        with aot.run_once():  # its programs run once in this process
            recording = recording_report(files[0], options)
        rows = [cohort_row(files[0], recording.estimated)]
        page = report_html(recording)
        print("\n".join(recording.estimated.lines))
        for p in recording.estimated.problems:
            print(f"  warning: {p}")
    else:
        rows, summaries = [], []
        with progress.bar(len(files), "kneejax report", unit="file") as bar:
            for k, path in enumerate(files):
                progress.write(f"[{k + 1}/{len(files)}] {path}")
                try:
                    recording = recording_report(path, options)
                    rows.append(cohort_row(path, recording.estimated))
                    summaries.append((path, [*recording.estimated.lines, *(f"  warning: {p}" for p in recording.estimated.problems)]))
                except Exception as e:  # a bug or an input nobody foresaw: this recording's row says so, the others go on
                    rows.append(_failed_row(path, e))
                    progress.write(f"  error: {rows[-1]['error']}")
                bar.update(1)
        page = cohort_html(rows, " ".join(args.recordings), summaries)
    files_out = [(args.out, page.encode("utf-8"))]
    if write_table:
        files_out.append((args.table, write_table(rows)))
    write_files(files_out)
    failed = sum(r["status"] != "ok" for r in rows)
    print(f"kneejax report: {len(rows)} recording(s), {failed} failed -> {', '.join(outs)}")
    return 1 if failed else 0
