"""Movement events from the shank IMU: gait strides, landing contacts, repetitions of other movements.

Post-processing of a recording (NumPy, on the host), not part of the jitted estimator. Every event
is a sample index of the recording (``int64`` arrays); times are ``index / fs``.

Gait: initial contact and toe-off from the shank's sagittal rate
----------------------------------------------------------------
The sagittal rate is the shank gyroscope about the knee's flexion axis (the calibration's shank
hinge axis ``Calibration.n_shank``, sensor frame; :func:`sagittal_rate`), signed so that the
shank's forward swing is positive. In each stride it shows one large positive peak, the shank
swinging forward in mid-swing, a local minimum shortly after it, when the heel strikes and the
shank stops, and a local minimum before it, when the knee flexes fast in pre-swing and the foot
leaves the ground. Following Aminian et al. (2002, "Spatio-temporal parameters of gait measured by
an ambulatory system using miniature gyroscopes", J Biomech 35:689-699) and Salarian et al. (2004,
"Gait assessment in Parkinson's disease: toward an ambulatory system for long-term monitoring",
IEEE TBME 51:1434-1443), as compared for shank sensors by Trojaniello et al. (2014, "Comparative
assessment of different methods for the estimation of gait temporal parameters using a single
inertial sensor", J NeuroEng Rehabil 11:152) (:func:`gait_events`):

1. mid-swing: the maximum of each interval where the (smoothed, ``swing_smooth_s``) rate stays
   above ``swing_threshold`` (rad/s; 50 deg/s, the candidate threshold of Salarian et al.) for at
   least ``min_swing_s``;
2. initial contact (IC): the first sample after each mid-swing, within ``ic_window_s``, where the
   lightly smoothed rate (``smooth_s``) is no longer positive: the end of the shank's forward
   rotation, which the heel's contact stops (``ic_feature="zero_crossing"``, the default); or, with
   ``ic_feature="minimum"``, the published rule: the first local minimum of that rate after
   mid-swing among the minima below ``below`` (0 rad/s: the shank turning backwards; a notch at the
   top of a swing peak, as the qmt recording's, is no contact). The minimum comes once the knee's
   loading-response flexion has turned the shank back, after the contact: on the gaittoolbox
   walking recording (docs/real_data.md) 50-130 ms after the heel marker's contact (Zeni et al.
   2008; median 65 ms), the zero crossing 10-100 ms (median 20-25 ms) after it; on :mod:`kneejax.sim_human`'s people, whose shank
   turns back at the heel strike as a real one does, 80-90 ms and 0-10 ms;
3. toe-off (TO): the last local minimum below ``below`` before each mid-swing, within ``to_window_s``;
4. a stride runs from one IC to the next IC of the same leg and holds one toe-off; it is kept only
   where its duration is plausible (``stride_s``): between two bouts of walking the IC-to-IC time
   holds a stand, which is no stride.

A stand, or any movement without swing peaks above the threshold, has no strides: nothing is
interpolated or invented.

Why not ``gaitmap``: its event detections (Rampp et al. 2015; Herzer's) look for the foot's
features (the sole's rolling and its mid-stance rest, foot-frame axes) and, in the maintainers'
words, "all algorithms are only validated for sensors at the foot" (mad-lab-fau/gaitmap
discussion #56); kneejax's IMUs are on the thigh and shank.

Landings: contacts from the impacts
-----------------------------------
A landing's contact makes the shank's acceleration norm rise to a sharp peak of several g.
:func:`landing_contacts` takes the impacts (local maxima of ``|a|`` above ``impact_g`` g, one per
``separation_s``: the largest, so that the rebounds and a step-off's jolt do not count as
landings) and the contact as the impact's onset: the first sample of the rise that reaches the
peak after ``|a|`` was last below ``onset_g`` g, the acceleration-norm features of IMU contact
detection (the norm's maximum and the minimum before it, as reviewed by Falbriard et al. 2018,
Front Physiol 9:610, doi:10.3389/fphys.2018.00610). A running or cutting foot lands from a swing
whose deceleration already holds the shank above ``onset_g``: there the onset is where the
impact's own steep rise (faster than ``onset_jerk`` g/s, a swing's norm changes ten times more
slowly) begins, the later of the two.

Repetitions of other movements (squats, sit-to-stand): from the flexion angle
-------------------------------------------------------------------------------
:func:`repetitions`: each interval where FE (deg) rises more than ``min_range_deg`` above the
recording's low level and comes back down is one repetition; its start, its flexion peak and its
end are the events.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from jaxtyping import ArrayLike, Float, Int, Real

from . import units

__all__ = [
    "GaitEvents",
    "GaitParams",
    "IC_FEATURES",
    "LandingParams",
    "Repetitions",
    "gait_events",
    "landing_contacts",
    "local_minima",
    "repetitions",
    "sagittal_rate",
    "smooth",
]


#: the features :func:`gait_events` can take as the initial contact (``GaitParams.ic_feature``)
IC_FEATURES = ("minimum", "zero_crossing")


class GaitParams(NamedTuple):
    """Settings of :func:`gait_events` (times s, rates rad/s)."""

    #: a mid-swing peak must exceed this (rad/s): 50 deg/s, as Salarian et al. (2004)
    swing_threshold: float = float(np.radians(50.0))
    #: and the rate must stay above it this long (s): shorter excursions are tremor or impacts
    min_swing_s: float = 0.1
    #: Gaussian smoothing (standard deviation, s) of the rate for the mid-swing intervals
    swing_smooth_s: float = 0.03
    #: and for the IC / TO minima: enough to remove the impacts' ringing (10-20 Hz), little shift
    smooth_s: float = 0.01
    #: the IC and TO minima lie below this rate (rad/s)
    below: float = 0.0
    #: IC: the first IC feature (``ic_feature``) at most this long after mid-swing (s)
    ic_window_s: float = 0.4
    #: which feature after mid-swing is the IC: ``"minimum"`` or ``"zero_crossing"`` (module docstring)
    ic_feature: str = "zero_crossing"
    #: TO: the last local minimum at most this long before mid-swing (s)
    to_window_s: float = 0.7
    #: plausible stride times (s): running strides 0.6-0.8 s, very slow walking up to about 2 s
    stride_s: tuple[float, float] = (0.4, 2.2)


class GaitEvents(NamedTuple):
    """Gait events of one shank, sample indices (``int64``), each array in time order.

    ``mid_swing`` (M,), ``initial_contact`` (I,) and ``toe_off`` (T,): every event found (an IC or
    TO whose mid-swing has none within its window is left out); ``strides`` (S, 3): the strides,
    ``[IC, TO, next IC]`` per row (a stride is ``[IC, next IC)``, its stance ``[IC, TO)``).
    """

    mid_swing: Int[np.ndarray, " M"]
    initial_contact: Int[np.ndarray, " I"]
    toe_off: Int[np.ndarray, " T"]
    strides: Int[np.ndarray, "S 3"]


class LandingParams(NamedTuple):
    """Settings of :func:`landing_contacts` (accelerations in g, times s)."""

    #: an impact's peak acceleration norm must exceed this (g): walking reaches 2-3 g at the shank
    impact_g: float = 4.0
    #: the contact is where the norm rises through this (g) towards the peak
    onset_g: float = 1.5
    #: one landing per this interval (s): the largest impact in it
    separation_s: float = 1.0
    #: the impact's steep rise: the norm grows faster than this (g/s) from the onset to the peak
    onset_jerk: float = 150.0
    #: the onset at most this long before its peak (s)
    rise_s: float = 0.1


class Repetitions(NamedTuple):
    """Repetitions of a movement, sample indices (``int64``), (R,) each, in time order: where the
    flexion leaves its low level (``start``), its peak (``peak``) and where it is back (``stop``)."""

    start: Int[np.ndarray, " R"]
    peak: Int[np.ndarray, " R"]
    stop: Int[np.ndarray, " R"]


# --------------------------------------------------------------------------- signals
def sagittal_rate(shank_gyr: Float[np.ndarray, "N 3"], n_shank: Float[np.ndarray, " 3"]) -> Float[np.ndarray, " N"]:
    """The shank's sagittal angular rate (rad/s), positive as the shank swings forward.

    Args:
        shank_gyr: (N, 3) shank gyroscope, rad/s, sensor frame.
        n_shank: (3,) the shank hinge axis in the sensor frame (``Calibration.n_shank``: kneejax's
            ``X``, to the body's left on either leg, its sign such that flexion is positive).

    A positive rotation about ``X`` (left) turns the shank's distal end backwards, the sense of knee
    flexion; the forward swing is the negative sense, hence the sign.
    """
    n = np.asarray(n_shank, np.float64)
    return -(np.asarray(shank_gyr, np.float64) @ (n / np.linalg.norm(n)))


def smooth(x: Float[np.ndarray, " N"], sigma: float) -> Float[np.ndarray, " N"]:
    """Gaussian smoothing of a 1-D signal (standard deviation ``sigma`` samples, zero phase, edges held)."""
    x = np.asarray(x, np.float64)
    if sigma <= 0 or len(x) == 0:
        return x
    r = int(4.0 * sigma + 0.5)
    w = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    return np.convolve(np.pad(x, r, mode="edge"), w / w.sum(), mode="valid")


def local_minima(x: Real[ArrayLike, " N"]) -> Int[np.ndarray, " K"]:
    """Indices of the strict local minima of ``x`` (a flat bottom counts once, at its first sample)."""
    x = np.asarray(x)
    d = np.sign(np.diff(x))
    # carry the last non-zero slope across flat runs, so a flat bottom is one minimum
    nz = np.flatnonzero(d)
    if len(nz) < 2:
        return np.zeros(0, np.int64)
    s = d[nz]
    turn = np.flatnonzero((s[:-1] < 0) & (s[1:] > 0))
    return (nz[turn] + 1).astype(np.int64)


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``[start, stop)`` of the runs of ``True`` in a boolean array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _argmax_runs(x: np.ndarray, starts: np.ndarray, stops: np.ndarray) -> np.ndarray:
    """Per non-empty ``[start, stop)`` of ``x``, the index of its maximum (the first, on ties)."""
    lengths = stops - starts
    if len(lengths) == 0:
        return np.zeros(0, np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    idx = np.repeat(starts - offsets, lengths) + np.arange(lengths.sum())  # the runs' samples, run after run
    run = np.repeat(np.arange(len(lengths)), lengths)
    hits = np.flatnonzero(x[idx] == np.repeat(np.maximum.reduceat(x[idx], offsets), lengths))
    _, first = np.unique(run[hits], return_index=True)
    return idx[hits[first]].astype(np.int64)


# --------------------------------------------------------------------------- gait
def gait_events(rate: Float[np.ndarray, " N"], fs: float, params: GaitParams | None = None) -> GaitEvents:
    """Mid-swing, initial contact, toe-off and strides from the shank's sagittal rate (module docstring).

    Args:
        rate: (N,) the shank's sagittal rate, rad/s, forward swing positive (:func:`sagittal_rate`).
        fs: sample rate, Hz.
        params: :class:`GaitParams` (``None``: the defaults).
    """
    rate = np.asarray(rate, np.float64)
    if rate.ndim != 1:
        raise ValueError(f"gait_events: rate must be one-dimensional (N,), got shape {rate.shape}")
    if not np.all(np.isfinite(rate)):
        raise ValueError("gait_events: rate has non-finite samples")
    p = GaitParams() if params is None else params
    if p.ic_feature not in IC_FEATURES:
        raise ValueError(f"gait_events: ic_feature must be one of {IC_FEATURES}, got {p.ic_feature!r}")
    swing = smooth(rate, p.swing_smooth_s * fs)
    starts, stops = _runs(swing > p.swing_threshold)
    keep = (stops - starts) >= max(p.min_swing_s * fs, 1)
    mid = _argmax_runs(swing, starts[keep], stops[keep])
    light = smooth(rate, p.smooth_s * fs)
    minima = local_minima(light)
    minima = minima[light[minima] < p.below]
    ic_marks = minima if p.ic_feature == "minimum" else np.flatnonzero((light[1:] <= 0) & (light[:-1] > 0)) + 1
    ic = _first_after(ic_marks, mid, round(p.ic_window_s * fs))
    to = _last_before(minima, mid, round(p.to_window_s * fs))
    # stride k: the IC after swing k to the IC after swing k+1, with the TO before swing k+1
    a, t, b = ic[:-1], to[1:], ic[1:]
    dur = (b - a) / fs
    ok = (a >= 0) & (t >= 0) & (b >= 0) & (a < t) & (dur >= p.stride_s[0]) & (dur <= p.stride_s[1])
    strides = np.stack([a[ok], t[ok], b[ok]], -1).astype(np.int64).reshape(-1, 3)
    return GaitEvents(mid_swing=mid.astype(np.int64), initial_contact=ic[ic >= 0], toe_off=to[to >= 0], strides=strides)


def _first_after(events: np.ndarray, marks: np.ndarray, window: int) -> np.ndarray:
    """Per mark, the first event strictly after it within ``window`` samples, else -1."""
    j = np.searchsorted(events, marks, side="right")
    found = np.where(j < len(events), events[np.minimum(j, len(events) - 1)] if len(events) else -1, -1)
    return np.where((found >= 0) & (found - marks <= window), found, -1).astype(np.int64)


def _last_before(events: np.ndarray, marks: np.ndarray, window: int) -> np.ndarray:
    """Per mark, the last event strictly before it within ``window`` samples, else -1."""
    j = np.searchsorted(events, marks, side="left") - 1
    found = np.where(j >= 0, events[np.maximum(j, 0)] if len(events) else -1, -1)
    return np.where((found >= 0) & (marks - found <= window), found, -1).astype(np.int64)


# --------------------------------------------------------------------------- landings
def landing_contacts(shank_acc: Float[np.ndarray, "N 3"], fs: float, params: LandingParams | None = None) -> Int[np.ndarray, " L"]:
    """Landing contacts (sample indices, in time order) from the shank's acceleration impacts.

    Args:
        shank_acc: (N, 3) shank accelerometer, m/s^2 (specific force, any frame: its norm is used).
        fs: sample rate, Hz.
        params: :class:`LandingParams` (``None``: the defaults).

    Returns:
        (L,) ``int64``: per impact, its onset (module docstring); empty where nothing exceeds
        ``impact_g``.
    """
    acc = np.asarray(shank_acc, np.float64)
    if acc.ndim != 2 or acc.shape[1] != 3:
        raise ValueError(f"landing_contacts: shank_acc must be (N, 3), got shape {acc.shape}")
    if not np.all(np.isfinite(acc)):
        raise ValueError("landing_contacts: shank_acc has non-finite samples")
    p = LandingParams() if params is None else params
    a = np.linalg.norm(acc, axis=1) / units.G
    peaks = np.flatnonzero((a[1:-1] > p.impact_g) & (a[1:-1] >= a[:-2]) & (a[1:-1] > a[2:])) + 1
    peaks = _largest_apart(peaks, a[peaks], round(p.separation_s * fs))
    below = np.flatnonzero(a < p.onset_g)
    j = np.searchsorted(below, peaks) - 1
    onset = np.where(j >= 0, below[np.maximum(j, 0)] + 1 if len(below) else 0, 0)
    steep = np.diff(a) * fs >= p.onset_jerk  # steep[i]: the norm steps up steeply into sample i + 1
    rises = np.flatnonzero(steep & ~np.concatenate([[False], steep[:-1]])) + 1  # the first sample of each steep rise
    onset = np.maximum(onset, _last_before(rises, peaks + 1, len(a)))  # the last rise up to the peak; -1: none
    ok = (peaks - onset) <= round(p.rise_s * fs)
    return onset[ok].astype(np.int64)


def _largest_apart(idx: np.ndarray, height: np.ndarray, gap: int) -> np.ndarray:
    """The peaks that are the largest within ``gap`` samples of themselves (ties: the earlier)."""
    if len(idx) == 0:
        return idx.astype(np.int64)
    lo = np.searchsorted(idx, idx - gap, side="left")
    hi = np.searchsorted(idx, idx + gap, side="right")
    # a loop over the peaks above the impact level: a few per landing
    keep = np.array([height[i] >= height[a:b].max() and not np.any(height[a:i] == height[i]) for i, (a, b) in enumerate(zip(lo, hi, strict=True))])
    return idx[keep].astype(np.int64)


# --------------------------------------------------------------------------- repetitions
def repetitions(fe_deg: Float[ArrayLike, " N"], fs: float, min_range_deg: float = 30.0, min_s: float = 0.5) -> Repetitions:
    """Repetitions of a flexion movement (squats, sit-to-stand, landings) from the FE angle.

    Args:
        fe_deg: (N,) knee flexion, deg.
        fs: sample rate, Hz.
        min_range_deg: a repetition flexes at least this far above the recording's low level
            (its 5th percentile), deg.
        min_s: and lasts at least this long (s).

    Returns:
        :class:`Repetitions`: each interval where FE is more than half of ``min_range_deg`` above
        the low level and reaches ``min_range_deg`` above it; ``start``/``stop`` its edges, ``peak``
        its maximum.
    """
    fe = np.asarray(fe_deg, np.float64)
    if fe.ndim != 1:
        raise ValueError(f"repetitions: fe_deg must be one-dimensional (N,), got shape {fe.shape}")
    if not np.all(np.isfinite(fe)):
        raise ValueError("repetitions: fe_deg has non-finite samples")
    if len(fe) == 0:
        return Repetitions(*(np.zeros(0, np.int64),) * 3)
    base = np.percentile(fe, 5)
    starts, stops = _runs(fe > base + 0.5 * min_range_deg)
    peak = _argmax_runs(fe, starts, stops)
    ok = (stops - starts >= min_s * fs) & (fe[peak] >= base + min_range_deg)
    return Repetitions(starts[ok].astype(np.int64), peak[ok], stops[ok].astype(np.int64))
