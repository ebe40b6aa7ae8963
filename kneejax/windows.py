"""Calibration windows found automatically, for recordings without a designed calibration sequence.

kneejax calibrates from two windows of a session (Section 2.2): ``still`` (both IMUs at rest, the
segments in their standing pose: the zero pose, FE = IE = AA = 0) and ``hinge_cal`` (the knee
moving as a hinge, flexion only, for the Seel et al. 2014 hinge-axis fit). A real recording often
has neither marked, and many (walking, drop landings, cutting) have no flexion-only movement at
all. This module finds what there is:

* **hinge_cal** -- windows of ``win_s`` seconds (hop ``hop_s``) where both segments turn (RMS
  rate at least ``min_rate``) are scored by the hinge constraint of Seel et al. 2014,
  ``|w_T x j_T| = |w_S x j_S|``, with the axes fitted per window (:func:`hinge_residual`: the
  constraint's RMS over the RMS rate, on low-passed, bias-corrected rates). A flexion-only
  movement leaves a residual of about a percent, ordinary movement (walking, landings, cutting)
  several times more, since IE, AA and the soft tissue move too (the measured residuals:
  docs/real_data.md, "What it finds"). Runs of windows at most
  ``max_residual`` (3%) form stretches; the longest of at least ``min_s`` seconds wins (at most
  ``max_s`` of it, rest trimmed from its ends).
  Without one the recording has **no flexion-only movement**: :func:`fill_windows` then leaves
  ``hinge_cal`` out and marks the session :data:`ORDINARY` (``d[CALIBRATION_MOVEMENT]``), so that
  the hinge axes can come from the ordinary movement; :func:`no_flexion_error` is the error where
  they cannot. A knee whose IE and AA follow FE in proportion moves about one (tilted) axis: the
  constraint does not see that, so squats (and, in stretches, stairs) can count as flexion-only.
  A squat's thigh and shank turn about parallel axes in step, which leaves the hinge fit's axes
  undetermined: :func:`kneejax.calibrate` sees that in the fit (``kneejax.calibration.undetermined``)
  and calibrates from the movement instead.
* **still** -- samples where both gyro norms (moving mean over ``smooth_s``) are below
  ``gyr_max`` and both accelerometer norms are steady (moving std below ``acc_std_max``) and
  within ``acc_tol`` of g; runs of at least ``min_s`` seconds are candidates (trimmed by
  ``trim_s`` at both ends). Sitting is as still as standing, so the candidates are compared by
  *pose*: for each segment, the angle between the gravity direction in the candidate (sensor
  frame) and the mean gravity direction during the hinge window or, without one, during all the
  movement (walking, landings, or a flexion about the straight knee average to about the upright
  pose). Candidates within ``pose_tol`` of the best one are kept and the longest of them wins.
* **no usable movement** -- a recording in which no ``win_s`` window has both segments turning
  faster than the still limit (:data:`kneejax.session.STILL_GYR_MAX`) has nothing to calibrate the
  hinge axes from: a :class:`~kneejax.SessionError` naming ``hinge_cal``.

:func:`fill_windows` takes a session dictionary (the NPZ contract) lacking ``still`` and/or
``hinge_cal`` and returns a copy with them filled in plus a :class:`WindowReport` that says what
was used and why. Windows given by hand are kept (and reported as such). Every combination of
given and missing windows either comes back filled, comes back marked :data:`ORDINARY`, or raises
an error that names the window it could not find.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
from jaxtyping import Float

from . import units
from .hinge_constraint import (
    axis_pairs,
    from_spherical,
    lowpass,
    principal_axes,
    seel_jacobian,
    seel_residual,
    spherical_jacobian,
    to_spherical,
)
from .least_squares import levenberg_marquardt_batch
from .session import (
    HINGE_MIN_RATE,
    MIN_HINGE_S,
    MIN_STILL_S,
    STILL_ACC_STD_MAX,
    STILL_GYR_MAX,
    SessionError,
    _window,
    check_signals,
)

__all__ = [
    "CALIBRATION_MOVEMENT",
    "FLEXION",
    "ORDINARY",
    "HingeSearch",
    "NoMovementError",
    "WindowReport",
    "detect_hinge",
    "detect_still",
    "fill_windows",
    "hinge_residual",
    "hinge_scores",
    "no_flexion_error",
]


#: key of the session dictionary :func:`fill_windows` returns: :data:`FLEXION` where ``hinge_cal``
#: holds a flexion-only movement (given or detected), :data:`ORDINARY` where the recording has none
#: and the hinge axes must come from its ordinary movement
CALIBRATION_MOVEMENT = "calibration_movement"
FLEXION = "flexion"
ORDINARY = "ordinary"


@dataclasses.dataclass(frozen=True)
class WindowReport:
    """Which calibration windows a session uses and how they were found.

    Attributes:
        still, hinge_cal: ``[start, stop)`` sample indices; ``hinge_cal`` is ``None`` when the
            recording has no flexion-only movement (``hinge_source == "none"``).
        still_source: ``"given"`` (by the file or by hand) or ``"detected"``.
        hinge_source: ``"given"``, ``"detected"`` or ``"none"``.
        fs: sample rate, Hz (to print seconds).
        still_pose_deg: for a detected still window, the angle (deg, thigh and shank) between its
            gravity direction and the mean gravity direction of ``still_reference``; ``None``
            otherwise.
        still_reference: ``"hinge window"`` or ``"movement"`` (all samples where both segments
            turn), what the standing pose was compared with.
        hinge_score: the hinge window's concentration score (see the module docstring).
        hinge_residual: the hinge residual (fraction of the RMS rate, :func:`hinge_residual`) of
            the detected window, or of the most hinge-like stretch when none qualified.
        notes: plain-language remarks (weak detections, fallbacks).
        input_notes: what the reader remarked (dropped or filled packets), shown with the windows.
    """

    still: tuple[int, int]
    hinge_cal: tuple[int, int] | None
    still_source: str
    hinge_source: str
    fs: float
    still_pose_deg: tuple[float, float] | None = None
    still_reference: str = "hinge window"
    hinge_score: float | None = None
    hinge_residual: float | None = None
    notes: tuple[str, ...] = ()
    input_notes: tuple[str, ...] = ()

    @property
    def calibration_movement(self) -> str:
        """:data:`FLEXION` or :data:`ORDINARY` (see :data:`CALIBRATION_MOVEMENT`)."""
        return FLEXION if self.hinge_cal is not None else ORDINARY

    def describe(self) -> str:
        """A few lines for a person: the windows in seconds and samples, and how they were found."""

        def span(w):
            return f"{w[0] / self.fs:.2f}-{w[1] / self.fs:.2f} s (samples {w[0]}:{w[1]}, {(w[1] - w[0]) / self.fs:.1f} s)"

        s = f"still      {span(self.still)}, {self.still_source}"
        if self.still_pose_deg is not None:
            s += (f"; gravity {self.still_pose_deg[0]:.0f} deg (thigh) / {self.still_pose_deg[1]:.0f} deg (shank) "
                  f"from the {self.still_reference}'s mean")
        if self.hinge_cal is None:
            h = "hinge_cal  none: no flexion-only movement in the recording"
        else:
            h = f"hinge_cal  {span(self.hinge_cal)}, {self.hinge_source}"
            if self.hinge_score is not None:
                h += f"; rotation concentrated about one axis: score {self.hinge_score:.2f} (1 = pure hinge)"
            if self.hinge_residual is not None:
                h += f", hinge residual {100 * self.hinge_residual:.1f}% of the rate"
        return "\n".join([s, h] + [f"note: {n}" for n in self.notes] + [f"input: {n}" for n in self.input_notes])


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
    """Rows of ``v`` (or ``v``) scaled to unit length (NumPy: one call per window shape would compile)."""
    v = np.asarray(v, np.float64)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two vectors, deg."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), float(a @ b))))


def _arrays(d: Mapping[str, Any], source: str, checked=None) -> tuple[float, dict[str, np.ndarray]]:
    """``fs`` and the gyro and accelerometer arrays, after the session's own checks
    (:func:`kneejax.session.check_signals`: fs, shapes, lengths, NaN, units; ``checked``: its
    result for ``d``'s arrays, where the caller has it)."""
    fs, arrays = check_signals(d, source) if checked is None else checked
    return fs, {k: arrays[k] for k in ("thigh_gyr", "shank_gyr", "thigh_acc", "shank_acc")}


# --------------------------------------------------------------------------- hinge
class HingeSearch(NamedTuple):
    """What :func:`detect_hinge` found.

    Attributes:
        window: ``[start, stop)`` samples of the flexion-only movement, or ``None`` when the
            recording has movement but none of it is flexion-only (calibrate from ordinary movement).
        score: mean concentration score of the windows in the chosen stretch (or of the best
            candidate when none qualified), 0-1.
        residual: the hinge residual of that stretch (:func:`hinge_residual`), a fraction of the
            RMS rate; ``None`` when no stretch was long enough to test.
        notes: plain-language remarks.
    """

    window: tuple[int, int] | None
    score: float | None
    residual: float | None
    notes: tuple[str, ...]


def hinge_scores(gyr_thigh: np.ndarray, gyr_shank: np.ndarray, fs: float, win_s: float = 4.0, hop_s: float = 0.5, min_rate: float = 0.5):
    """Concentration score of sliding windows: ``(starts, stops, score)`` (see the module docstring).

    ``score`` is ``min(c_thigh, c_shank)`` where both segments' RMS rate is at least ``min_rate``
    (rad/s), else 0.
    """
    n = len(gyr_thigh)
    w = min(int(round(win_s * fs)), n)
    h = max(int(round(hop_s * fs)), 1)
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


#: rate (Hz) the low-passed gyros are decimated to for the hinge residual
RESIDUAL_FS = 20.0
#: low-pass of the rates for the hinge residual, Hz (:func:`kneejax.hinge_constraint.lowpass`)
CUTOFF_HZ = 5.0


def _lowpassed(gyr: Float[np.ndarray, "N 3"], fs: float) -> Float[np.ndarray, "N 3"]:
    """The rates the hinge residual sees: :func:`kneejax.hinge_constraint.lowpass` at
    :data:`CUTOFF_HZ`, ends mirrored (the reflection the residual thresholds were set with)."""
    return lowpass(gyr, fs, CUTOFF_HZ, reflect="even")


def _seel_spherical(g_t: Float[np.ndarray, "B M 3"], g_s: Float[np.ndarray, "B M 3"]):
    """Seel et al. 2014's residual (rad/s) of B stretches of rates (rad/s, sensor frames) as a
    function of the axes' spherical angles ``p`` (rad; thigh's elevation and azimuth, then the
    shank's), with its Jacobian: the problem :func:`kneejax.least_squares.levenberg_marquardt_batch` solves.

    Unsmoothed norms (``smooth=0``): the score is compared with thresholds and reported, and near
    a hinge the perpendicular rates at 20 Hz are small enough that the fits' smoothing would move
    it by several percent of itself (docs/calibration.md)."""

    def residuals_and_jacobian(p: Float[np.ndarray, "B 4"]) -> tuple[Float[np.ndarray, "B M"], Float[np.ndarray, "B M 4"]]:
        j_t, j_s = from_spherical(p[:, None, :2], np), from_spherical(p[:, None, 2:], np)
        d_t, d_s = seel_jacobian(g_t, g_s, j_t, j_s, np, smooth=0.0)
        jac = np.concatenate([d_t @ np.swapaxes(spherical_jacobian(p[:, :2], np), 1, 2),
                              d_s @ np.swapaxes(spherical_jacobian(p[:, 2:], np), 1, 2)], axis=2)
        return seel_residual(g_t, g_s, j_t, j_s, np, smooth=0.0), jac

    return residuals_and_jacobian


def _residuals_lp(g_t: Float[np.ndarray, "B M 3"], g_s: Float[np.ndarray, "B M 3"], iters: int = 15, n_dirs: int = 3) -> Float[np.ndarray, " B"]:
    """Relative hinge residual (unitless) of each of B stretches of low-passed rates (rad/s).

    The fit starts from every pair of each segment's ``n_dirs`` principal rate directions and
    takes ``iters`` steps; the residual is its RMS over the RMS rate (``inf`` without rates)."""
    b, m = g_t.shape[:2]
    k = n_dirs
    lead_t, lead_s = (principal_axes(g, xp=np)[:, ::-1][:, :k] for g in (g_t, g_s))  # largest first
    a_t, a_s = axis_pairs(to_spherical(lead_t, np), to_spherical(lead_s, np), np)
    starts = np.concatenate([a_t, a_s], axis=-1).reshape(b * k * k, 4)
    rep_t, rep_s = np.repeat(g_t, k * k, axis=0), np.repeat(g_s, k * k, axis=0)
    _, cost = levenberg_marquardt_batch(_seel_spherical(rep_t, rep_s), starts, iters)
    cost = cost.reshape(b, k * k).min(axis=1)
    rate = np.sqrt(np.mean(0.5 * (np.sum(g_t * g_t, axis=-1) + np.sum(g_s * g_s, axis=-1)), axis=1))
    return np.where(rate > 0, np.sqrt(cost / m) / np.where(rate > 0, rate, 1.0), np.inf)


def hinge_residual(gyr_thigh: np.ndarray, gyr_shank: np.ndarray, fs: float) -> float:
    """How far a stretch is from a hinge: the relative residual of the hinge constraint.

    The gyroscope constraint of Seel et al. 2014 (the basis of the hinge-axis fit): for a hinge
    with axis ``j_T`` (thigh sensor frame) and ``j_S`` (shank sensor frame), the rates
    perpendicular to it are equal, ``|w_T x j_T| = |w_S x j_S|``. The axes are fitted by least
    squares (Levenberg-Marquardt from each pair of the segments' principal rate directions) on
    the rates low-passed at :data:`CUTOFF_HZ` (a strap's or soft tissue's wobble above 5 Hz is not
    knee motion) and decimated to about :data:`RESIDUAL_FS`. The result is the constraint's RMS
    over the RMS rate (dimensionless; docs/real_data.md lists typical values: well under 0.05 for
    flexion-only movements, squats and sit-to-stand, 0.06-0.12 for simulated walking, cutting
    and drop landings, 0.2-0.3 for real walking). A knee whose IE and AA follow FE in proportion
    (screw-home coupling) moves about one tilted axis: the constraint cannot tell that apart.
    """
    step = max(1, int(round(fs / RESIDUAL_FS)))
    g_t, g_s = _lowpassed(gyr_thigh, fs)[::step], _lowpassed(gyr_shank, fs)[::step]
    return float(_residuals_lp(g_t[None], g_s[None])[0])


def _stretches(ok: np.ndarray) -> list[tuple[int, int]]:
    """``(first, last)`` indices of the runs of ``ok``."""
    return [(a, b - 1) for a, b in _runs(ok)]


def _trim_rest(gyr_thigh, gyr_shank, fs, lo, hi, min_rate):
    """``[lo, hi)`` without the rest at its ends (windows overhang the movement)."""
    k = max(int(round(0.25 * fs)), 1)
    active = np.ones(hi - lo, bool)
    for g in (gyr_thigh, gyr_shank):
        active &= _moving(np.linalg.norm(g[lo:hi], axis=1), k) > 0.5 * min_rate
    idx = np.flatnonzero(active)
    if len(idx) and (idx[-1] + 1 - idx[0]) >= MIN_HINGE_S * fs:
        return lo + int(idx[0]), lo + int(idx[-1]) + 1
    return lo, hi


class NoMovementError(ValueError):
    """The two segments never turn enough together: nothing to calibrate the hinge axes from."""


def _window_rms(gyr, w: int) -> np.ndarray:
    """RMS rate (rad/s) of every ``w``-sample window of ``gyr`` ``(N, 3)``, ``(N - w + 1,)``."""
    c = np.concatenate([[0.0], np.cumsum(np.sum(np.asarray(gyr, np.float64) ** 2, axis=1))])
    return np.sqrt(np.maximum(c[w:] - c[:-w], 0.0) / w)


def _no_movement(rms_thigh: np.ndarray, rms_shank: np.ndarray, win_s: float, rate: float) -> str | None:
    """``None`` where some window has both segments turning at ``rate`` RMS (rad/s) or more, else
    what :class:`NoMovementError` says: each segment's most over any ``win_s`` window, and which
    segment stays still where only one does (a sit-to-stand's shank): its axis cannot come from
    its own rates, so that recording needs a flexion-only movement or another's calibration."""
    if np.any((rms_thigh >= rate) & (rms_shank >= rate)):
        return None
    most = {"thigh": float(rms_thigh.max()), "shank": float(rms_shank.max())}
    msg = (f"no {win_s:g} s stretch where both segments turn at {rate:g} rad/s RMS or more (the most over any {win_s:g} s: "
           f"thigh {most['thigh']:.3g}, shank {most['shank']:.3g} rad/s): the recording has no movement to calibrate the "
           "hinge axes from (all still, or movement too small)")
    slow = [seg for seg, r in most.items() if r < rate]
    if len(slow) == 1:
        other = "shank" if slow[0] == "thigh" else "thigh"
        msg += (f"; only the {other} moves, the {slow[0]} stays nearly still (as a shank does in a sit-to-stand), so the "
                f"{slow[0]}'s hinge axis cannot be found from this movement: it needs a flexion-only movement (hinge_cal) or "
                "a calibration from another recording")
    return msg


def window_residuals(gyr_thigh, gyr_shank, fs: float, win_s: float = 8.0, hop_s: float = 2.0, min_rate: float = HINGE_MIN_RATE,
                     refine_below: float = np.inf):
    """Sliding windows' hinge residuals (:func:`hinge_residual`): ``(starts, stops, residual)``,
    ``inf`` where a segment turns at less than ``min_rate`` RMS (rad/s). All windows are fitted in
    one batch, started from the two leading principal directions of each segment's rate; those
    below ``refine_below`` again from all three (the third rarely matters, and only near a hinge)."""
    n = len(gyr_thigh)
    w = min(int(round(win_s * fs)), n)
    h = max(int(round(hop_s * fs)), 1)
    starts = np.arange(0, n - w + 1, h)
    stops = starts + w
    moving = (_window_rms(gyr_thigh, w)[starts] >= min_rate) & (_window_rms(gyr_shank, w)[starts] >= min_rate)
    res = np.full(len(starts), np.inf)
    if moving.any():
        step = max(1, int(round(fs / RESIDUAL_FS)))
        lp_t, lp_s = _lowpassed(gyr_thigh, fs), _lowpassed(gyr_shank, fs)
        idx = starts[moving][:, None] + np.arange(0, w, step)[None, :]
        res[moving] = _residuals_lp(lp_t[idx], lp_s[idx], n_dirs=2)
        near = np.flatnonzero(res < refine_below)
        if len(near):
            idx = starts[near][:, None] + np.arange(0, w, step)[None, :]
            res[near] = np.minimum(res[near], _residuals_lp(lp_t[idx], lp_s[idx], n_dirs=3))
    return starts, stops, res


def detect_hinge(
    gyr_thigh: np.ndarray,
    gyr_shank: np.ndarray,
    fs: float,
    *,
    win_s: float = 8.0,
    hop_s: float = 2.0,
    min_rate: float = HINGE_MIN_RATE,
    max_residual: float = 0.03,
    min_s: float = 10.0,
    max_s: float = 30.0,
    usable_rate: float = STILL_GYR_MAX,
) -> HingeSearch:
    """The flexion-only movement of a recording, if it has one (see the module docstring).

    Windows of ``win_s`` (hop ``hop_s``) where both segments turn at ``min_rate`` RMS or more are
    scored by :func:`hinge_residual`; runs of windows at most ``max_residual`` form stretches, the
    longest at least ``min_s`` long wins (cut to ``max_s`` around its most hinge-like window,
    rest trimmed from its ends). Without one, ``window`` is ``None``: the recording moves, but not
    as a hinge (walking, landings, cutting), and the calibration must come from that movement.

    Raises :class:`NoMovementError` when no window has both segments turning at ``usable_rate``
    RMS, the still window's limit (:data:`kneejax.session.STILL_GYR_MAX`): a recording at rest,
    movement too small to calibrate from, or one segment that stays still throughout (its message
    names it).
    """
    w = min(int(round(win_s * fs)), len(gyr_thigh))
    problem = _no_movement(_window_rms(gyr_thigh, w), _window_rms(gyr_shank, w), win_s, usable_rate)
    if problem is not None:
        raise NoMovementError(problem)
    starts, stops, res = window_residuals(gyr_thigh, gyr_shank, fs, win_s, hop_s, min_rate, refine_below=2 * max_residual)
    if not np.isfinite(res).any():
        note = (f"no flexion-only movement: no {win_s:g} s stretch where both segments turn at {min_rate:g} rad/s RMS or more "
                "(the movement is slow, or one segment hardly moves)")
        return HingeSearch(None, None, None, (note,))
    cap = int(round(max_s * fs))
    best = None
    for a, b in _stretches(res <= max_residual):
        lo, hi = int(starts[a]), int(stops[b])
        if hi - lo > cap:
            k = a + int(np.argmin(res[a : b + 1]))
            mid = (starts[k] + stops[k]) // 2
            lo = int(np.clip(mid - cap // 2, lo, hi - cap))
            hi = lo + cap
        lo, hi = _trim_rest(gyr_thigh, gyr_shank, fs, lo, hi, min_rate)
        if hi - lo >= min_s * fs and (best is None or hi - lo > best[1] - best[0]):
            best = (lo, hi)
    if best is not None:
        lo, hi = best
        _, _, sc = hinge_scores(gyr_thigh[lo:hi], gyr_shank[lo:hi], fs, win_s=(hi - lo) / fs, min_rate=0.0)
        return HingeSearch(best, float(sc[0]), hinge_residual(gyr_thigh[lo:hi], gyr_shank[lo:hi], fs), ())
    k = int(np.argmin(res))
    note = (f"no flexion-only movement: the most hinge-like {win_s:g} s of movement ({starts[k] / fs:.1f}-{stops[k] / fs:.1f} s) "
            f"leave a hinge residual of {100 * res[k]:.0f}% of their rate (at most {100 * max_residual:.0f}% for {min_s:g} s or more "
            "counts as flexion-only)")
    return HingeSearch(None, None, float(res[k]), (note,))


# --------------------------------------------------------------------------- still
def still_stretches(d: Mapping[str, np.ndarray], fs: float, smooth_s: float = 0.25, gyr_max: float = STILL_GYR_MAX,
                    acc_std_max: float = STILL_ACC_STD_MAX, acc_tol: float = 0.15 * units.G, min_s: float = 1.5,
                    trim_s: float = 0.1) -> list[tuple[int, int]]:
    """``[(start, stop), ...]``: the stretches of at least ``min_s`` where both IMUs are at rest
    (``thigh_gyr`` / ``shank_gyr`` / ``*_acc`` of ``d``, SI; the moving mean over ``smooth_s`` of
    the gyro norm below ``gyr_max`` rad/s, of the specific force's norm within ``acc_tol`` of g
    with an SD below ``acc_std_max``), each trimmed by ``trim_s`` at both ends."""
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


def movement_mask(d: Mapping[str, np.ndarray], fs: float, min_rate: float = HINGE_MIN_RATE, smooth_s: float = 1.0) -> np.ndarray:
    """Samples where both segments turn (moving mean of the gyro norm over ``smooth_s``, rad/s)."""
    k = max(int(round(smooth_s * fs)), 1)
    mask = np.ones(len(d["thigh_gyr"]), bool)
    for seg in ("thigh", "shank"):
        mask &= _moving(np.linalg.norm(d[f"{seg}_gyr"], axis=1), k) >= min_rate
    return mask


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
    checked=None,
) -> tuple[tuple[int, int], tuple[float, float] | None, list[str]]:
    """The still period in the standing pose: ``((start, stop), pose angles in deg or None, notes)``.

    The upright pose is the mean gravity direction (sensor frames) during ``hinge`` (a hinge
    window) or, without one, during all the movement of the recording (both segments turning:
    walking, landings, cutting average to about upright); see the module docstring. Raises
    :class:`SessionError` naming ``still`` when no still stretch of ``min_s`` exists. ``checked``:
    what :func:`kneejax.session.check_signals` returned for ``d``, where the caller has it.
    """
    fs, arr = _arrays(d, source, checked)
    cands = still_stretches(arr, fs, smooth_s, gyr_max, acc_std_max, acc_tol, min_s, trim_s)
    notes: list[str] = []
    if not cands:
        raise SessionError(
            f"{source}: field 'still': no stretch of {min_s:g} s where both IMUs are at rest "
            f"(gyro below {gyr_max:g} rad/s, accelerometer steady near g); give the still window by hand"
        )
    if hinge is not None:
        ref_mask = np.zeros(len(arr["thigh_gyr"]), bool)
        ref_mask[slice(*hinge)] = True
        ref_what = "the hinge window"
    else:
        ref_mask = movement_mask(arr, fs)
        ref_what = "the movement"
    if len(cands) == 1 or not ref_mask.any():
        w = max(cands, key=lambda c: c[1] - c[0])
        if len(cands) > 1:
            notes.append("no movement to compare poses with: the longest still stretch was taken (it may not be the standing pose)")
        pose = None
        if ref_mask.any():
            pose = tuple(_angle_deg(_unit(arr[f"{seg}_acc"][w[0]:w[1]].mean(axis=0)),
                                    _unit(np.mean(_unit(arr[f"{seg}_acc"][ref_mask]), axis=0))) for seg in ("thigh", "shank"))
        return w, pose, notes
    ref = {seg: _unit(np.mean(_unit(arr[f"{seg}_acc"][ref_mask]), axis=0)) for seg in ("thigh", "shank")}  # rows normalised at once
    poses = []
    for a, b in cands:
        poses.append(tuple(_angle_deg(_unit(arr[f"{seg}_acc"][a:b].mean(axis=0)), ref[seg]) for seg in ("thigh", "shank")))
    worst = np.array([max(p) for p in poses])
    keep = [i for i in range(len(cands)) if worst[i] <= worst.min() + pose_tol]
    i = max(keep, key=lambda j: cands[j][1] - cands[j][0])
    rejected = len(cands) - len(keep)
    if rejected:
        notes.append(f"{rejected} other still stretch(es) rejected: segments not in the pose they average during {ref_what} (e.g. sitting)")
    if worst[i] > 35.0:
        notes.append(f"the still window's pose differs by {worst[i]:.0f} deg from {ref_what}'s mean: it may not be the standing pose")
    return cands[i], poses[i], notes


# --------------------------------------------------------------------------- filling a session
def _given(d: Mapping[str, Any], key: str, override, source: str, n: int, fs: float, min_s: float) -> tuple[int, int] | None:
    """The window ``key`` passed by hand (``override``) or in ``d``, checked as given; ``None`` if neither."""
    src = {key: override} if override is not None else d
    if src.get(key) is None:
        return None
    w = _window(src, key, source, n, fs, min_s)
    return int(w[0]), int(w[1])


_CANDIDATE_OPTIONS = ("smooth_s", "gyr_max", "acc_std_max", "acc_tol", "min_s", "trim_s")


def gyro_bias(arr: Mapping[str, np.ndarray], fs: float, still: tuple[int, int] | None = None, *, smooth_s: float = 0.25,
              gyr_max: float = STILL_GYR_MAX, acc_std_max: float = STILL_ACC_STD_MAX, acc_tol: float = 0.15 * units.G,
              min_s: float = 1.5, trim_s: float = 0.1) -> dict[str, np.ndarray]:
    """Each gyroscope's bias (rad/s, sensor frame): its mean rate while both IMUs rest (the ``still``
    window, else every still stretch :func:`detect_still` would consider); zero without rest.

    A consumer gyro's bias (0.5-2 deg/s) is a large share of a slowly turning thigh's rate and
    would count against the hinge constraint in :func:`hinge_residual`.
    """
    spans = [still] if still is not None else still_stretches(arr, fs, smooth_s, gyr_max, acc_std_max, acc_tol, min_s, trim_s)
    mask = np.zeros(len(arr["thigh_gyr"]), bool)
    for a, b in spans:
        mask[a:b] = True
    if not mask.any():
        return {seg: np.zeros(3) for seg in ("thigh", "shank")}
    return {seg: np.asarray(arr[f"{seg}_gyr"], np.float64)[mask].mean(axis=0) for seg in ("thigh", "shank")}


def fill_windows(
    d: Mapping[str, Any],
    still: tuple[int, int] | None = None,
    hinge_cal: tuple[int, int] | None = None,
    *,
    source: str = "<session>",
    hinge_options: Mapping[str, Any] | None = None,
    still_options: Mapping[str, Any] | None = None,
    input_notes=(),
    checked=None,
) -> tuple[dict[str, Any], WindowReport]:
    """A copy of session dictionary ``d`` with its calibration windows, and a report.

    Windows passed here (``[start, stop)`` samples) take precedence over those in ``d``; those
    still missing are detected: :func:`detect_hinge` first, whose window (or, without one, the
    recording's movement) then gives the standing pose that picks the still window among the
    still stretches (:func:`detect_still`).

    Every combination of given and missing windows either comes back filled or raises a
    :class:`SessionError` naming the window that could not be found. One case is neither: a
    recording that moves but has no flexion-only movement comes back *without* ``hinge_cal``, with
    ``d[CALIBRATION_MOVEMENT] == ORDINARY`` and ``report.hinge_source == "none"``: its hinge axes
    must come from the ordinary movement (or from another session); :func:`no_flexion_error` is
    the error to raise where that is not possible. ``input_notes``: the reader's remarks, passed
    on in the report. ``checked``: what :func:`kneejax.session.check_signals` returned for
    ``d``'s arrays, where the caller has just run it (the checks then run once).
    """
    fs, arr = _arrays(d, source, checked)
    out = {k: v for k, v in d.items() if k != "hinge_cal"}
    notes: list[str] = []
    n = len(arr["thigh_gyr"])
    h = _given(d, "hinge_cal", hinge_cal, source, n, fs, MIN_HINGE_S)
    s = _given(d, "still", still, source, n, fs, MIN_STILL_S)
    hinge_source, score, residual = "given", None, None
    if h is None:
        bias = gyro_bias(arr, fs, s, **{k: v for k, v in dict(still_options or {}).items() if k in _CANDIDATE_OPTIONS})
        try:
            found = detect_hinge(arr["thigh_gyr"] - bias["thigh"], arr["shank_gyr"] - bias["shank"], fs, **dict(hinge_options or {}))
        except NoMovementError as e:
            raise SessionError(f"{source}: field 'hinge_cal': {e}; give hinge_cal by hand if the recording has one") from None
        h, score, residual = found.window, found.score, found.residual
        hinge_source = "detected" if h is not None else "none"
        notes += found.notes
    still_source, pose = "given", None
    if s is None:
        s, pose, still_notes = detect_still(d, h, source=source, checked=(fs, arr), **dict(still_options or {}))
        if (s[1] - s[0]) < MIN_STILL_S * fs:  # pragma: no cover - min_s >= MIN_STILL_S by default
            raise SessionError(f"{source}: field 'still': the detected still period is too short")
        still_source = "detected"
        notes += still_notes
    out["still"] = np.array(s, dtype=np.int64)
    if h is not None:
        out["hinge_cal"] = np.array(h, dtype=np.int64)
    out[CALIBRATION_MOVEMENT] = np.array(FLEXION if h is not None else ORDINARY)
    return out, WindowReport(
        still=s,
        hinge_cal=h,
        still_source=still_source,
        hinge_source=hinge_source,
        fs=fs,
        still_pose_deg=pose,
        still_reference="hinge window" if h is not None else "movement",
        hinge_score=score,
        hinge_residual=residual,
        notes=tuple(notes),
        input_notes=tuple(str(n) for n in np.atleast_1d(np.asarray(input_notes, dtype=object)).tolist() if str(n)),
    )


def no_flexion_error(source: str, report: WindowReport | None = None) -> SessionError:
    """The error for a session without a flexion-only movement where the calibration needs one."""
    why = ""
    if report is not None and report.notes:
        why = " (" + "; ".join(n.removeprefix("no flexion-only movement: ") for n in report.notes if n.startswith("no flexion-only")) + ")"
    return SessionError(
        f"{source}: field 'hinge_cal': no flexion-only movement found in the recording{why}. The paper's calibration "
        "needs one: give it by hand (--hinge START:STOP in seconds; hinge_cal=(start, stop) samples in Python), or "
        "calibrate from another session that has one (--calibration SESSION)"
    )
