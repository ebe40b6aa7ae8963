"""Calibration windows found automatically, for recordings without a designed calibration sequence.

kneejax calibrates from two windows of a session (Section 2.2): ``still`` (both IMUs at rest, the
segments in their standing pose: the zero pose, FE = IE = AA = 0) and ``hinge_cal`` (the knee
moving predominantly as a hinge, for the Seel et al. 2014 hinge-axis fit). A real recording often
has neither marked. This module finds them:

* **hinge_cal** -- windows of ``win_s`` seconds (hop ``hop_s``) are scored by how concentrated
  each segment's rotation is about one axis: ``c = lambda_1 / (lambda_1 + lambda_2 + lambda_3)``
  of ``sum w w^T`` (1 for a pure rotation about a fixed sensor axis, 1/3 for isotropic turning),
  and the window's score is the smaller of the two segments' ``c``, provided both turn with an RMS
  rate of at least ``min_rate``. A flexion with the thigh swinging about the hinge scores near 1;
  real walking about 0.55-0.7 (the hip adds its own rotations), sitting down or standing up
  similar but for a few seconds only, rest 0. Consecutive qualifying windows (score >=
  ``min_score``) form stretches; the longest stretch wins (longest ``max_s`` seconds of it, centred on its best window).
  If none qualifies, the best single window is used and the report says so.
* **still** -- samples where both gyro norms (moving mean over ``smooth_s``) are below
  ``gyr_max`` and both accelerometer norms are steady (moving std below ``acc_std_max``) and
  within ``acc_tol`` of g; runs of at least ``min_s`` seconds are candidates (trimmed by
  ``trim_s`` at both ends). Sitting is as still as standing, so the candidates are compared by
  *pose*: for each segment, the angle between the gravity direction in the candidate (sensor
  frame) and the mean gravity direction during the hinge window (walking, or a flexion about the
  straight knee, averages to about the upright pose). Candidates within ``pose_tol`` of the best
  one are kept and the longest of them wins. Without a hinge window the longest candidate wins.

:func:`fill_windows` takes a session dictionary (the NPZ contract) lacking ``still`` and/or
``hinge_cal`` and returns a copy with them filled in plus a :class:`WindowReport` that says what
was used and why. Windows given by hand are kept (and reported as such).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import numpy as np

from . import units
from .rotations import angle_between, normalize
from .session import MIN_HINGE_S, MIN_STILL_S, STILL_ACC_STD_MAX, STILL_GYR_MAX, SessionError, _window, check_signals

__all__ = ["WindowReport", "detect_hinge", "detect_still", "fill_windows", "hinge_scores"]


@dataclasses.dataclass(frozen=True)
class WindowReport:
    """Which calibration windows a session uses and how they were found.

    Attributes:
        still, hinge_cal: ``[start, stop)`` sample indices.
        still_source, hinge_source: ``"given"`` (by the file or by hand) or ``"detected"``.
        fs: sample rate, Hz (to print seconds).
        still_pose_deg: for a detected still window, the angle (deg, thigh and shank) between its
            gravity direction and the hinge window's mean gravity direction; ``None`` otherwise.
        hinge_score: the hinge window's concentration score (see the module docstring).
        notes: plain-language remarks (weak detections, fallbacks).
    """

    still: tuple[int, int]
    hinge_cal: tuple[int, int]
    still_source: str
    hinge_source: str
    fs: float
    still_pose_deg: tuple[float, float] | None = None
    hinge_score: float | None = None
    notes: tuple[str, ...] = ()

    def describe(self) -> str:
        """A few lines for a person: the windows in seconds and samples, and how they were found."""

        def span(w):
            return f"{w[0] / self.fs:.2f}-{w[1] / self.fs:.2f} s (samples {w[0]}:{w[1]}, {(w[1] - w[0]) / self.fs:.1f} s)"

        s = f"still      {span(self.still)}, {self.still_source}"
        if self.still_pose_deg is not None:
            s += f"; gravity {self.still_pose_deg[0]:.0f} deg (thigh) / {self.still_pose_deg[1]:.0f} deg (shank) from the hinge window's mean"
        h = f"hinge_cal  {span(self.hinge_cal)}, {self.hinge_source}"
        if self.hinge_score is not None:
            h += f"; rotation concentrated about one axis: score {self.hinge_score:.2f} (1 = pure hinge)"
        return "\n".join([s, h] + [f"note: {n}" for n in self.notes])


# --------------------------------------------------------------------------- helpers
def _moving(x: np.ndarray, k: int) -> np.ndarray:
    """Centred moving mean over ``k`` samples along axis 0 (edges use the available samples)."""
    k = max(int(k), 1)
    c = np.cumsum(np.concatenate([np.zeros((1,) + x.shape[1:]), x], axis=0), axis=0)
    n = len(x)
    lo = np.clip(np.arange(n) - k // 2, 0, n)
    hi = np.clip(np.arange(n) - k // 2 + k, 0, n)
    return (c[hi] - c[lo]) / (hi - lo).reshape((-1,) + (1,) * (x.ndim - 1))


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of the runs of ``True``."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[::2].tolist(), d[1::2].tolist()))


def _unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(normalize(np.asarray(v, np.float64)))


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(units.rad2deg(angle_between(np.asarray(a, np.float64), np.asarray(b, np.float64))))


def _arrays(d: Mapping[str, Any], source: str) -> tuple[float, dict[str, np.ndarray]]:
    """``fs`` and the gyro and accelerometer arrays, after the session's own checks
    (:func:`kneejax.session.check_signals`: fs, shapes, lengths, NaN, units)."""
    fs, arrays = check_signals(d, source)
    return fs, {k: arrays[k] for k in ("thigh_gyr", "shank_gyr", "thigh_acc", "shank_acc")}


# --------------------------------------------------------------------------- hinge
def hinge_scores(gyr_thigh: np.ndarray, gyr_shank: np.ndarray, fs: float, win_s: float = 4.0, hop_s: float = 0.5, min_rate: float = 0.5):
    """Concentration score of sliding windows: ``(starts, stops, score)`` (see the module docstring).

    ``score`` is ``min(c_thigh, c_shank)`` where both segments' RMS rate is at least ``min_rate``
    (rad/s), else 0.
    """
    n = len(gyr_thigh)
    w = min(int(round(win_s * fs)), n)
    h = max(int(round(hop_s * fs)), 1)
    if n < w:
        w = n
    starts = np.arange(0, n - w + 1, h)
    stops = starts + w
    # windowed sums of w w^T through cumulative sums: (n+1, 3, 3)
    scores = np.ones(len(starts))
    for g in (gyr_thigh, gyr_shank):
        outer = g[:, :, None] * g[:, None, :]
        c = np.concatenate([np.zeros((1, 3, 3)), np.cumsum(outer, axis=0)], axis=0)
        m = c[stops] - c[starts]  # (K, 3, 3)
        ev = np.linalg.eigvalsh(m)  # ascending
        tr = np.maximum(ev.sum(axis=1), 1e-12)
        conc = ev[:, -1] / tr
        rms = np.sqrt(tr / w)
        scores = np.minimum(scores, np.where(rms >= min_rate, conc, 0.0))
    return starts, stops, scores


def detect_hinge(
    gyr_thigh: np.ndarray,
    gyr_shank: np.ndarray,
    fs: float,
    *,
    win_s: float = 4.0,
    hop_s: float = 0.5,
    min_rate: float = 0.5,
    min_score: float = 0.5,
    max_s: float = 30.0,
) -> tuple[tuple[int, int], float, list[str]]:
    """A stretch where the knee moves predominantly as a hinge: ``((start, stop), score, notes)``.

    Raises :class:`ValueError` when neither segment turns enough anywhere (no movement at all).
    """
    starts, stops, score = hinge_scores(gyr_thigh, gyr_shank, fs, win_s, hop_s, min_rate)
    w = min(int(round(win_s * fs)), len(gyr_thigh))
    notes: list[str] = []
    if len(score) == 0 or float(score.max()) <= 0:
        raise ValueError(
            f"no stretch of {win_s:g} s where both segments turn with an RMS rate of at least {min_rate:g} rad/s: "
            "cannot find a movement for the hinge-axis fit; give hinge_cal by hand"
        )
    ok = score >= min_score
    if not ok.any():
        i = int(np.argmax(score))
        notes.append(
            f"no window reached the hinge score {min_score:g}; using the best one ({score[i]:.2f}): "
            "the hinge axes may be poor"
        )
        return (int(starts[i]), int(stops[i])), float(score[i]), notes
    # consecutive qualifying windows form stretches (a gap of one hop breaks a stretch)
    stretches: list[list[int]] = []  # [first window, last window]
    for i in np.flatnonzero(ok):
        if stretches and i == stretches[-1][1] + 1:
            stretches[-1][1] = i
        else:
            stretches.append([i, i])
    length = [stops[b] - starts[a] for a, b in stretches]
    a, b = stretches[int(np.argmax(length))]
    lo, hi = int(starts[a]), int(stops[b])
    cap = int(round(max_s * fs))
    if hi - lo > cap:
        best = a + int(np.argmax(score[a : b + 1]))
        mid = (starts[best] + stops[best]) // 2
        lo = int(np.clip(mid - cap // 2, lo, hi - cap))
        hi = lo + cap
    # windows overhang the movement by up to a window length: trim rest at both ends
    k = max(int(round(0.25 * fs)), 1)
    active = np.ones(hi - lo, bool)
    for g in (gyr_thigh, gyr_shank):
        active &= _moving(np.linalg.norm(g[lo:hi], axis=1), k) > 0.25 * min_rate
    idx = np.flatnonzero(active)
    if len(idx) and (idx[-1] + 1 - idx[0]) >= MIN_HINGE_S * fs:
        lo, hi = lo + int(idx[0]), lo + int(idx[-1]) + 1
    inside = (starts >= lo - w // 2) & (stops <= hi + w // 2)
    sc = score[inside] if inside.any() else score[a : b + 1]
    return (lo, hi), float(np.mean(sc)), notes


# --------------------------------------------------------------------------- still
def _still_candidates(d: dict[str, np.ndarray], fs: float, smooth_s, gyr_max, acc_std_max, acc_tol, min_s, trim_s):
    k = max(int(round(smooth_s * fs)), 1)
    mask = np.ones(len(d["thigh_gyr"]), bool)
    for seg in ("thigh", "shank"):
        gn = _moving(np.linalg.norm(d[f"{seg}_gyr"], axis=1), k)
        an = np.linalg.norm(d[f"{seg}_acc"], axis=1)
        am = _moving(an, k)
        astd = np.sqrt(np.maximum(_moving(an * an, k) - am * am, 0.0))
        mask &= (gn < gyr_max) & (astd < acc_std_max) & (np.abs(am - units.G) < acc_tol)
    trim = int(round(trim_s * fs))
    out = []
    for a, b in _runs(mask):
        a, b = a + trim, b - trim
        if b - a >= min_s * fs:
            out.append((a, b))
    return out


def detect_still(
    d: Mapping[str, Any],
    hinge: tuple[int, int] | None = None,
    *,
    min_s: float = 1.5,
    smooth_s: float = 0.25,
    gyr_max: float = STILL_GYR_MAX,
    acc_std_max: float = STILL_ACC_STD_MAX,
    acc_tol: float = 0.15 * units.G,
    trim_s: float = 0.1,
    pose_tol: float = 15.0,
    source: str = "<session>",
) -> tuple[tuple[int, int], tuple[float, float] | None, list[str]]:
    """The still period in the standing pose: ``((start, stop), pose angles in deg or None, notes)``.

    ``hinge``: a hinge window whose mean gravity direction stands for the upright pose (see the
    module docstring). Raises :class:`SessionError` when no still stretch of ``min_s`` exists.
    """
    fs, arr = _arrays(d, source)
    cands = _still_candidates(arr, fs, smooth_s, gyr_max, acc_std_max, acc_tol, min_s, trim_s)
    notes: list[str] = []
    if not cands:
        raise SessionError(
            f"{source}: field 'still': no stretch of {min_s:g} s where both IMUs are at rest "
            f"(gyro below {gyr_max:g} rad/s, accelerometer steady near g); give the still window by hand"
        )
    if hinge is None:
        w = max(cands, key=lambda c: c[1] - c[0])
        notes.append("no hinge window to compare poses with: the longest still stretch was taken (it may not be the standing pose)")
        return w, None, notes
    h = slice(*hinge)
    ref = {seg: _unit(np.mean(_unit(arr[f"{seg}_acc"][h]), axis=0)) for seg in ("thigh", "shank")}  # rows normalised at once
    poses = []
    for a, b in cands:
        poses.append(tuple(_angle_deg(_unit(arr[f"{seg}_acc"][a:b].mean(axis=0)), ref[seg]) for seg in ("thigh", "shank")))
    worst = np.array([max(p) for p in poses])
    keep = [i for i in range(len(cands)) if worst[i] <= worst.min() + pose_tol]
    i = max(keep, key=lambda j: cands[j][1] - cands[j][0])
    rejected = len(cands) - len(keep)
    if rejected:
        notes.append(f"{rejected} other still stretch(es) rejected: segments not in the pose they average during the hinge movement (e.g. sitting)")
    if worst[i] > 35.0:
        notes.append(f"the still window's pose differs by {worst[i]:.0f} deg from the hinge window's mean: it may not be the standing pose")
    return cands[i], poses[i], notes


# --------------------------------------------------------------------------- filling a session
def _given(d: Mapping[str, Any], key: str, override, source: str, n: int, fs: float, min_s: float) -> tuple[int, int] | None:
    """The window ``key`` passed by hand (``override``) or in ``d``, checked as given; ``None`` if neither."""
    src = {key: override} if override is not None else d
    if src.get(key) is None:
        return None
    w = _window(src, key, source, n, fs, min_s)
    return int(w[0]), int(w[1])


def fill_windows(
    d: Mapping[str, Any],
    still: tuple[int, int] | None = None,
    hinge_cal: tuple[int, int] | None = None,
    *,
    source: str = "<session>",
    hinge_options: Mapping[str, Any] | None = None,
    still_options: Mapping[str, Any] | None = None,
) -> tuple[dict[str, Any], WindowReport]:
    """A copy of session dictionary ``d`` with ``still`` and ``hinge_cal``, and a report.

    Windows passed here (``[start, stop)`` samples) take precedence over those in ``d``; those
    still missing are detected (:func:`detect_hinge` first, whose mean pose then picks the still
    window among the still stretches, :func:`detect_still`).
    """
    fs, arr = _arrays(d, source)
    out = dict(d)
    notes: list[str] = []
    n = len(arr["thigh_gyr"])
    h = _given(d, "hinge_cal", hinge_cal, source, n, fs, MIN_HINGE_S)
    hinge_source, score = "given", None
    if h is None:
        try:
            h, score, n = detect_hinge(arr["thigh_gyr"], arr["shank_gyr"], fs, **dict(hinge_options or {}))
        except ValueError as e:
            raise SessionError(f"{source}: field 'hinge_cal': {e}") from None
        if (h[1] - h[0]) < MIN_HINGE_S * fs:
            raise SessionError(f"{source}: field 'hinge_cal': the detected hinge movement is only {(h[1] - h[0]) / fs:.1f} s; give hinge_cal by hand")
        hinge_source = "detected"
        notes += n
    s = _given(d, "still", still, source, n, fs, MIN_STILL_S)
    still_source, pose = "given", None
    if s is None:
        s, pose, n = detect_still(d, h, source=source, **dict(still_options or {}))
        if (s[1] - s[0]) < MIN_STILL_S * fs:  # pragma: no cover - min_s >= MIN_STILL_S by default
            raise SessionError(f"{source}: field 'still': the detected still period is too short")
        still_source = "detected"
        notes += n
    out["still"] = np.array(s, dtype=np.int64)
    out["hinge_cal"] = np.array(h, dtype=np.int64)
    return out, WindowReport(
        still=s,
        hinge_cal=h,
        still_source=still_source,
        hinge_source=hinge_source,
        fs=fs,
        still_pose_deg=pose,
        hinge_score=score,
        notes=tuple(notes),
    )
