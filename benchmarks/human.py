"""Human-leg benchmark: hinge-axis errors and FE / IE / AA RMS and r on simulated people (issue 15).

    python benchmarks/human.py [--small] [--movements walking squats ...] [--seeds 1 2 3]
                               [--straps 0 3] [--truth functional|lab|mocap] [--axes functional|truth]
                               [--lab-turn person|medial-posterior|medial-anterior]
                               [--sensors consumer|opal|ideal] [--vendor-heading own|field]
                               [--no-tissue] [--knee 3d|hinge]
                               [--options paper robust ...] [--no-qmt] [--analog] [--json OUT]
                               [--write-docs]

Sessions: :func:`kneejax.sim_human.simulate_human`, one per movement x protocol x subject (seed):
protocols "cal" (a still stand, then a flexion-only calibration movement, then the movement),
"nocal" (the stand and the movement only: no ``hinge_cal`` anywhere), each with the loose strap
off and on (``--straps 0 3``: amplitudes in deg, 10 Hz, thigh IMU). Consumer sensors by default.

Each method is a row of :data:`OPTIONS`: a name, what it is, and a function from the session dict
to an :class:`Estimate` (angles, degrees, kneejax's computed convention; and the hinge / superior
axes it used, sensor frames, for the axis errors). Add a calibration or correction option by one
line there. ``qmt`` (Olsson's hinge fit + ``headingCorrection``, as
``benchmarks/qmt_side_by_side.py``) is added where qmt is installed.

Reported per (movement, protocol, strap, method), pooled over the subjects: hinge-axis error (deg,
thigh / shank, sign ignored; vs the functional axes ``true_n_*``, or with ``--axes truth`` vs the
frames of the truth scored against, e.g. the lab's landmark axes ``true_lab_n_*``), superior-axis
error (``true_z_*``, likewise), RMS error FE / IE / AA (deg, over the movement bouts, root mean
square over the subjects), the IE and AA error split into its mean over the bouts and its SD
(each root mean square over the subjects: mean^2 + SD^2 = RMS^2 per subject), Pearson r per axis
(mean over the subjects), the true range (p2-p98) of IE and AA, and the IE / AA uncertainty kneejax
reports (:func:`kneejax.uncertainty.uncertainty_of` over the bouts, root mean square over the
subjects) with its ratio to the RMS error (pooled, and the subjects' smallest and largest: the
criterion of docs/human.md is each between 0.5 and 2). A second table: where the same axes' ``X``
points from each method's hinge axes (:func:`kneejax.frames.axis_direction`, turn about the
superior axis and elevation, right-knee sense, the mean over the subjects and the turns' range;
benchmarks/real_walking.py has the same measure for the real walking). A third: the share of IE's
and AA's SD beyond a cubic in the truth's FE. A fourth: each subject's RMS, the smallest, median
and largest over the subjects (a real recording is one person: docs/human.md compares it with
that spread). ``--analog`` adds the knee analog's ``vertical_aa`` scenario (AA moved with the leg
vertical): AA slope and r per method.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from doc_tables import replace_block  # noqa: E402

import kneejax
from kneejax import sim_human
from kneejax.api import hinge_test
from kneejax.crosstalk import minimise_crosstalk
from kneejax.frames import axis_direction
from kneejax.metrics import beyond_fe_share
from kneejax.uncertainty import judged, uncertainty_of

DOC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "docs", "human.md")
BEGIN, END = "<!-- table:begin (benchmarks/human.py --write-docs) -->", "<!-- table:end -->"
#: estimated in one padded call per length bucket (few compilations)
BUCKET = 4096


class Estimate(NamedTuple):
    """What a method returns: angles (N, 3) deg [FE, IE, AA] and the axes it used (sensor frames).

    ``n_thigh`` ... ``z_shank`` may be ``None`` (then no axis error is reported); ``note`` says e.g.
    where a window came from; ``sigma``: the uncertainty kneejax reports for the recording (deg, FE / IE
    / AA over the movement bouts, :func:`kneejax.uncertainty.uncertainty_of`), ``None`` for qmt.
    """

    angles: np.ndarray
    n_thigh: np.ndarray | None = None
    n_shank: np.ndarray | None = None
    z_thigh: np.ndarray | None = None
    z_shank: np.ndarray | None = None
    note: str = ""
    sigma: np.ndarray | None = None


# --------------------------------------------------------------------------- kneejax's options
def with_windows(d: dict) -> tuple[dict, str]:
    """``d`` with its windows as ``kneejax estimate`` fills them (``kneejax.fill_windows``): the given
    ones, else detected; a recording without a flexion-only movement comes back without
    ``hinge_cal`` (calibrated from its ordinary movement by ``kneejax.calibrate``). Where
    detection fails, the first movement bout as ``hinge_cal`` (what a user would do)."""
    if "still" in d and "hinge_cal" in d:
        return d, "given"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out, rep = kneejax.fill_windows(d, source="human")
        if rep.hinge_cal is None:
            return out, "no flexion-only movement: calibrated from the ordinary movement"
        return out, f"detected hinge_cal {rep.hinge_cal[0] / float(d['fs']):.1f}-{rep.hinge_cal[1] / float(d['fs']):.1f} s"
    except Exception as e:  # noqa: BLE001 - the fallback is the point
        out = dict(d)
        a, b = d["trials"][0]
        out["hinge_cal"] = np.array([a, min(b, a + int(30 * float(d["fs"])))], np.int64)
        return out, f"first bout as hinge_cal (detection failed: {type(e).__name__})"


def estimate_padded(s, cal, params):
    """kneejax.estimate of the whole recording in one window padded to a multiple of BUCKET (one
    program for sessions of similar lengths), its Result cut back to the recording's samples."""
    length = -(-s.n // BUCKET) * BUCKET
    batch, _ = kneejax.batch_windows(s, np.array([[0, s.n]]), length=length)
    r = kneejax.estimate(batch, cal, params)
    return jax.tree_util.tree_map(lambda x: x[0, : s.n] if x.ndim == 2 else x[0], r)


def calibration_axes(cal) -> dict:
    """Hinge and superior axes (sensor frames, unit) of a kneejax Calibration."""
    from kneejax.frames import anatomical_frame

    out = {}
    for seg in ("thigh", "shank"):
        f = np.asarray(anatomical_frame(getattr(cal, f"a0_{seg}"), getattr(cal, f"n_{seg}")), np.float64)
        out[f"n_{seg}"], out[f"z_{seg}"] = f[0], f[2]
    return out


#: (id of the session dict, calibration function) -> (Session, Calibration, note): options that share
#: a calibration compute it once per session (cleared for every new session)
_CALIBRATIONS: dict = {}


def calibrated(d: dict, calibrate: Callable | None = None):
    """``(Session, Calibration, note)`` of a session dict: windows (:func:`with_windows`), then
    ``calibrate(session)`` (default ``kneejax.calibrate``), once per session and function."""
    key = (id(d), calibrate)
    if key not in _CALIBRATIONS:
        dd, note = with_windows(d)
        s = kneejax.validate_session(dd, source="human")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cal = kneejax.calibrate(s) if calibrate is None else calibrate(s)
        _CALIBRATIONS[key] = (s, cal, note)
    return _CALIBRATIONS[key]


def with_axes(axes: str) -> Callable:
    """``kneejax.calibrate`` with the movement calibration's ``axes`` (``--movement-axes``; a
    recording with a ``hinge_cal`` keeps the paper's)."""
    return lambda s: kneejax.calibrate(s, axes=axes)


def kneejax_option(correction: str | None = "paper", calibrate: Callable | None = None) -> Callable[[dict], Estimate]:
    """kneejax with ``Params(correction=correction)`` and a calibration (default ``kneejax.calibrate``);
    ``correction=None``: the one ``kneejax estimate`` runs without ``--correction``
    (``kneejax.default_correction`` of the calibration)."""

    def run(d: dict) -> Estimate:
        s, cal, note = calibrated(d, calibrate)
        if correction is None:  # what kneejax estimate runs: the paper's where its updates agree as a hinge's
            r, _, agreement = kneejax.estimate_default(s, cal, run=estimate_padded)
        else:  # a named correction, its knee tested for the uncertainty as the summary's is
            params = kneejax.Params(correction=correction)
            r = estimate_padded(s, cal, params)
            agreement = hinge_test(s, cal, r, params, run=estimate_padded)
        ang = np.asarray(r.angles, np.float64)
        sigma_cal, model = judged(cal, agreement)  # as the summary reports it
        sigma = np.asarray(uncertainty_of(ang, sigma_cal, valid=bout_mask(d), model=model))
        return Estimate(ang, note=note, sigma=sigma, **calibration_axes(cal))

    return run


#: name -> (what it is, session dict -> Estimate). One line per option; the first is the baseline.
OPTIONS: dict[str, tuple[str, Callable[[dict], Estimate]]] = {
    "paper": ("the calibration of the default path (still + hinge_cal where there is one, else the ordinary movement); correction paper",
              kneejax_option("paper")),
    "default": ("what kneejax estimate runs: the same calibration; with a hinge_cal correction paper where its updates agree as a hinge's, "
                "else standing (kneejax.estimate_default); tracked without",
                kneejax_option(None)),
    "robust": ("the same calibration, correction robust", kneejax_option("robust")),
    "standing": ("the same calibration, correction standing (updates only while the person stands still)", kneejax_option("standing")),
    "smoother": ("the same calibration, correction smoother (hinge information weighted between updates)", kneejax_option("smoother")),
    "tracked": ("the same calibration, correction tracked (stand updates, the movement's hinge information tracking the drift between)",
                kneejax_option("tracked")),
    "swing": ("the calibration with axes='swing' (--movement-axes swing: each segment's hinge across the plane it swings in) where "
              "there is no hinge_cal, else the default's; the default correction", kneejax_option(None, with_axes("swing"))),
    "fit": ("the calibration with axes='fit' (--movement-axes fit: both hinges as the movement fit gives them, no swing-plane thigh and "
            "no shank turned by the mean IE) where there is no hinge_cal, else the default's; the default correction",
            kneejax_option(None, with_axes("fit"))),
    "helical": ("the calibration with axes='helical' (--movement-axes helical: both hinges from the finite helical axis of the knee's "
                "rotation since the stand; meaningful where the vendor worlds share a heading, --vendor-heading field) where there is "
                "no hinge_cal, else the default's; the default correction", kneejax_option(None, with_axes("helical"))),
    "stand": ("the calibration with axes='stand' (--movement-axes stand: the thigh's hinge across the plane it swings in, the shank's "
              "the same line carried through the knee's pose at the stand; orientations in one world, --vendor-heading field) where "
              "there is no hinge_cal, else the default's; the default correction", kneejax_option(None, with_axes("stand"))),
    "crosstalk": ("the default calibration, then the flexion axis turned to minimise AA's variance (kneejax.crosstalk), correction paper",
                  kneejax_option("paper", lambda s: minimise_crosstalk(s, kneejax.calibrate(s)).calibration)),
    "none": ("the same calibration, no correction (Eq. 5)", kneejax_option("none")),
}


#: options for orientations in one world (``--vendor-heading field``): kneejax refuses them on
#: vendor worlds of their own, so they run only where named
ONE_WORLD = frozenset({"helical", "stand"})


# --------------------------------------------------------------------------- qmt
def qmt_option(qmt) -> Callable[[dict], Estimate]:
    """qmt's knee pipeline: Olsson on ``hinge_cal`` where there is one, else on the whole recording
    with the sample selection of qmt's full-body example (as on real walking)."""
    from qmt_side_by_side import OLSSON_KNEE, qmt_knee

    def run(d: dict) -> Estimate:
        still = tuple(d["still"]) if "still" in d else (0, int(float(d["fs"])))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if "hinge_cal" in d:
                qa, info = qmt_knee(qmt, d, still, tuple(d["hinge_cal"]), {"quiet": True})
            else:
                qa, info = qmt_knee(qmt, d, still, None, OLSSON_KNEE)
        z = {f"z_{seg}": np.asarray(d[f"{seg}_acc"][slice(*still)].mean(0)) for seg in ("thigh", "shank")}
        return Estimate(qa, np.asarray(info["j_thigh"]), np.asarray(info["j_shank"]), **z)

    return run


# --------------------------------------------------------------------------- scoring
def axis_error_deg(u, v) -> float:
    """Angle between two axes, deg, sign ignored; NaN where ``u`` is missing."""
    if u is None:
        return float("nan")
    u, v = np.asarray(u, np.float64), np.asarray(v, np.float64)
    c = abs(u @ v) / (np.linalg.norm(u) * np.linalg.norm(v))
    return float(np.degrees(np.arccos(min(c, 1.0))))


def bout_mask(d: dict) -> np.ndarray:
    m = np.zeros(len(d["thigh_gyr"]), bool)
    for a, b in d["trials"]:
        m[a:b] = True
    return m


def truth_axes_prefix(d: dict, axes: str = "functional") -> str:
    """The key prefix of the reference axes: ``true_`` (the functional frames, ``axes="functional"``)
    or those of the frames ``truth_deg`` is in (``axes="truth"``: ``true_lab_``, ``true_mocap_``)."""
    if axes not in ("functional", "truth"):
        raise ValueError(f"axes must be 'functional' or 'truth', got {axes!r}")
    truth = str(d.get("sim_truth", "functional"))
    return "true_" if axes == "functional" or truth == "functional" else f"true_{truth}_"


def score(est: Estimate, d: dict, axes: str = "functional") -> dict:
    """Axis errors (vs :func:`truth_axes_prefix`'s axes), RMS, error mean and SD, and r per axis of
    one estimate over the session's movement bouts."""
    m = bout_mask(d)
    e, t = est.angles[m], np.asarray(d["truth_deg"], np.float64)[m]
    ok = np.all(np.isfinite(e), axis=1)
    err = (e - t + 180.0) % 360.0 - 180.0
    nan3 = np.full(3, np.nan)
    rms = np.sqrt(np.mean(err[ok] ** 2, axis=0)) if ok.all() else nan3
    mean, sd = (np.mean(err, axis=0), np.std(err, axis=0)) if ok.all() else (nan3, nan3)
    r = np.array([np.corrcoef(e[ok, i], t[ok, i])[0, 1] if np.std(e[ok, i]) > 0 else np.nan for i in range(3)])
    out = {"rms": rms, "mean": mean, "sd": sd, "r": r, "note": est.note, "sigma": nan3 if est.sigma is None else est.sigma}
    # how much of IE / AA no function of the truth's FE explains: the truth's, the estimate's, the error's
    out["beyond_fe"] = (np.stack([beyond_fe_share(x[:, 1:], t[:, 0], ok) for x in (t, e, err)]) if ok.all()
                        else np.full((3, 2), np.nan))
    ref = truth_axes_prefix(d, axes)
    for k in ("n_thigh", "n_shank", "z_thigh", "z_shank"):
        out[k] = axis_error_deg(getattr(est, k), d[f"{ref}{k}"])
    # where the truth's X points from the estimate's hinge (right-knee sense: negated on a left knee)
    sign = 1.0 if str(d.get("sim_side", "right")) == "right" else -1.0
    for seg in ("thigh", "shank"):
        n, z = getattr(est, f"n_{seg}"), getattr(est, f"z_{seg}")
        out[f"dir_{seg}"] = (np.full(2, np.nan) if n is None else
                             sign * np.degrees(np.asarray(axis_direction(jnp.asarray(z), jnp.asarray(n), jnp.asarray(d[f"{ref}n_{seg}"])), np.float64)))
    return out


def failed_score(e: Exception) -> dict:
    """:func:`score`'s row for a method that raised: every figure NaN, the error as its note."""
    return {**{k: np.full(3, np.nan) for k in ("rms", "mean", "sd", "r", "sigma")}, "note": f"failed: {type(e).__name__}: {e}"[:120],
            **{k: float("nan") for k in ("n_thigh", "n_shank", "z_thigh", "z_shank")},
            **{k: np.full(2, np.nan) for k in ("dir_thigh", "dir_shank")}, "beyond_fe": np.full((3, 2), np.nan)}


def pooled(rows: list[dict]) -> dict:
    """Subjects pooled: RMS, error mean and SD root-mean-square, r mean, axis errors mean."""
    out = {k: np.sqrt(np.mean([r[k] ** 2 for r in rows], axis=0)) for k in ("rms", "mean", "sd", "sigma")}
    # the reported sigma against the error, subject by subject: the worst ratio each way (IE, AA)
    ratio = np.array([r["sigma"][1:] / r["rms"][1:] for r in rows])
    out["ratio_min"], out["ratio_max"] = ratio.min(axis=0), ratio.max(axis=0)
    out["r"] = np.mean([r["r"] for r in rows], axis=0)
    out["rms_subjects"] = np.array([r["rms"] for r in rows])  # (subjects, 3): FE, IE, AA, deg
    out["beyond_fe"] = np.mean([r["beyond_fe"] for r in rows], axis=0)
    for k in ("n_thigh", "n_shank", "z_thigh", "z_shank"):
        out[k] = float(np.mean([r[k] for r in rows]))
    for k in ("dir_thigh", "dir_shank"):
        out[k] = np.array([r[k] for r in rows])  # (subjects, 2): turn, elevation, deg
    out["notes"] = sorted({r["note"] for r in rows if r["note"]})
    return out


def run(args) -> tuple[dict, dict]:
    methods = {k: v[1] for k, v in OPTIONS.items() if k in args.options}
    if not args.no_qmt:
        try:
            import qmt

            methods["qmt"] = qmt_option(qmt)
        except ImportError:
            print("qmt not installed: its rows are left out", file=sys.stderr)
    res, ranges = {}, {}
    for mv in args.movements:
        for proto in args.protocols:
            for strap in args.straps:
                key = (mv, proto, strap)
                for seed in args.seeds:
                    t0 = time.perf_counter()
                    _CALIBRATIONS.clear()
                    d = sim_human.simulate_human(mv, seed, calibration_movement=(proto == "cal"), loose_strap=strap,
                                                 truth=args.truth, duration_s=args.duration, tissue=not args.no_tissue,
                                                 knee3d=args.knee == "3d", lab_turn=sim_human.LAB_TURNS[args.lab_turn],
                                                 **sim_human.person_options(args))
                    m = bout_mask(d)
                    ranges.setdefault(key, []).append(np.percentile(d["truth_deg"][m], [2, 98], axis=0))
                    for name, fn in methods.items():
                        try:
                            sc = score(fn(d), d, args.axes)
                        except Exception as e:  # noqa: BLE001 - a failing method is a result
                            sc = failed_score(e)
                        res.setdefault(key + (name,), []).append(sc)
                    print(f"  {mv} {proto} strap {strap:g} seed {seed}: {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    return {k: pooled(v) for k, v in res.items()}, {k: np.mean(v, axis=0) for k, v in ranges.items()}


def _f(x, nd=2):
    return "n/a" if not np.isfinite(x) else f"{x:.{nd}f}"


def _lead(mv: str, proto: str, strap: float, meth: str) -> str:
    """A table row's first four cells: movement, protocol, strap, method."""
    return f"| {mv} | {proto} | {'off' if not strap else f'{strap:g} deg'} | {meth} | "


def _ratios(v: dict) -> str:
    """The reported sigma over the RMS error, pooled, with the subjects' smallest and largest (IE / AA)."""
    pooled_ratio = v["sigma"][1:] / v["rms"][1:]
    return " / ".join(f"{_f(p)} ({_f(lo)}-{_f(hi)})" for p, lo, hi in zip(pooled_ratio, v["ratio_min"], v["ratio_max"]))


def table(res: dict, ranges: dict, methods: list[str]) -> str:
    lines = ["| movement | protocol | strap | method | hinge err T / S | sup. err T / S | RMS FE / IE / AA | IE err mean / SD | AA err mean / SD "
             "| r FE / IE / AA | true IE / AA range | reported 1 sigma IE / AA | sigma / RMS IE / AA (pooled; subjects' min-max) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (mv, proto, strap), rng in ranges.items():
        rr = f"{rng[1, 1] - rng[0, 1]:.1f} / {rng[1, 2] - rng[0, 2]:.1f}"
        for meth in methods:
            v = res.get((mv, proto, strap, meth))
            if v is None:
                continue
            lines.append(
                f"{_lead(mv, proto, strap, meth)}{_f(v['n_thigh'], 1)} / {_f(v['n_shank'], 1)} | "
                f"{_f(v['z_thigh'], 1)} / {_f(v['z_shank'], 1)} | {' / '.join(_f(x) for x in v['rms'])} | "
                f"{_f(v['mean'][1])} / {_f(v['sd'][1])} | {_f(v['mean'][2])} / {_f(v['sd'][2])} | {' / '.join(_f(x) for x in v['r'])} | {rr} | "
                f"{_f(v['sigma'][1], 1)} / {_f(v['sigma'][2], 1)} | {_ratios(v)} |")
    return "\n".join(lines)


def directions(res: dict, methods: list[str], ref: str) -> str:
    """Where the truth's X points from each method's hinge axes: turn / elevation (deg, right-knee
    sense, :func:`kneejax.frames.axis_direction`), the mean over the subjects, and the turns' range."""
    lines = [f"| movement | protocol | strap | method | X of {ref} from the method's hinge, turn / elevation (deg, right-knee sense; "
             "mean, turn's range): thigh | shank |", "|---|---|---|---|---|---|"]
    for (mv, proto, strap, meth), v in res.items():
        if meth not in methods or not np.isfinite(v["dir_thigh"]).all():
            continue
        cells = [f"{_f(d[:, 0].mean(), 1)} / {_f(d[:, 1].mean(), 1)} ({_f(d[:, 0].min(), 1)} to {_f(d[:, 0].max(), 1)})"
                 for d in (v["dir_thigh"], v["dir_shank"])]
        lines.append(f"{_lead(mv, proto, strap, meth)}{cells[0]} | {cells[1]} |")
    return "\n".join(lines)


def beyond_fe_table(res: dict, methods: list[str]) -> str:
    """The share of IE's and AA's SD beyond a cubic in the truth's FE (:func:`kneejax.metrics.beyond_fe_share`),
    mean over the subjects, of the truth, the estimate and the error: near 0 where it follows flexion."""
    lines = ["| movement | protocol | strap | method | beyond FE, IE / AA: truth | estimate | error |", "|---|---|---|---|---|---|---|"]
    for (mv, proto, strap, meth), v in res.items():
        if meth in methods:
            cells = " | ".join(f"{_f(b[0])} / {_f(b[1])}" for b in v["beyond_fe"])
            lines.append(f"{_lead(mv, proto, strap, meth)}{cells} |")
    return "\n".join(lines)


def spread_table(res: dict, methods: list[str]) -> str:
    """Each subject's RMS error: the smallest, the median and the largest over the subjects. One real
    recording is one person: it is compared with the simulated people's spread, not only with their
    pooled RMS."""
    lines = ["| movement | protocol | strap | method | subjects | RMS FE / IE / AA per subject: min, median, max |",
             "|---|---|---|---|---|---|"]
    for (mv, proto, strap, meth), v in res.items():
        if meth in methods:
            s = v["rms_subjects"]
            cells = " / ".join(f"{_f(np.nanmin(s[:, i]))}, {_f(np.nanmedian(s[:, i]))}, {_f(np.nanmax(s[:, i]))}" for i in range(3))
            lines.append(f"{_lead(mv, proto, strap, meth)}{len(s)} | {cells} |")
    return "\n".join(lines)


def analog(methods: list[str], seeds) -> str:
    """AA slope and r on the knee analog's vertical_aa scenario, per kneejax option."""
    from kneejax import metrics, scenarios

    lines = ["| method | AA RMS | AA slope | AA r | IE RMS | FE RMS |", "|---|---|---|---|---|---|"]
    for meth in methods:
        if meth not in OPTIONS:
            continue
        est, tru, msk = [], [], []
        for seed in seeds:
            _CALIBRATIONS.clear()
            d = scenarios.build("vertical_aa", None, seed=seed)
            est.append(OPTIONS[meth][1](d).angles)
            tru.append(np.asarray(d["truth_deg"], np.float64))
            msk.append(bout_mask(d))
        e, t, m = (np.concatenate(x) for x in (est, tru, msk))
        a = metrics.agreement(e, t, m).as_dict()
        lines.append(f"| {meth} | {a['AA']['rms']:.2f} | {a['AA']['slope']:.2f} | {a['AA']['r']:.2f} | {a['IE']['rms']:.2f} | {a['FE']['rms']:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--small", action="store_true", help="walking and drop landings, strap off, seeds 1 2, 30 s")
    p.add_argument("--movements", nargs="+", default=list(sim_human.HUMAN_MOVEMENTS), choices=sim_human.HUMAN_MOVEMENTS)
    p.add_argument("--protocols", nargs="+", default=["cal", "nocal"], choices=["cal", "nocal"])
    p.add_argument("--straps", type=float, nargs="+", default=[0.0, 3.0], help="loose-strap amplitudes, deg (0: off), one row set each")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--duration", type=float, default=None, help="movement seconds per session (default: per movement)")
    p.add_argument("--truth", default="functional", choices=list(sim_human.TRUTHS),
                   help="the angles scored against: functional frames, a lab's landmark frames, or the older marker model")
    p.add_argument("--axes", default="functional", choices=["functional", "truth"],
                   help="axis errors against the functional axes or against the frames of --truth (the lab's)")
    p.add_argument("--lab-turn", default="person", choices=list(sim_human.LAB_TURNS),
                   help="--truth lab: the landmark frames turned each person's own way, or one way for everyone (one lab; sim_human.LAB_TURNS)")
    sim_human.add_person_arguments(p)
    p.add_argument("--no-tissue", action="store_true", help="no soft-tissue wobble (exactness checks)")
    p.add_argument("--knee", default="3d", choices=["3d", "hinge"], help="hinge: IE = AA = 0 throughout (exactness checks)")
    p.add_argument("--options", nargs="+", default=[k for k in OPTIONS if k not in ONE_WORLD], choices=list(OPTIONS),
                   help=f"the methods (default: all but {', '.join(sorted(ONE_WORLD))}, which need --vendor-heading field)")
    p.add_argument("--no-qmt", action="store_true")
    p.add_argument("--analog", action="store_true", help="also the knee analog's vertical_aa scenario (AA slope, r)")
    p.add_argument("--json", help="write the pooled numbers here")
    p.add_argument("--write-docs", action="store_true", help="replace the table in docs/human.md")
    a = p.parse_args(argv)
    if a.small:
        a.movements, a.seeds, a.duration, a.straps = ["walking", "drop_landing"], a.seeds[:2], a.duration or 30.0, [0.0]
    res, ranges = run(a)
    methods = list(a.options) + (["qmt"] if any(k[3] == "qmt" for k in res) else [])
    cmd = "python benchmarks/human.py " + " ".join(argv if argv is not None else sys.argv[1:])
    extra = (("" if not a.no_tissue else ", no soft tissue") + ("" if a.knee == "3d" else ", hinge knee")
             + sim_human.person_description(a))
    ref = "the functional axes" if a.axes == "functional" or a.truth == "functional" else f"the {a.truth} truth's axes"
    block = (f"{table(res, ranges, methods)}\n\n{directions(res, methods, ref)}\n\n{beyond_fe_table(res, methods)}\n\n{spread_table(res, methods)}\n\nErrors in degrees; {a.sensors} sensors{extra}, truth {a.truth}, "
             f"axis errors vs {ref}, seeds {a.seeds}. "
             f"Made by `{cmd.strip()}`.")
    notes = sorted({n for v in res.values() for n in v["notes"] if n != "given" and not n.startswith("detected")})
    if notes:
        block += "\n\nNotes: " + "; ".join(notes)
    if a.analog:
        block += "\n\nKnee analog, `vertical_aa` (AA moved with the leg vertical), seeds pooled:\n\n" + analog(methods, a.seeds)
    print(block)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({" ".join(map(str, k)): {kk: (vv.tolist() if isinstance(vv, np.ndarray) else vv) for kk, vv in v.items()} for k, v in res.items()}, f, indent=1)
    if a.write_docs:
        replace_block(DOC, BEGIN, END, block)
    return 0


if __name__ == "__main__":
    sys.exit(main())
