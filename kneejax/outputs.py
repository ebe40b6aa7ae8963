"""One recording through the estimator into its outputs: the angles CSV, the run record, the figure.

The library under ``kneejax estimate`` and ``kneejax plot`` (:mod:`kneejax.cli`): options come as a
mapping (a command line's ``vars(args)``, or a dict), outputs are checked before any computation
(an output that is an input, a folder, or not writable is an :class:`OutputError`) and written
together, atomically, once all are ready; batch helpers decide which outputs are up to date
(:func:`up_to_date`, from the :func:`run_record` written beside each output).
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import warnings
from typing import Any, Mapping

import numpy as np

from . import __version__
from .api import calibrate, estimate, for_knee, with_orientation
from .evaluation import trial_mask
from .files import atomic_write_all
from .metrics import agreement
from .params import Params, adjust_from_json, load_params
from .readers import EXTENSIONS, load_with_options
from .estimator import RESULTS, Signals
from .movement_calibration import angle_uncertainty


class OutputError(ValueError):
    """A problem with a run's outputs or its result, reported in one line (nothing is written)."""


#: default of ``--max-gap`` (s): the Case 2 interpolation bridges a linear heading drift exactly;
#: what it misses grows with the gap (an Opal-like random walk of 0.05 deg/sqrt(s): about 0.15 deg
#: in the middle of a 30 s gap; a consumer-grade 0.2 deg/sqrt(s): about 0.55 deg)
MAX_GAP_S = 30.0
#: ``--strict`` refuses a recording whose IE or AA uncertainty (RMS over the recording of the
#: 1-sigma error that the calibration's axis uncertainty implies, deg;
#: :func:`kneejax.movement_calibration.angle_uncertainty`) exceeds this (docs/calibration.md)
MAX_IE_AA_SIGMA_DEG = 2.5


def format_csv(t: np.ndarray, angles: np.ndarray, case1a: np.ndarray, case1b: np.ndarray) -> str:
    buf = io.StringIO()
    buf.write("t,fe,ie,aa,case1a,case1b,update\n")
    c1a = (case1a > 0.5).astype(int)
    c1b = (case1b > 0.5).astype(int)
    data = np.column_stack([t, angles, c1a, c1b, c1a | c1b])
    np.savetxt(buf, data, fmt=["%.6f", "%.4f", "%.4f", "%.4f", "%d", "%d", "%d"], delimiter=",")
    return buf.getvalue()


def summary_lines(session, calibration, result, correction: str, options: Mapping[str, Any], angles, sigma=None) -> list[str]:
    """The summary ``kneejax estimate`` prints: samples, calibration, updates, the IE/AA uncertainty
    (``sigma``, :func:`kneejax.movement_calibration.angle_uncertainty`), and the agreement with
    ``truth_deg`` where the session has it."""
    c1a = float(np.mean(np.asarray(result.case1a)))
    c1b = float(np.mean(np.asarray(result.case1b)))
    source = options.get("calibration")
    lines = [
        f"  samples      {session.n} ({session.n / session.fs:.1f} s at {session.fs:g} Hz); correction: {correction}; "
        f"{options.get('knee') or 'right'} knee",
        f"  calibration  {'from ' + source if source else 'from the session'}: "
        f"{'gravity-aided' if bool(calibration.hinge_aided) else 'gyro-only'} hinge fit, residual "
        f"{np.degrees(float(calibration.residual_rms)):.2f} deg/s, identifiability {float(calibration.identifiability):.3f}, "
        f"sign agreement {float(calibration.sign_agreement):.2f}",
        *_uncertainty_lines(calibration, sigma),
        f"  updates      {100 * float(result.update_share):.1f}% of samples (Case 1a {100 * c1a:.1f}%, Case 1b {100 * c1b:.1f}%), "
        f"longest gap {float(result.longest_gap_s):.1f} s",
    ]
    if session.truth_deg is not None:
        m = agreement(angles, session.truth_deg, trial_mask(session)).as_dict()
        where = "trial windows" if session.trials is not None else "all samples"
        lines.append("  vs truth_deg (" + where + "): RMS " + ", ".join(f"{ax} {m[ax]['rms']:.2f}" for ax in m) + " deg")
    return lines


def _uncertainty_lines(calibration, sigma) -> list[str]:
    """The calibration method and the axis / angle uncertainty, for :func:`summary_lines`."""
    how = ("from ordinary movement (all of the recording's movement, robust weights; no hinge_cal used)"
           if float(calibration.movement) > 0 else "the paper's, from the flexion-only hinge_cal window")
    out = [f"  method       {how}"]
    if sigma is not None:
        d = np.diagonal(np.asarray(calibration.axis_cov, np.float64))
        ax = np.degrees(np.sqrt([d[0] + d[1], d[2] + d[3]]))
        out.append(f"  uncertainty  hinge axes {ax[0]:.1f} (thigh) / {ax[1]:.1f} (shank) deg; IE {sigma.ie:.1f}, AA {sigma.aa:.1f}, "
                   f"FE {sigma.fe:.1f} deg RMS (1 sigma, from the axes)")
    return out


def check_writable(path: str) -> None:
    """:class:`OutputError` when ``path`` cannot be written: a folder, below a file, or in a folder without write permission."""
    if os.path.isdir(path):
        raise OutputError(f"{path}: is a directory; give a file name")
    parent = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise OutputError(f"{path}: cannot write: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{path}: cannot write: permission denied in {parent}")


def check_outputs(outputs, inputs) -> None:
    """Before any computation: :class:`OutputError` when an output would replace an input (or another
    output) or cannot be written."""
    seen = {os.path.realpath(p) for p in inputs if p}
    for out in outputs:
        if os.path.realpath(out) in seen:
            raise OutputError(f"{out}: is an input (or another output) of this run; refusing to overwrite it")
        seen.add(os.path.realpath(out))
        check_writable(out)


def figure_format_of(path: str, source: str) -> str:
    from .plots import figure_format  # matplotlib

    try:
        return figure_format(path)
    except RuntimeError as e:  # matplotlib missing
        raise OutputError(f"{source}: {e}") from None


#: options that do not change what ``estimate`` writes (left out of :func:`run_record`)
_NOT_RECORDED = frozenset({"sessions", "out", "out_dir", "force", "strict", "max_gap", "max_ie_aa_sigma", "plot", "func", "command"})


def run_record(path: str, options: Mapping[str, Any]) -> dict:
    """What batch mode records next to each output (``NAME.csv.json``) and compares to decide that
    an output is up to date: the input, kneejax's version and every option that changes the result."""
    recorded = {k: v for k, v in sorted(options.items()) if k not in _NOT_RECORDED}
    return json.loads(json.dumps({"input": os.path.abspath(path), "kneejax": __version__, "options": recorded}, default=str))


def record_path(out: str) -> str:
    return out + ".json"


def up_to_date(path: str, out: str, deps, options: Mapping[str, Any]) -> bool:
    """Batch mode: ``out`` is newer than ``path`` and ``deps`` and was made with the same options."""
    newest_input = max([os.path.getmtime(p) for p in [path, *deps] if os.path.exists(p)], default=0.0)
    if not (os.path.exists(out) and os.path.getmtime(out) >= newest_input):
        return False
    try:
        with open(record_path(out)) as f:
            return json.load(f) == run_record(path, options)
    except (OSError, ValueError):  # no record (an older run), or unreadable: redo
        return False


def estimate_file(path: str, out: str | None, options: Mapping[str, Any], calibration=None, inputs=(), record: bool = False) -> tuple[list[str], list[str]]:
    """Estimate one recording and write its CSV (and ``plot`` figure) atomically; returns (summary lines, warnings).

    ``options``: the reader and window options of :func:`kneejax.readers.load_with_options`, and
    ``params`` (a PARAMS.json), ``correction``, ``no_correction``, ``orientation``
    (``"vendor"``/``"recompute"``), ``knee``, ``max_gap`` (s), ``strict``, ``plot`` (a figure path),
    each optional (a command line's ``vars(args)``).

    ``record``: also write :func:`run_record` as ``out + ".json"`` (batch mode), with the CSV.

    Raises :class:`SessionError` / :class:`OutputError` (nothing written) when the input is unusable,
    an output would replace an input (``path``, ``inputs``, ``--calibration``, ``--params``,
    ``--columns``) or cannot be written, or, with ``--strict``, the result is unreliable. The CSV
    and the figure are written only once both are ready.
    """
    get = options.get
    plot = get("plot")
    deps = [get(k) for k in ("calibration", "params", "columns")]
    check_outputs([p for p in (out, plot) if p], [path, *inputs, *deps])
    fmt = figure_format_of(plot, path) if plot else None
    with warnings.catch_warnings(record=True) as caught:  # the input's and the calibration's warnings
        warnings.simplefilter("always")
        session, windows = load_with_options(path, options)  # NPZ, APDM .h5, CSV or qmt .mat; windows detected if missing
        session = with_orientation(session, recompute=get("orientation") == "recompute")
        given = calibration is not None
        if not given:
            method = get("calibration_method") or "auto"
            if method == "auto":  # the paper's flexion-only window where one was given, else the movement
                method = "paper" if windows is None or windows.hinge_source == "given" else "movement"
            calibration = calibrate(session, method)  # warns about a poor fit
    max_gap = MAX_GAP_S if get("max_gap") is None else float(get("max_gap"))
    problems: list[str] = [str(w.message) for w in caught] + (calibration.warnings() if given else [])
    params = load_params(get("params")) if get("params") else Params()
    correction = "none" if get("no_correction") else (get("correction") or params.correction)
    params = dataclasses.replace(params, correction=correction)
    if get("params"):  # population calibration offsets fitted by `kneejax tune` (none: unchanged)
        calibration = adjust_from_json(get("params"), calibration, get("knee") or "right")
    result = for_knee(estimate(session, calibration, params), get("knee") or "right")
    angles = np.asarray(result.angles, dtype=np.float64)
    if not np.all(np.isfinite(angles)):
        bad = int(np.flatnonzero(~np.isfinite(angles).all(axis=1))[0])
        raise OutputError(f"{path}: non-finite angles from sample {bad} on; nothing written")
    if not (result.result == RESULTS.successful):
        problems.append(RESULTS[result.result])
    elif float(result.longest_gap_s) > max_gap:
        problems.append(
            f"longest stretch without a hinge update is {float(result.longest_gap_s):.1f} s (> {max_gap:g} s): "
            "the correction is interpolated over long drift"
        )
    sigma = None
    if float(np.max(np.abs(np.asarray(calibration.axis_cov)))) > 0:
        signals = Signals.from_session(session)
        sigma = angle_uncertainty(lambda c: estimate(signals, c, params), calibration)
        worst = max(sigma.ie, sigma.aa)
        limit = MAX_IE_AA_SIGMA_DEG if get("max_ie_aa_sigma") is None else float(get("max_ie_aa_sigma"))
        if worst > limit:
            problems.append(
                f"IE/AA not supported by the calibration: their uncertainty from the hinge axes' is IE {sigma.ie:.1f}, "
                f"AA {sigma.aa:.1f} deg RMS (> {limit:g} deg)"
            )
    if get("strict") and problems and correction != "none":
        raise OutputError(f"{path}: --strict: " + "; ".join(problems) + "; nothing written")
    files = []
    if out:
        text = format_csv(session.t, angles, np.asarray(result.case1a), np.asarray(result.case1b))
        files.append((out, lambda f: f.write(text), False))
        if record:
            rec = json.dumps(run_record(path, options), indent=1) + "\n"
            files.append((record_path(out), lambda f: f.write(rec), False))
    if plot:
        from .plots import render_figure  # matplotlib

        figure = render_figure(session, result, calibration, fmt)
        files.append((plot, lambda f: f.write(figure), True))
    try:
        atomic_write_all(files)
    except OSError as e:
        raise OutputError(f"{e.filename}: cannot write ({e.strerror}); nothing written") from None
    lines = summary_lines(session, calibration, result, correction, options, angles, sigma)
    if windows is not None:
        lines.insert(1, "  windows      " + windows.describe().replace("\n", "\n               "))
    return lines, problems


def left_out(paths) -> list[str]:
    """Recordings in the folders among ``paths`` that batch mode leaves out (not ``*.npz``)."""
    other = tuple(e for fmt, ext in EXTENSIONS.items() if fmt != "npz" for e in ext)
    return [os.path.join(p, f) for p in paths if os.path.isdir(p) for f in sorted(os.listdir(p)) if f.lower().endswith(other)]


def batch_outputs(files, out_dir: str) -> list[str]:
    """Batch mode's ``out_dir/NAME.csv`` per session; :class:`OutputError` (before any computation)
    when two different sessions would write the same output (the same name in two folders)."""
    outs, first = [], {}
    for path in files:
        out = os.path.join(out_dir, os.path.splitext(os.path.basename(path))[0] + ".csv")
        other = first.setdefault(out, path)
        if os.path.realpath(other) != os.path.realpath(path):
            raise OutputError(f"{other} and {path} would both write {out}; run them into different --out-dir folders")
        outs.append(out)
    return outs


