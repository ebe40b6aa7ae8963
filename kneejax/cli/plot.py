"""``kneejax plot RECORDING --out FIG.png``: the estimate of one recording as a figure."""

from __future__ import annotations

from .. import aot
from ..outputs import EstimateOptions, estimate_file
from .common import add_reader_arguments, add_result_arguments, xsens_pair


def add_command(sub) -> None:
    p = sub.add_parser("plot", help="the estimate of one recording as a figure (angles, updates, correction, yaw)")
    p.add_argument("session", nargs="?", help="recording: session NPZ, APDM .h5, CSV or qmt .mat; none for an Xsens pair "
                   "given as --thigh THIGH.txt --shank SHANK.txt")
    p.add_argument("--out", required=True, help="figure file (PNG, PDF or SVG)")
    p.add_argument("--csv", help="also write the angles here (its extension picks the format, as estimate --out's: "
                   ".csv, .mot, .sto, .c3d, .parquet)")
    add_reader_arguments(p)
    add_result_arguments(p)
    p.set_defaults(func=run_plot, strict=False, plot=None)


def run_plot(args) -> int:
    pair = xsens_pair([args.session] if args.session else [], args)
    path = pair[0] if pair else args.session
    args.plot = args.out
    with aot.run_once():  # one recording: its programs run once in this process
        lines, problems = estimate_file(path, args.csv, EstimateOptions.from_mapping(vars(args)), inputs=[args.shank] if pair else [])
    print(f"kneejax plot: {path} -> {args.out}" + (f", {args.csv}" if args.csv else ""))
    print("\n".join(lines))
    for p in problems:
        print(f"  warning: {p}")
    return 0
