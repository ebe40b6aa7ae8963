"""Diagnostics a user can act on: a loose strap (an IMU oscillating on the body).

A strap that is loose, or an IMU on soft tissue, lets the sensor oscillate about one of its own
axes at 6-20 Hz while the segment moves (the qmt example's thigh IMUs: about 10 Hz, about their
long axes). Knee motion lives below about 4 Hz. The oscillation is not knee motion: it corrupts
the hinge criteria (Eqs. 10-13: Case 1b then rarely holds) and the hinge-axis fit.

:func:`strap_wobble` finds it in one IMU's gyroscope from the Welch cross-spectral matrix
``S(f)`` (3x3, (rad/s)^2/Hz) of the rates during movement:

* ``C_band = sum S(f) df`` over the wobble band (default 6-20 Hz) and ``C_move`` over the movement
  band (0.3-4 Hz) are the covariances of the band-passed rates;
* the oscillation axis is ``C_band``'s principal direction ``u`` (sensor frame), ``axis_share =
  lambda_1 / trace``: 1 for an oscillation about one axis, 1/3 for isotropic vibration;
* its frequency is the peak of ``u^T S(f) u`` in the band; ``prominence`` the peak over the
  band's median (a resonance stands out; broadband impacts and noise do not);
* its amplitude (deg) is that of a sinusoid with the band's RMS rate about ``u``:
  ``sqrt(2 lambda_1) / (2 pi f)``;
* ``band_ratio = trace C_band / trace C_move``.

A wobble is flagged when it is about one axis, stands out as a peak, is strong against the
movement, and is not tiny (:class:`WobbleLimits`). Only segments of the recording where the IMU
turns (RMS rate at least ``min_rate``) are analysed, so rest does not dilute the spectrum.
Pure NumPy; units rad/s, Hz, deg.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["StrapWobble", "WobbleLimits", "loose_straps", "strap_wobble", "wobble_lines"]


class WobbleLimits(NamedTuple):
    """When an oscillation counts as a loose strap (all must hold).

    Attributes:
        band: wobble band, Hz. movement_band: knee-motion band, Hz.
        min_axis_share: least share of the band's power about the principal axis.
        min_prominence: least peak-to-median ratio of the band's spectrum about that axis.
        min_band_ratio: least band power over movement-band power.
        min_amplitude_deg: least oscillation amplitude, deg.
        segment_s: Welch segment length, s. min_rate: least RMS rate (rad/s) of a segment used.
    """

    band: tuple[float, float] = (6.0, 20.0)
    movement_band: tuple[float, float] = (0.3, 4.0)
    min_axis_share: float = 0.7
    min_prominence: float = 3.0
    min_band_ratio: float = 0.25
    min_amplitude_deg: float = 0.5
    segment_s: float = 2.0
    min_rate: float = 0.2


class StrapWobble(NamedTuple):
    """One IMU's strongest oscillation in the wobble band (see the module docstring).

    Attributes:
        segment: ``"thigh"`` or ``"shank"`` (``""`` when called on a bare gyro).
        flagged: all of :class:`WobbleLimits` hold.
        frequency_hz: peak frequency, Hz.
        amplitude_deg: oscillation amplitude (peak, one side), deg.
        axis: (3,) unit oscillation axis, sensor frame (sign arbitrary).
        axis_share, prominence, band_ratio: as in the module docstring.
        rate_rms: RMS rate of the band about ``axis``, rad/s.
        moving_s: seconds of movement analysed (0: none, nothing flagged).
    """

    segment: str
    flagged: bool
    frequency_hz: float
    amplitude_deg: float
    axis: np.ndarray
    axis_share: float
    prominence: float
    band_ratio: float
    rate_rms: float
    moving_s: float

    def describe(self) -> str:
        """One line: where, how strong, and about which sensor axis."""
        if self.moving_s <= 0:
            return f"{self.segment}: no movement to analyse"
        k = int(np.argmax(np.abs(self.axis)))
        off = float(np.degrees(np.arccos(min(abs(float(self.axis[k])), 1.0))))
        return (f"{self.segment}: {self.frequency_hz:.1f} Hz, +-{self.amplitude_deg:.1f} deg about sensor "
                f"{'xyz'[k]} ({off:.0f} deg off it), {100 * self.axis_share:.0f}% of the band's power on that axis, "
                f"band/movement power {self.band_ratio:.2f}")


def _welch_cross(g: np.ndarray, fs: float, nseg: int, min_rate: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Welch cross-spectral matrix of ``g`` (N, 3) over the half-overlapping Hann segments whose RMS
    rate is at least ``min_rate``: ``(f, S (F, 3, 3) one-sided, (rad/s)^2/Hz, segments used)``."""
    win = np.hanning(nseg)
    scale = 1.0 / (fs * np.sum(win**2))
    starts = np.arange(0, len(g) - nseg + 1, max(nseg // 2, 1))
    f = np.fft.rfftfreq(nseg, 1.0 / fs)
    if len(starts) == 0:
        return f, np.zeros((len(f), 3, 3)), 0
    segs = np.stack([g[s : s + nseg] for s in starts])  # (K, nseg, 3)
    rms = np.sqrt(np.mean(np.sum(segs**2, axis=2), axis=1))
    segs = segs[rms >= min_rate]
    if len(segs) == 0:
        return f, np.zeros((len(f), 3, 3)), 0
    segs = segs - segs.mean(axis=1, keepdims=True)
    spec = np.fft.rfft(segs * win[None, :, None], axis=1)  # (K, F, 3)
    s = np.einsum("kfi,kfj->fij", spec, np.conj(spec)).real * scale / len(segs)
    s[1:-1] *= 2.0  # one-sided (the last bin is Nyquist for even nseg)
    return f, s, len(segs)


def strap_wobble(gyr: np.ndarray, fs: float, limits: WobbleLimits | None = None, segment: str = "") -> StrapWobble:
    """The strongest oscillation of one IMU in ``limits.band`` (gyro ``(N, 3)`` rad/s at ``fs`` Hz;
    ``limits`` default :class:`WobbleLimits`)."""
    limits = WobbleLimits() if limits is None else limits
    g = np.asarray(gyr, np.float64)
    nseg = min(int(round(limits.segment_s * fs)), len(g))
    f, s, used = _welch_cross(g, fs, nseg, limits.min_rate)
    df = f[1] - f[0] if len(f) > 1 else 1.0
    hi = min(limits.band[1], 0.45 * fs)
    band = (f >= limits.band[0]) & (f <= hi)
    move = (f >= limits.movement_band[0]) & (f <= limits.movement_band[1])
    moving_s = used * nseg / fs / 2.0 if used else 0.0  # half-overlapping segments
    if used == 0 or band.sum() < 3:
        return StrapWobble(segment, False, float("nan"), 0.0, np.array([1.0, 0.0, 0.0]), 0.0, 0.0, 0.0, 0.0, moving_s)
    c_band = s[band].sum(axis=0) * df
    c_move = s[move].sum(axis=0) * df
    ev, vec = np.linalg.eigh(c_band)
    u = vec[:, -1]
    share = float(ev[-1] / max(float(np.trace(c_band)), 1e-30))
    p_u = np.einsum("i,fij,j->f", u, s[band], u)
    k = int(np.argmax(p_u))
    f_peak = float(f[band][k])
    prominence = float(p_u[k] / max(float(np.median(p_u)), 1e-30))
    ratio = float(np.trace(c_band) / max(float(np.trace(c_move)), 1e-30))
    rate = float(np.sqrt(max(ev[-1], 0.0)))
    amp = float(np.degrees(np.sqrt(2.0) * rate / (2.0 * np.pi * f_peak)))
    flagged = (share >= limits.min_axis_share and prominence >= limits.min_prominence and ratio >= limits.min_band_ratio
               and amp >= limits.min_amplitude_deg)
    return StrapWobble(segment, bool(flagged), f_peak, amp, u, share, prominence, ratio, rate, moving_s)


def loose_straps(thigh_gyr: np.ndarray, shank_gyr: np.ndarray, fs: float, limits: WobbleLimits | None = None) -> tuple[StrapWobble, StrapWobble]:
    """:func:`strap_wobble` of both IMUs."""
    return (strap_wobble(thigh_gyr, fs, limits, "thigh"), strap_wobble(shank_gyr, fs, limits, "shank"))


def wobble_lines(wobbles) -> tuple[str, list[str]]:
    """For the summary: ``(line, warnings)``; a warning per flagged IMU, with what to do."""
    flagged = [w for w in wobbles if w.flagged]
    if not flagged:
        parts = [f"{w.segment} band/movement power {w.band_ratio:.2f}" for w in wobbles if w.moving_s > 0]
        return "no loose-strap oscillation" + (f" ({', '.join(parts)})" if parts else ""), []
    line = "; ".join(w.describe() for w in flagged)
    warns = [f"loose strap? the {w.segment} IMU oscillates at {w.frequency_hz:.1f} Hz by +-{w.amplitude_deg:.1f} deg about one "
             "sensor axis during movement: tighten its strap (or mount it on less soft tissue); the hinge updates and the "
             "hinge-axis fit suffer" for w in flagged]
    return line, warns
