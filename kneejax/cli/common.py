"""What the commands share: the one-line error, and the options of ``estimate`` and ``plot``."""

from __future__ import annotations

import os

from ..angles import KNEES
from ..corrections import CORRECTIONS
from ..params import MAX_GAP_S
from ..readers import FORMATS, GYR_UNITS, QUAT_ORDERS, TIME_UNITS
from ..session import SessionError


class CliError(ValueError):
    """A problem with the command line to report in one line, with exit status 2."""


def add_result_arguments(p) -> None:
    """The options ``kneejax estimate`` and ``kneejax plot`` share: the method and what is reported (argparse)."""
    p.add_argument("--params", help="PARAMS.json with thresholds (e.g. from kneejax tune)")
    p.add_argument("--correction", choices=CORRECTIONS, help="correction variant (default: paper where the session has a flexion-only hinge_cal and the paper's "
                   "updates agree as a hinge's, standing where they do not, kneejax.estimate_default; tracked where it is "
                   "calibrated from its ordinary movement; a --params file's own; docs/corrections.md)")
    p.add_argument("--no-correction", action="store_true", help="Eq. 5: no world-frame correction")
    p.add_argument("--orientation", choices=("vendor", "recompute"), default="vendor",
                   help="vendor: the session's quaternions (computed by kneejax's filter where absent); "
                   "recompute: kneejax's filter replaces them")
    p.add_argument("--max-gap", type=float,
                   help="warn (--strict: fail) when the longest time without an update exceeds this (s; default: the "
                   f"--params file's max_gap_s, else {MAX_GAP_S:g}; the result code long_gap)")
    p.add_argument("--crosstalk", action="store_true",
                   help="turn the flexion axis about the superior axis to minimise AA's variance (Rivest 2005; "
                   "kneejax.crosstalk: for gait, where the true AA is small; it hides a real AA-FE coupling)")
    p.add_argument("--knee", choices=KNEES, default=None,
                   help="which knee: left negates IE and AA, so that positive is internal rotation and abduction on "
                   "either side (default: the knee the recording names, its NPZ 'knee' key or the qmt reader's --side; "
                   "else right, the angles as computed; a --knee the recording contradicts is an error; docs/CONVENTIONS.md)")


def add_reader_arguments(p) -> None:
    """The reader options of ``kneejax estimate`` / ``kneejax plot`` (argparse)."""
    g = p.add_argument_group("input (APDM .h5, CSV, qmt .mat, Xsens MT Manager .txt; see docs/real_data.md)")
    g.add_argument("--format", choices=FORMATS, default="auto", help="input format (default: from the file name)")
    g.add_argument("--thigh", help="APDM: thigh sensor label or id; qmt .mat: thigh segment name; Xsens: the thigh sensor's .txt export")
    g.add_argument("--shank", help="APDM: shank sensor label or id; qmt .mat: shank segment name; Xsens: the shank sensor's .txt export")
    g.add_argument("--side", choices=("left", "right"), help="qmt .mat: which knee (default left)")
    g.add_argument("--columns", help="CSV: JSON file mapping session fields to column names")
    g.add_argument("--fs", type=float, help="CSV: sample rate in Hz (else from the time column); Xsens: for exports without "
                   "'// Update Rate'")
    g.add_argument("--gyr-unit", choices=tuple(GYR_UNITS), help="CSV: gyroscope unit (default rad/s)")
    g.add_argument("--acc-unit", choices=("m/s^2", "g"), help="CSV: accelerometer unit (default m/s^2)")
    g.add_argument("--quat-order", choices=QUAT_ORDERS, help="CSV: quaternion component order (default wxyz)")
    g.add_argument("--time-unit", choices=tuple(TIME_UNITS), help="CSV: unit of the time column (default s)")
    g.add_argument("--still", help="still window START:STOP in seconds (default: the file's, else detected)")
    g.add_argument("--hinge", help="hinge_cal window START:STOP in seconds (default: the file's, else detected)")


def xsens_pair(recordings, args) -> list[str] | None:
    """``[THIGH.txt]`` when no recording is named (``recordings`` empty) and ``--thigh`` / ``--shank`` are the two files of an
    Xsens MT Manager export (the format is told from the file; the shank's file travels as the
    ``shank`` option); else ``None``."""
    if recordings:
        return None
    if not (args.thigh or args.shank):
        raise CliError("give the recording(s): session files or folders, or an Xsens pair as --thigh THIGH.txt --shank SHANK.txt")
    missing = [f"--{role}" for role in ("thigh", "shank") if not getattr(args, role)]
    if missing:
        raise CliError(f"an Xsens pair needs both sensors' files: {' and '.join(missing)} missing (--thigh THIGH.txt --shank SHANK.txt)")
    for role in ("thigh", "shank"):
        path = getattr(args, role)
        if not os.path.exists(path):
            raise SessionError(f"{path}: file not found (the {role} sensor's export, --{role})")
    return [args.thigh]
