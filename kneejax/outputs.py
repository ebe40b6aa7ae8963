"""One recording through the estimator into its outputs: the angles file, the run record, the figure.

The library under ``kneejax estimate`` and ``kneejax plot`` (:mod:`kneejax.cli`): options come as
one frozen :class:`EstimateOptions` record (built once from a command line, or by a caller), outputs
are checked before any computation
(an output that is an input, a folder, or not writable is an :class:`OutputError`) and written
together, atomically, once all are ready. Many recordings at once, sharing the work:
:mod:`kneejax.batch_mode`, which writes each recording what :func:`estimate_file` does.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

from ._version import __version__
from .angles import knee_signs
from .api import calibrate, default_correction, estimate, estimate_default, for_knee, hinge_test, with_orientation
from .calibration import Calibration, with_own_stand
from .cohort import Movement, cohort_row, movement_of, record_row
from .corrections import AbstractCorrection, from_name, name_of
from .crosstalk import minimise_crosstalk
from .diagnostics import loose_straps, wobble_lines
from .estimator import RESULTS
from .evaluation import trial_mask
from .files import atomic_write_all
from .formats import FormatError, output_format
from .hinge_agreement import AGREEMENT_DEG, WINDOW_S
from .metrics import agreement
from .params import Params, adjust_from_json, load_params, names_correction, offsets_for
from .plots import figure_format, render_figure  # matplotlib is imported when a figure is made
from .readers import ReaderOptions, load_with_options
from .session import Session, SessionError
from .uncertainty import PAPER_MODEL, UncertaintyModel, judged, model_for, uncertainty_of
from .windows import WindowReport


class OutputError(ValueError):
    """A problem with a run's outputs or its result, reported in one line (nothing is written)."""


@dataclasses.dataclass(frozen=True)
class EstimateOptions:
    """Everything ``kneejax estimate`` is told about how to turn recordings into outputs.

    Built once at the edge (:meth:`from_mapping` of a command line's ``vars(args)``) and passed
    down as one value, so a new option is one field here, and a typo is an error, not a default.

    Attributes:
        reader: how each recording is read (:class:`kneejax.readers.ReaderOptions`).
        params: path of a PARAMS.json (thresholds, correction, calibration offsets; ``kneejax tune``).
        correction: the correction variant's name (``None``: :func:`named_correction` decides).
        no_correction: Eq. 5, no world-frame correction (the ``"none"`` correction).
        calibration: path of another recording to calibrate from (its axes; the estimated
            recording's own stand, :func:`kneejax.calibration.with_own_stand`).
        calibration_method: ``"auto"``, ``"paper"`` or ``"movement"`` (:func:`kneejax.calibrate`).
        movement_axes: the movement calibration's ``axes`` (``None``: its default).
        crosstalk: turn the flexion axis to minimise AA's variance (:mod:`kneejax.crosstalk`).
        knee: ``"right"`` or ``"left"`` (left negates IE and AA, docs/CONVENTIONS.md); ``None``: the
            knee the recording names (:attr:`kneejax.session.Session.knee`), else right
            (:func:`recording_knee`).
        max_gap: longest time without an update before the result is ``long_gap``, s
            (``None``: the PARAMS.json's, else :data:`kneejax.params.MAX_GAP_S`).
        max_ie_aa_sigma: IE/AA 1-sigma uncertainty above which a recording is flagged, deg RMS
            (``None``: :data:`MAX_IE_AA_SIGMA_DEG`).
        strict: refuse (write nothing) where there is any problem.
        plot: path of a figure to write beside the CSV (one recording only).
    """

    reader: ReaderOptions = ReaderOptions()
    params: str | None = None
    correction: str | None = None
    no_correction: bool = False
    calibration: str | None = None
    calibration_method: str = "auto"
    movement_axes: str | None = None
    crosstalk: bool = False
    knee: str | None = None
    max_gap: float | None = None
    max_ie_aa_sigma: float | None = None
    strict: bool = False
    plot: str | None = None

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any]) -> EstimateOptions:
        """The fields named in ``options`` (e.g. ``vars(args)``; keys that are neither these nor
        :class:`~kneejax.readers.ReaderOptions`' are the command line's own and are left out)."""
        own = {f.name: options[f.name] for f in dataclasses.fields(cls) if f.name != "reader" and options.get(f.name) is not None}
        return cls(reader=ReaderOptions.from_mapping(options), **own)

    @property
    def inputs(self) -> list[str]:
        """The files these options name that a run reads (never to be overwritten by its outputs)."""
        return [p for p in (self.calibration, self.params, self.reader.columns) if p]

    def recorded(self) -> dict[str, Any]:
        """The options that change what ``estimate`` writes, flat, for :func:`run_record`."""
        fields = {**dataclasses.asdict(self.reader), **{k: v for k, v in dataclasses.asdict(self).items() if k != "reader"}}
        return {k: v for k, v in sorted(fields.items()) if k not in _NOT_RECORDED}


#: options that do not change what ``estimate`` writes (left out of :func:`run_record`)
_NOT_RECORDED = frozenset({"strict", "max_gap", "max_ie_aa_sigma", "plot"})


#: ``--strict`` refuses a recording whose IE or AA uncertainty (RMS over the recording of the
#: 1-sigma error that the calibration's axis uncertainty implies, deg;
#: :func:`kneejax.uncertainty.uncertainty_of`) exceeds this (docs/calibration.md)
MAX_IE_AA_SIGMA_DEG = 2.5


def angles_file(out: str, t: np.ndarray, angles: np.ndarray, case1a: np.ndarray, case1b: np.ndarray, knee: str = "right",
                meta: Mapping[str, Any] | None = None, used: np.ndarray | None = None) -> tuple[str, str | bytes]:
    """``(out, contents)``: one recording's angles (t in s; FE, IE, AA in degrees, knee signs
    applied; the Case 1a / 1b flags, and ``used``: the samples the correction used,
    :attr:`kneejax.Result.used`) in the format ``out``'s extension selects
    (:func:`kneejax.formats.output_format`: CSV, OpenSim ``.mot`` / ``.sto``, C3D, Parquet), with
    ``knee`` and the run metadata ``meta`` where the format keeps them."""
    return out, output_format(out).write(t, angles, case1a, case1b, knee=knee, meta=meta, used=used)


def check_angles_format(out: str) -> None:
    """Before any computation: :class:`OutputError` where ``out``'s extension selects no angles
    format (the message lists them) or the format's optional package is not installed (it names the extra)."""
    try:
        output_format(out)
    except FormatError as e:
        raise OutputError(str(e)) from None


def summary_lines(session, calibration, result, variant: AbstractCorrection, options: EstimateOptions, angles,
                  sigma=None, hinge=None, model=None) -> list[str]:
    """The summary ``kneejax estimate`` prints: samples, calibration, updates (``variant``: the
    correction that ran; ``hinge``: the paper's updates' agreement where :func:`default_estimate` judged
    or tested it), the IE/AA uncertainty (``sigma``, :func:`kneejax.uncertainty.uncertainty_of` with ``model``,
    default :func:`kneejax.uncertainty.model_for` the calibration), and the agreement with
    ``truth_deg`` where the session has it."""
    c1a = float(np.mean(np.asarray(result.case1a)))
    c1b = float(np.mean(np.asarray(result.case1b)))
    source = options.calibration
    correction = name_of(variant)
    lines = [
        f"  samples      {session.n} ({session.n / session.fs:.1f} s at {session.fs:g} Hz); correction: {correction}"
        f"{_why(options, calibration, hinge)}; {recording_knee(options.knee, session)} knee ({knee_origin(options.knee, session)})",
        f"  calibration  {'from ' + source if source else 'from the session'}: "
        f"{'gravity-aided' if bool(calibration.hinge_aided) else 'gyro-only'} hinge fit, residual "
        f"{np.degrees(float(calibration.residual_rms)):.2f} deg/s, identifiability {float(calibration.identifiability):.3f}, "
        f"sign agreement {float(calibration.sign_agreement):.2f}",
        *_uncertainty_lines(calibration, sigma, model_for(calibration) if model is None else model,
                            fell_back=session.hinge_cal is not None and not source and options.calibration_method == "auto"),
        f"  updates      {100 * float(result.update_share):.1f}% of samples (Case 1a {100 * c1a:.1f}%, Case 1b {100 * c1b:.1f}%), "
        f"longest gap {float(result.longest_gap_s):.1f} s without a sample the correction used (the output's used column)",
    ]
    if float(calibration.movement) > 0 and variant.applied and variant.stationary.rotating_case and not variant.tracks_drift:
        lines.append("  hint         a recording of ordinary movement: the paper's updates during it take the knee's IE for "
                     "frame misalignment; --correction tracked or standing keep it "
                     "(docs/corrections.md)")
    if session.truth_deg is not None:
        m = agreement(angles, knee_signed_truth(session, recording_knee(options.knee, session)), trial_mask(session)).as_dict()
        where = "trial windows" if session.trials is not None else "all samples"
        lines.append("  vs truth_deg (" + where + "): RMS " + ", ".join(f"{ax} {m[ax]['rms']:.2f}" for ax in m) + " deg")
    return lines


def _why(options: EstimateOptions, calibration, hinge) -> str:
    """Why an unnamed correction is the one that ran (empty for the paper's, with its updates
    agreeing); for a named one, what its knee's test said where the knee is no hinge."""
    disagree = hinge is not None and not hinge.agrees
    evidence = (f"the paper's updates disagree by {hinge.rms_deg:.1f} deg RMS within {WINDOW_S:g} s, "
                f"> {AGREEMENT_DEG:g}: the knee's IE/AA come with its flexion, no hinge" if disagree else "")
    if named_correction(options):
        return f" (named; {evidence}: the uncertainty is a person's)" if disagree else ""
    if float(calibration.movement) > 0:
        return " (the default for a calibration from ordinary movement; --correction paper: the paper's)"
    return f" ({evidence}; --correction paper: the paper's)" if disagree else ""


def params_lines(path: str, params: Params, knee: str) -> list[str]:
    """What a ``--params`` PARAMS.json applied (the summary's ``params`` lines): the thresholds and
    variant settings that differ from the paper's defaults (:meth:`Params.to_json_dict`, its units),
    and the population calibration offsets as applied to ``knee`` (:func:`kneejax.params.offsets_for`)."""
    own, paper = params.to_json_dict(), Params.default().to_json_dict()
    changed = [f"{k} {json.dumps(v) if isinstance(v, dict) else format(v, '.4g') if isinstance(v, float) else v}"
               for k, v in own.items() if k != "correction" and paper.get(k) != v]
    offsets = offsets_for(path, knee)
    return [f"  params       {path}: " + (", ".join(changed) if changed else "the paper's thresholds"),
            "               " + (offsets.describe() if offsets is not None else "no calibration offsets")]


def _uncertainty_lines(calibration, sigma, model: UncertaintyModel, fell_back: bool = False) -> list[str]:
    """The calibration method and the axis / angle uncertainty (of ``model``), for :func:`summary_lines`;
    ``fell_back``: the recording's own calibration by ``"auto"`` with a ``hinge_cal`` window, so that
    a movement calibration says why (:func:`kneejax.calibrate`)."""
    if float(calibration.movement) > 0:
        why = "; its hinge_cal window leaves the hinge axes undetermined, as a squat does: kneejax.calibration.undetermined"
        how = f"from ordinary movement (all of the recording's movement, robust weights; no hinge_cal used{why if fell_back else ''})"
    else:
        how = "the paper's, from the flexion-only hinge_cal window"
    out = [f"  method       {how}"]
    if sigma is not None:
        d = np.diagonal(np.asarray(calibration.axis_cov, np.float64))
        ax = np.degrees(np.sqrt([d[0] + d[1], d[2] + d[3]]))
        what = ("the flexion-only fit's axes" if model == PAPER_MODEL
                else "the axes against anatomical ones, heading, soft tissue, IE/AA coupled with flexion")
        out.append(f"  uncertainty  hinge axes {ax[0]:.1f} (thigh) / {ax[1]:.1f} (shank) deg; FE {sigma.fe:.1f}, IE {sigma.ie:.1f}, "
                   f"AA {sigma.aa:.1f} deg RMS (1 sigma: {what}; kneejax.uncertainty)")
    return out


def movement_options(options: EstimateOptions) -> dict:
    """The movement calibration's keyword arguments of :func:`kneejax.calibrate` (``--movement-axes``)."""
    return {} if options.movement_axes is None else {"axes": options.movement_axes}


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
    try:
        return figure_format(path)
    except RuntimeError as e:  # matplotlib missing
        raise OutputError(f"{source}: {e}") from None


def run_record(path: str, options: EstimateOptions) -> dict:
    """What is recorded next to each output (``NAME.csv.json``) and compared to decide that an
    output is up to date (batch mode): the input, kneejax's version and every option that changes
    the result. :func:`recording_record` adds what the recording itself decided."""
    return json.loads(json.dumps({"input": os.path.abspath(path), "kneejax": __version__, "options": options.recorded()}, default=str))


#: the sign convention of the written angles, on either knee (:func:`kneejax.angles.knee_signs`)
SIGNS = "FE: flexion positive; IE: internal rotation positive; AA: abduction positive (docs/CONVENTIONS.md)"


def recording_knee(given: str | None, session) -> str:
    """The knee whose signs a recording's angles get: ``given`` (``--knee``), else the one the
    recording names (:attr:`~kneejax.session.Session.knee`: its ``knee`` key, the simulator's
    ``sim_side``, the qmt reader's side), else ``"right"``. :class:`SessionError` where both name
    one and they differ: a left knee with right-knee signs has IE and AA of the wrong sign."""
    own = getattr(session, "knee", None)
    if given is not None and own is not None and given != own:
        raise SessionError(f"{session.source}: --knee {given}, but the recording is a {own} knee (its own knee key or reader "
                           f"side); leave --knee out, or give --knee {own}")
    return given or own or "right"


def knee_signed_truth(session, knee: str) -> np.ndarray:
    """``session.truth_deg`` signed as the angles written for ``knee`` (:func:`recording_knee`):
    a truth in the computed convention (:attr:`~kneejax.session.Session.truth_convention`, the
    simulator's) gets the knee's signs (:func:`kneejax.angles.knee_signs`), one signed for the
    knee is as it is."""
    truth = np.asarray(session.truth_deg, np.float64)
    return truth * np.asarray(knee_signs(knee)) if session.truth_convention == "computed" else truth


def knee_origin(given: str | None, session) -> str:
    """Where :func:`recording_knee`'s answer came from, for the summary and the run record."""
    if given is not None:
        return "--knee"
    return "named by the recording" if getattr(session, "knee", None) else "assumed: the recording names no knee (--knee left for a left one)"


def recording_record(given: str | None, session) -> dict:
    """What the recording decided, for the run record: its knee, where that came from, the signs,
    and its first sample in its own clock (:attr:`~kneejax.session.Session.first_sample`: the
    output's ``t`` counts from 0 at that sample, in steps of ``1 / fs``)."""
    return {"knee": recording_knee(given, session), "knee_from": knee_origin(given, session), "signs": SIGNS,
            "fs_hz": float(session.fs), "first_sample": dict(session.first_sample)}


def record_path(out: str) -> str:
    return out + ".json"


def estimate_file(path: str, out: str | None, options: EstimateOptions, calibration=None, inputs=()) -> tuple[list[str], list[str]]:
    """Estimate one recording and write its CSV (and ``plot`` figure) atomically; returns (summary lines, warnings).

    ``options``: how to read it and what to do (:class:`EstimateOptions`; ``plot``: a figure path).

    With the angles file goes its run record, ``out + ".json"`` (:func:`run_record`,
    :func:`recording_record`).

    Raises :class:`SessionError` / :class:`OutputError` (nothing written) when the input is unusable,
    an output would replace an input (``path``, ``inputs``, ``--calibration``, ``--params``,
    ``--columns``) or cannot be written, or, with ``--strict``, the result is unreliable. The CSV
    and the figure are written only once both are ready.
    """
    plot = options.plot
    check_outputs([p for p in (out, plot) if p], [path, *inputs, *options.inputs])
    if out:
        check_angles_format(out)
    fmt = figure_format_of(plot, path) if plot else None
    done = estimate_recording(path, options, calibration, out)
    files = list(done.files)
    if plot:
        files.append((plot, render_figure(done.session, done.result, done.calibration, fmt)))
    write_files(files)
    return done.lines, done.problems


class Estimated(NamedTuple):
    """One recording estimated, its outputs ready but not written (:func:`estimate_recording`, :func:`finish_file`).

    ``result``'s angles are signed for ``knee`` (:func:`kneejax.api.for_knee`); ``sigma``: the IE/AA
    uncertainty (:func:`kneejax.uncertainty.uncertainty_of` at its angles; ``None`` where the
    calibration has no axis covariance); ``lines``: the summary; ``problems``: the warnings;
    ``movement``: the strides and landings (:func:`kneejax.cohort.movement_of`); ``files``:
    ``(path, text or bytes)`` of the angles file and its run record, which keeps the recording's
    cohort row (:func:`kneejax.cohort.cohort_row`; empty without ``out``).
    """

    session: Any
    calibration: Any
    params: Params
    result: Any
    knee: str
    sigma: Any
    lines: list[str]
    problems: list[str]
    movement: Movement
    files: list


def estimate_recording(path: str, options: EstimateOptions, calibration=None, out: str | None = None) -> Estimated:
    """One recording read, calibrated (``calibration``: from another recording, else its own) and
    estimated as :func:`estimate_file` does it, with its summary and warnings, nothing written
    (``out``: the angles file whose contents go in ``files``). Errors as :func:`estimate_file`'s."""
    c = calibrate_recording(path, options, calibration)
    result, params, hinge = default_estimate(c.session, c.calibration, c.params, options)
    done = finish_file(path, out, options, c.session, c.windows, c.calibration, result, params, c.problems, hinge)
    return done._replace(lines=done.lines + c.lines)


class CalibratedRecording(NamedTuple):
    """One recording read and calibrated (:func:`calibrate_recording`): the calibration (offsets of
    ``--params`` applied for its knee, ``--crosstalk``'s turn) and the parameters to estimate with."""

    session: Session
    windows: WindowReport | None
    calibration: Calibration
    params: Params
    knee: str
    problems: list[str]  # what validation and the calibration found
    lines: list[str]  # summary lines of the refinement (``--crosstalk``)


def calibrate_recording(path: str, options: EstimateOptions, calibration=None) -> CalibratedRecording:
    """One recording read (:func:`load_file`), calibrated (:func:`file_calibration`), with its
    method (:func:`file_method`) and refinement (:func:`refine`), as ``kneejax estimate`` and
    ``kneejax live --calibration`` use it."""
    session, windows = load_file(path, options)
    calibration = file_calibration(session, calibration, options)
    problems = [*session.problems, *calibration.warnings()]
    knee = recording_knee(options.knee, session)
    params, _, calibration = file_method(options, calibration, knee)
    calibration, refined = refine(session, calibration, params, options)
    return CalibratedRecording(session, windows, calibration, params, knee, problems, refined)


def file_calibration(session, calibration, options: EstimateOptions):
    """The calibration one recording is estimated with: ``calibration`` (from another recording)
    with this recording's own stand (:func:`kneejax.calibration.with_own_stand`), or, where none is
    given, the recording's own (:func:`kneejax.api.calibrate`: the paper's flexion-only window
    where it has one, else its ordinary movement)."""
    if calibration is not None:
        return with_own_stand(session, calibration)
    return calibrate(session, options.calibration_method, **movement_options(options))


def load_file(path: str, options: EstimateOptions):
    """``(Session, WindowReport or None)`` of one recording with orientations: read, windows filled,
    validated (:func:`kneejax.readers.load_with_options`), and :func:`kneejax.api.with_orientation`
    (``options.reader.orientation``); what validation let through is in ``Session.problems``."""
    session, windows = load_with_options(path, options.reader)  # NPZ, APDM .h5, CSV, qmt .mat, Xsens; windows detected if missing
    recording_knee(options.knee, session)  # a --knee the recording contradicts: an error before any work
    return with_orientation(session, recompute=options.reader.orientation == "recompute"), windows


def file_method(options: EstimateOptions, calibration, knee: str, choose=None):
    """``(params, correction name, calibration)`` for ``options``: the PARAMS.json's thresholds with the
    chosen correction (``choose``: :func:`method_for` of ``options``, made here where not given), and
    its population calibration offsets fitted by ``kneejax tune`` applied, mirrored for a left
    ``knee`` (:func:`recording_knee`)."""
    params, correction = (choose or method_for(options))(calibration)
    if options.params:  # population calibration offsets fitted by `kneejax tune` (none: unchanged)
        calibration = adjust_from_json(options.params, calibration, knee)
    return params, correction, calibration


def refine(session, calibration, params: Params, options: EstimateOptions):
    """``(calibration, summary lines)``: with ``options.crosstalk`` the flexion axis turned to
    minimise AA's variance (:func:`kneejax.crosstalk.minimise_crosstalk`), else unchanged."""
    if not options.crosstalk:
        return calibration, []
    ct = minimise_crosstalk(session, calibration, params)
    limit = " (at the search limit)" if ct.at_limit else ""
    return ct.calibration, [f"  crosstalk    flexion axis turned {ct.delta_deg:+.1f} deg about the superior axis{limit}: "
                            f"AA SD {ct.aa_sd_before:.2f} -> {ct.aa_sd_after:.2f} deg"]


def named_correction(options: EstimateOptions) -> str | None:
    """The correction the options name: ``--no-correction``'s ``"none"``, else ``--correction``, else
    the one the ``--params`` PARAMS.json names (the one it was tuned with); ``None``: none named."""
    if options.no_correction:
        return "none"
    if options.correction:
        return options.correction
    if options.params and names_correction(options.params):  # a file of thresholds alone names none
        return name_of(load_params(options.params).correction)
    return None


def with_settings_of(variant: AbstractCorrection, source: AbstractCorrection) -> AbstractCorrection:
    """``variant`` with the settings of ``source`` (a PARAMS.json's variant) where it has the same
    ones: a file tuned for ``"smoother"`` gives its noise to ``--correction tracked`` too."""
    own = source.settings()
    return variant.with_settings(**own) if own and set(own) == set(variant.settings()) else variant


def method_for(options: EstimateOptions):
    """``calibration -> (params, correction name)``: the PARAMS.json's thresholds (or the paper's)
    with :func:`named_correction`, else :func:`kneejax.api.default_correction` of the calibration.
    The PARAMS.json is read here, once (a bad one is an error before any recording)."""
    params = load_params(options.params) if options.params else Params.default()
    params = dataclasses.replace(params, max_gap_s=params.max_gap_s if options.max_gap is None else float(options.max_gap))
    named = named_correction(options)

    def choose(calibration) -> tuple[Params, str]:
        correction = named or default_correction(calibration)
        return dataclasses.replace(params, correction=with_settings_of(from_name(correction), params.correction)), correction

    return choose


def default_estimate(session, calibration, params: Params, options: EstimateOptions):
    """``(result, params, agreement)`` of one recording: with a correction named (``--correction``,
    a ``--params`` file that names one) the estimate with ``params``, its knee tested for the
    uncertainty alone (:func:`kneejax.api.hinge_test`), else :func:`kneejax.api.estimate_default`
    (the paper's correction only where its updates agree as a hinge's)."""
    if named_correction(options):
        result = estimate(session, calibration, params)
        return result, params, hinge_test(session, calibration, result, params)
    return estimate_default(session, calibration, params)


def finish_file(path: str, out: str | None, options: EstimateOptions, session, windows, calibration, result,
                params: Params, problems: list[str], hinge=None):
    """After the estimate of one recording: the checks, the CSV text (and the run record), the summary
    (``hinge``: the paper's updates' agreement where :func:`default_estimate` judged or tested it).

    Returns an :class:`Estimated` whose ``files`` are ``(path, text or bytes)`` to write together
    (:func:`write_files`). :class:`OutputError` on non-finite angles, or with
    ``strict`` where there are warnings (nothing to write).
    """
    knee = recording_knee(options.knee, session)
    result = for_knee(result, knee)
    problem = result_problem(result, calibration, params)
    if result.result == RESULTS.nonfinite:
        raise OutputError(f"{path}: {problem}; nothing written")
    if problem:
        problems = [*problems, problem]
    angles = np.asarray(result.angles, dtype=np.float64)
    strap_line, strap_warnings = wobble_lines(loose_straps(session.thigh_gyr, session.shank_gyr, session.fs))
    problems += strap_warnings
    sigma = None
    calibration, model = judged(calibration, hinge)  # a knee shown to be no hinge: a person's uncertainty
    if float(np.max(np.abs(np.asarray(calibration.axis_cov)))) > 0:  # at these angles: no second estimate
        sigma = uncertainty_of(angles, calibration, model=model)
        limit = MAX_IE_AA_SIGMA_DEG if options.max_ie_aa_sigma is None else float(options.max_ie_aa_sigma)
        over = [f"{name} {value:.1f}" for name, value in (("IE", sigma.ie), ("AA", sigma.aa)) if value > limit]
        if over:
            problems.append(f"{' and '.join(n.split()[0] for n in over)} not supported by the calibration: uncertainty "
                            f"{', '.join(over)} deg RMS (1 sigma, > {limit:g} deg; --max-ie-aa-sigma)")
    if options.strict and problems:
        raise OutputError(f"{path}: --strict: " + "; ".join(problems) + "; nothing written")
    lines = summary_lines(session, calibration, result, params.correction, options, angles, sigma, hinge, model)
    if options.params:
        lines += params_lines(options.params, params, knee)
    lines.append(f"  straps       {strap_line}")
    if windows is not None:
        lines.insert(1, "  windows      " + windows.describe().replace("\n", "\n               "))
    done = Estimated(session, calibration, params, result, knee, sigma, lines, problems,
                     movement_of(session, calibration, angles), [])
    if out:
        meta = {**run_record(path, options), "recording": recording_record(options.knee, session)}
        record = {**meta, "cohort": record_row(cohort_row(path, done))}
        done.files.extend([angles_file(out, session.t, angles, np.asarray(result.case1a), np.asarray(result.case1b), knee, meta,
                                       np.asarray(result.used)),
                           (record_path(out), json.dumps(record, indent=1) + "\n")])
    return done


def write_files(files) -> None:
    """``(path, text or bytes)`` items written together, each atomically (:func:`kneejax.files.atomic_write_all`)."""
    items = [(p, (lambda f, c=c: f.write(c)), isinstance(c, bytes)) for p, c in files]
    try:
        atomic_write_all(items)
    except OSError as e:
        raise OutputError(f"{e.filename}: cannot write ({e.strerror}); nothing written") from None


def result_problem(result, calibration, params: Params) -> str | None:
    """The message of one recording's :class:`~kneejax.estimator.RESULTS` code with its figures, or ``None``
    when it is ``successful`` (the code is the estimate's own; nothing is recomputed here)."""
    code = result.result
    if code == RESULTS.successful:
        return None
    detail = ""
    if code == RESULTS.long_gap:
        detail = f" (longest gap {float(result.longest_gap_s):.1f} s > {float(params.max_gap_s):g} s)"
        if params.correction.applied and not params.correction.tracks_drift:  # Case 2 across the gap: exact for a linear drift only
            detail += ("; movement without stands that long: --correction tracked follows the frames' drift through it "
                       "from the hinge information (docs/corrections.md)")
    elif code == RESULTS.ill_conditioned:
        detail = (f" (identifiability {float(calibration.identifiability):.3g}, sign agreement "
                  f"{float(calibration.sign_agreement):.2f})")
    return RESULTS[code] + detail
