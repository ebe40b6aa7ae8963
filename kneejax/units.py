"""Units at the boundary, in one place: conversions, and the checks that input is in kneejax's units.

Inside kneejax everything is SI: rad, rad/s, m/s^2, seconds, Hz. Degrees appear only in what users
read (CSV files, tables, plots, ``truth_deg``, the angles of a result). Every conversion between the
two goes through this module, and so does every guess that input came in other units (a gyroscope
in deg/s, an accelerometer in g): :func:`gyr_unit_problem` and :func:`acc_unit_problem`, used by
the session contract (:func:`kneejax.session.check_signals`) and by the orientation filter's input
check (:func:`kneejax.orientation.validate_imu`) alike.
"""

from __future__ import annotations

import math

import numpy as np

#: standard gravity in m/s^2; Eq. 10's ``g``
G = 9.81
DEG = math.pi / 180.0

#: without quaternions to compare with: a gyroscope whose :data:`RATE_PERCENTILE` th percentile of
#: ``|w|`` exceeds this (rad/s) reads deg/s. 2000 deg/s, the usual MEMS range, is 34.9 rad/s, so a
#: rad/s gyroscope saturates below it; sound recordings peak far lower (the simulator's sessions at
#: 9 rad/s, BROAD's fastest trial at 21, qmt's walking at 22 at the 99.9th percentile), while deg/s
#: readings of a calibration movement exceed it many times (at least 62 on the same recordings).
MAX_PLAUSIBLE_RATE = 35.0
#: percentile of the per-sample ``|w|`` compared with :data:`MAX_PLAUSIBLE_RATE`: high enough to
#: catch a deg/s recording that moves only 1% of the time, low enough to ignore a few spikes
RATE_PERCENTILE = 99.9
#: with quaternions: the gyroscope's turn over a sample divided by the orientation's (median over the
#: samples that turn faster than :data:`MOVING_RATE`) is about 1 in rad/s and about 57 in deg/s;
#: above this the gyroscope is taken for deg/s
MAX_GYRO_TO_QUAT_RATIO = 8.0
#: a ratio in this range confirms rad/s whatever the rates (fast movement); outside it the
#: quaternions do not follow the gyroscope closely enough to tell, and the percentile decides
RAD_S_RATIO = (0.5, 2.0)
#: orientation rate (rad/s) above which a sample counts for the gyroscope-to-quaternion ratio
MOVING_RATE = 0.5
#: plausible median ``|a|`` (m/s^2) of an accelerometer over a recording: the specific force stays
#: near g most of the time (sound recordings: 9.66-10.14). A median in the same range in units of g
#: (0.3-2.94) is taken for g; any other is implausible.
ACC_MEDIAN_RANGE = (0.3 * G, 3.0 * G)


def deg2rad(x):
    """Degrees to radians (works on floats, NumPy and JAX arrays)."""
    return x * DEG


def rad2deg(x):
    """Radians to degrees (works on floats, NumPy and JAX arrays)."""
    return x / DEG


# --------------------------------------------------------------------------- unit heuristics
def quat_step_angles(quat) -> np.ndarray:
    """Rotation angle (rad) between consecutive unit quaternions, ``2 acos |q_k . q_{k+1}|`` (either sign), (N-1,)."""
    q = np.asarray(quat, np.float64)
    q = q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), np.finfo(np.float64).tiny)
    return 2.0 * np.arccos(np.clip(np.abs(np.sum(q[1:] * q[:-1], axis=1)), 0.0, 1.0))


def gyro_to_quat_ratio(gyr, quat, fs: float) -> float | None:
    """Median ratio of the gyroscope's turn over a sample (``|w| / fs``) to the orientation's
    (:func:`quat_step_angles`) where the orientation turns faster than :data:`MOVING_RATE`: about 1
    when the gyroscope reads rad/s, 57 in deg/s. ``None`` without quaternions or with fewer than 20
    such samples. ``gyr``: (N, 3), ``quat``: (N, 4) scalar-first, ``fs`` in Hz."""
    if quat is None:
        return None
    step = quat_step_angles(quat)
    moving = step * fs > MOVING_RATE
    if np.count_nonzero(moving) < 20:
        return None
    turn = np.linalg.norm(np.asarray(gyr, np.float64)[1:], axis=1) / fs
    return float(np.median(turn[moving] / step[moving]))


def gyr_unit_problem(gyr, quat=None, fs: float | None = None, quat_name: str = "its orientation quaternions") -> str | None:
    """Why the gyroscope ``gyr`` (``(..., N, 3)``) does not look like rad/s, or ``None`` when it does.

    With the same IMU's orientation ``quat`` ((N, 4), scalar-first) and ``fs`` (Hz): the
    gyroscope-to-orientation turn ratio (:func:`gyro_to_quat_ratio`) above
    :data:`MAX_GYRO_TO_QUAT_RATIO` is deg/s, one in :data:`RAD_S_RATIO` confirms rad/s. Otherwise
    (no quaternions, or quaternions that do not follow the gyroscope closely enough) the
    :data:`RATE_PERCENTILE` th percentile of ``|w|`` of each IMU above :data:`MAX_PLAUSIBLE_RATE`
    is deg/s. A deg/s recording that never turns faster than 35 deg/s passes: slow is plausible in
    both units. ``quat_name`` names the quaternions in the message.
    """
    g = np.asarray(gyr, np.float64)
    if quat is not None and fs is not None:
        ratio = gyro_to_quat_ratio(g, quat, fs)
        if ratio is not None and ratio > MAX_GYRO_TO_QUAT_RATIO:
            return f"turns {ratio:.0f} times as fast as {quat_name}: deg/s? kneejax expects rad/s"
        if ratio is not None and RAD_S_RATIO[0] <= ratio <= RAD_S_RATIO[1]:
            return None
    rates = np.linalg.norm(g.reshape((-1,) + g.shape[-2:]), axis=-1)  # (IMUs, N)
    p = np.percentile(rates, RATE_PERCENTILE, axis=-1)
    worst = int(np.argmax(p))
    if p[worst] > MAX_PLAUSIBLE_RATE:
        which = f" (IMU {worst} of the batch)" if len(p) > 1 else ""
        return (f"angular rates up to {p[worst]:.0f}{which} ({RATE_PERCENTILE:g}th percentile of |w|) look like deg/s; "
                "kneejax expects rad/s (see kneejax.units)")
    return None


def acc_unit_problem(acc) -> str | None:
    """Why the accelerometer ``acc`` (``(..., N, 3)``) does not look like m/s^2, or ``None`` when it does.

    The median ``|a|`` of each IMU over its non-zero samples (all-zero rows are missing samples)
    must lie in :data:`ACC_MEDIAN_RANGE`; the same range in units of g means g, anything else is
    implausible. An accelerometer without a non-zero sample is a problem too.
    """
    a = np.asarray(acc, np.float64)
    norms = np.linalg.norm(a.reshape((-1,) + a.shape[-2:]), axis=-1)  # (IMUs, N)
    lo, hi = ACC_MEDIAN_RANGE
    for k, n in enumerate(norms):
        which = f" (IMU {k} of the batch)" if len(norms) > 1 else ""
        n = n[n > 0]
        if n.size == 0:
            return f"all zero{which}"
        med = float(np.median(n))
        if lo <= med <= hi:
            continue
        if lo / G <= med < lo:
            return f"median magnitude {med:.3g}{which} looks like units of g; kneejax expects m/s^2 (see kneejax.units)"
        return f"median magnitude {med:.3g}{which} is not plausible for m/s^2 (expected about {G} at rest)"
    return None
