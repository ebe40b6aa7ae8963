"""Real walking with an optical truth: kneejax on the gaittoolbox recording's four thigh-shank pairs.

    PYTHONPATH=. .venv/bin/python benchmarks/real_walking.py [--data DIR] [--pairs 4]
        [--variants default fit crosstalk none] [--no-qmt] [--no-floor] [--json OUT]

The recording: ``../shared/data/gaittoolbox`` (the Gait Reconstruction Toolbox's sample trial
``S02-Trial-Walk-1``, Sy et al. 2019, GPL-3.0; ``../shared/data/README.md``): one person, six Xsens
MTx at 100 Hz (vendor 9D quaternions), a stand of about 11 s, then walking (two lengths of the
lab with a turn), then a stand; Vicon truth.

**Truth.** The toolbox's segment frames (its ``mocapdb.ViconBody.loadViconMat``): for thigh and
shank, ``z`` from the distal to the proximal joint centre, ``x = lateral x z`` with ``lateral`` a
vector to the subject's left (left leg: knee/ankle marker minus joint centre; right leg: joint
centre minus marker), ``y = z x x``. So on both legs ``x`` is anterior, ``y`` left (the flexion
axis) and ``z`` proximal. kneejax's anatomical frames (docs/CONVENTIONS.md) have ``X`` to the
body's left (the hinge), ``Y`` posterior, ``Z`` superior: ``(X, Y, Z) = (y, -x, z)`` of the lab's,
a turn of -90 deg about ``z`` (:data:`LAB_TO_KNEEJAX`). The truth's knee rotation is then
``K = M R_thigh^T R_shank M^T`` (``R``: lab segment -> lab world), decomposed as kneejax's
``Rx(FE) Rz(IE) Ry(AA)``: right-knee angles on both legs, as kneejax computes them; with the
knee's signs (``kneejax.angles.knee_signs``, ``--knee left``) on both sides of every comparison.
The walking window's truth is the toolbox's CSV (``vicon/*.csv``, segment quaternions ``qLTH``,
``qLSK``, ``qRTH``, ``qRSK``); the raw ``rawvicon/*.mat`` (joint centres ``LHJC``, ``LKJC``,
``LAJC``, markers ``LKNE``, ``LANK``, ...) gives the same frames for the whole trial, stand
included (checked: the same knee angles on the window, and segment frames that differ from the
CSV's by one constant world rotation). The Vicon skeleton's own segments in the .mat (``L_Femur``,
``L_Tibia``, ...) decode as helical vectors (deg) and positions (mm), but its knee is a hinge
(:func:`skeleton_knee`): no IE / AA truth there.

**kneejax** as a user runs it on each pair (``kneejax estimate --thigh T.txt --shank S.txt``):
:func:`kneejax.readers.read_recording` / :func:`~kneejax.readers.load_recording_dict` (windows
detected: a stand, no flexion-only movement), :func:`kneejax.calibrate` (from the movement),
:func:`kneejax.estimate` with :func:`kneejax.default_correction`. Variants (:data:`VARIANTS`):
``default``; ``fit`` (``--movement-axes fit``); ``swing`` (``--movement-axes swing``); ``crosstalk`` (``--crosstalk``:
:func:`kneejax.crosstalk.minimise_crosstalk`); ``none`` (``--correction none``: Eq. 5).
``qmt`` (Olsson's hinge fit + ``headingCorrection``, benchmarks/qmt_side_by_side.py) where qmt
is installed.

**Reported** per pair and variant, over the walking window with truth (the CSV's 9.55 s):
the lag of the estimated FE behind the truth's (cross-correlation peak, samples; ~0 when the
sensors and Vicon are in sync; per pair also each gyroscope's ``|w|`` behind the lab segment's
rate magnitude, which needs no frames at all), and per angle the RMS difference, the RMS with each angle's mean
removed, Pearson r and the regression slope of the estimate on the truth; the RMS against the
truth referenced to the stand (the raw truth's mean over the stand subtracted: kneejax's zero is
the stand, the lab's is not). **The floor**: constant rotations of each IMU to its lab segment
frame (and one constant heading between the two IMUs' worlds) fitted by least squares on the
knee rotation on one half of the window, scored on the other half (both ways, pooled): what
any constant frames can reach with these orientations and no correction. **Axes**: the angle
between kneejax's hinge axes (``Calibration.n_thigh`` / ``n_shank``) and the lab's flexion axis
in those best frames (fitted on the whole window), per segment, and where it points
(:func:`axis_direction_deg`: its turn about kneejax's superior axis and its elevation, right-knee
sense), from the walk's fit and at the stand. **Uncertainty**: the IE / AA
1 sigma kneejax reports (:func:`kneejax.uncertainty.uncertainty_of` over the walking window) and
its ratio to the RMS, raw and demeaned (the criterion of docs/human.md: between 0.5 and 2).
**Beyond FE** (:func:`kneejax.metrics.beyond_fe_share`): the share of IE's and AA's SD that no
cubic in the truth's FE explains, for the truth, the estimate and the error (``benchmarks/human.py``
prints the same for the simulated people).
**The stand against the walk** (:func:`stand_against_walk`, with the raw ``.mat``): how far each
lab segment frame is turned against its IMU at the stand and after the walk, compared with the
walk's constant relation; the vendor heading against its own gyroscope over the walk; the IE level
those turns predict for a stand-referenced estimate beside the measured one, and the IE RMS with
that level removed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import warnings

import jax.numpy as jnp
import numpy as np
from scipy.io import loadmat
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

import kneejax
from kneejax import readers
from kneejax.angles import knee_signs
from kneejax.api import hinge_test
from kneejax.corrections import name_of
from kneejax.frames import axis_direction
from kneejax.metrics import angle_error, beyond_fe_share
from kneejax.movement_calibration import calibrate_movement, hinge_sway
from kneejax.readers.xsens import read_xsens_file
from kneejax.uncertainty import judged, uncertainty_of

DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "shared", "data", "gaittoolbox")
TRIAL = "S02-Trial-Walk-1"
#: (name, knee, thigh sensor, shank sensor): the four pairs (../shared/data/README.md); the shank
#: sensors are the toolbox's ``LowLeg2`` and ``L_LowLeg`` / ``R_LowLeg``
PAIRS = (
    ("left, shank 00B40BA5", "left", "00B40C45", "00B40BA5"),
    ("left, shank 00B40C44", "left", "00B40C45", "00B40C44"),
    ("right, shank 00B40C35", "right", "00B40C3C", "00B40C35"),
    ("right, shank 00B40C47", "right", "00B40C3C", "00B40C47"),
)
#: the IMU exports' data row (from 0) of the Vicon CSV's first row (../shared/data/README.md)
VICON_ROW0 = 1119
#: rows: kneejax's anatomical axes (X left, Y posterior, Z superior) in the lab's segment
#: coordinates (x anterior, y left, z proximal); ``v_kneejax = LAB_TO_KNEEJAX @ v_lab``
LAB_TO_KNEEJAX = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
#: the toolbox's segment definition from the raw .mat: (proximal centre, distal centre, marker)
RAW_SEGMENTS = {"thigh": ("HJC", "KJC", "KNE"), "shank": ("KJC", "AJC", "ANK")}
#: the Vicon CSV's segment quaternion columns per knee (thigh, shank)
CSV_SEGMENTS = {"left": ("qLTH", "qLSK"), "right": ("qRTH", "qRSK")}
#: variant -> (movement axes, correction: None for kneejax.default_correction, crosstalk)
VARIANTS = {
    "default": ("auto", None, False),
    "fit": ("fit", None, False),
    "swing": ("swing", None, False),
    "crosstalk": ("auto", None, True),
    "none": ("auto", "none", False),
}
ANGLES = ("fe", "ie", "aa")
#: the cross-correlation lags searched (samples, either way)
MAX_LAG = 50


# --------------------------------------------------------------------------- rotations
def quat_matrix(q: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` rotation matrices of ``(N, 4)`` quaternions (w, x, y, z; q maps the rotated
    frame's coordinates into the reference frame's, as kneejax's sensor -> world)."""
    return Rotation.from_quat(np.asarray(q, np.float64), scalar_first=True).as_matrix()


def rot_z(angle: float) -> np.ndarray:
    """``(3, 3)`` rotation by ``angle`` (rad) about ``z`` (a heading, in a z-up world)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def nearest_rotation(m: np.ndarray) -> np.ndarray:
    """The rotation closest (Frobenius) to a ``(3, 3)`` matrix: the orthogonal Procrustes solution."""
    u, _, vt = np.linalg.svd(m)
    return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt


def log_rotation(e: np.ndarray) -> np.ndarray:
    """Rotation vectors (rad, ``(N, 3)``) of ``(N, 3, 3)`` rotation matrices; exact below about
    170 deg (the residuals of the floor are tens of degrees at most)."""
    cos = np.clip((np.trace(e, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    skew = np.stack([e[:, 2, 1] - e[:, 1, 2], e[:, 0, 2] - e[:, 2, 0], e[:, 1, 0] - e[:, 0, 1]], axis=1)
    small = angle < 1e-6
    scale = np.where(small, 0.5, angle / (2.0 * np.sin(np.where(small, 1.0, angle))))
    return skew * scale[:, None]


def decompose_xzy(k: np.ndarray) -> np.ndarray:
    """FE, IE, AA (deg, ``(N, 3)``) of ``(N, 3, 3)`` shank-to-thigh rotations, ``K = Rx(FE) Rz(IE)
    Ry(AA)``: kneejax.angles.decompose_xzy in float64 NumPy."""
    fe = np.arctan2(k[:, 2, 1], k[:, 1, 1])
    ie = np.arctan2(-k[:, 0, 1], np.hypot(k[:, 1, 1], k[:, 2, 1]))
    aa = np.arctan2(k[:, 0, 2], k[:, 0, 0])
    return np.degrees(np.stack([fe, ie, aa], axis=1))


# --------------------------------------------------------------------------- truth
def read_vicon_csv(path: str) -> tuple[dict[str, str], dict[str, np.ndarray]]:
    """The toolbox's Vicon CSV: ``(header, columns)``.

    ``header``: the ``// key=value`` lines (``fs``, ``idx`` = MATLAB's 1-based first,last frame of
    the trial, ...). ``columns``: each ``NAME_1..NAME_k`` group as one ``(N, k)`` float64 array:
    positions (``LFEP``, ..., m, lab world) and segment quaternions (``qLTH``, ..., w,x,y,z,
    segment -> lab world).
    """
    header, rows = {}, []
    with open(path) as f:
        for line in f:
            if line.startswith("//"):
                for item in line[2:].split():
                    key, _, value = item.partition("=")
                    header[key] = value
            elif line.strip():
                rows.append(line.strip().split(","))
    names, data = rows[0], np.array(rows[1:], np.float64)
    columns: dict[str, list[int]] = {}
    for j, name in enumerate(names):
        columns.setdefault(name.rpartition("_")[0], []).append(j)
    return header, {k: data[:, js] for k, js in columns.items()}


def csv_window(header: dict[str, str]) -> tuple[int, int]:
    """``[start, stop)`` 0-based frames of the trial that the CSV covers (its ``idx=first,last``, 1-based)."""
    first, last = (int(v) for v in header["idx"].split(","))
    return first - 1, last


def segment_frames(proximal: np.ndarray, distal: np.ndarray, left: np.ndarray) -> np.ndarray:
    """The toolbox's segment frames: ``(N, 3, 3)``, columns the segment's ``x`` (anterior), ``y``
    (left), ``z`` (distal -> proximal joint centre) in lab-world coordinates (segment -> world).

    ``proximal``, ``distal``: ``(N, 3)`` joint centres (any length unit); ``left``: ``(N, 3)`` a
    vector towards the subject's left roughly along the joint's axis (``x = left x z``).
    """
    z = proximal - distal
    z = z / np.linalg.norm(z, axis=1, keepdims=True)
    x = np.cross(left, z)
    x = x / np.linalg.norm(x, axis=1, keepdims=True)
    return np.stack([x, np.cross(z, x), z], axis=2)


def raw_segments(mat: dict, knee: str) -> tuple[np.ndarray, np.ndarray]:
    """Thigh and shank frames ``(N, 3, 3)`` (segment -> lab world) of one leg over the whole trial,
    from the raw .mat's joint centres and markers (mm, lab world), by :func:`segment_frames`.

    The lateral marker (``LKNE``, ``LANK``) points left on the left leg; on the right (``RKNE``,
    ``RANK``) the joint centre minus the marker does.
    """
    side = "L" if knee == "left" else "R"
    out = []
    for prox, dist, marker in RAW_SEGMENTS.values():
        p, d, m = (np.asarray(mat[side + k], np.float64) for k in (prox, dist, marker))
        out.append(segment_frames(p, d, m - d if knee == "left" else d - m))
    return out[0], out[1]


def skeleton_knee(mat: dict, knee: str) -> tuple[np.ndarray, np.ndarray]:
    """The Vicon skeleton's own knee from the raw .mat: ``(rotvec, joint)``.

    Its segments (``L_Femur``, ``L_Tibia``, ...: ``(N, 6)``) decode as a helical vector (deg,
    segment -> lab world) and a position (mm); ``rotvec`` ``(N, 3)`` (deg) is the tibia's rotation
    in the femur's frame, ``joint`` ``(N,)`` the skeleton's knee angle (``L_Femur_L_Tibia``, deg).
    """
    side = "L" if knee == "left" else "R"
    femur, tibia = (Rotation.from_rotvec(np.radians(np.asarray(mat[f"{side}_{seg}"], np.float64)[:, :3])) for seg in ("Femur", "Tibia"))
    return np.degrees((femur.inv() * tibia).as_rotvec()), np.asarray(mat[f"{side}_Femur_{side}_Tibia"], np.float64)


def lab_knee(thigh: np.ndarray, shank: np.ndarray) -> np.ndarray:
    """The lab's shank-to-thigh rotation in kneejax's axes, ``(N, 3, 3)``: ``M R_T^T R_S M^T``
    with ``R``: ``(N, 3, 3)`` lab segment -> lab world and ``M`` = :data:`LAB_TO_KNEEJAX`."""
    m = LAB_TO_KNEEJAX
    return m @ np.swapaxes(thigh, 1, 2) @ shank @ m.T


def truth_angles(thigh: np.ndarray, shank: np.ndarray, knee: str) -> np.ndarray:
    """The lab's FE, IE, AA (deg, ``(N, 3)``) in kneejax's conventions, signed for ``knee``
    (``"right"``: as computed; ``"left"``: IE and AA negated, as ``estimate --knee left``).

    ``thigh``, ``shank``: ``(N, 3, 3)`` lab segment frames (segment -> lab world; lab ``x``
    anterior, ``y`` left, ``z`` proximal) or ``(N, 4)`` quaternions of them (w, x, y, z).
    """
    as_matrix = [quat_matrix(r) if np.shape(r)[-1] == 4 else np.asarray(r, np.float64) for r in (thigh, shank)]
    return decompose_xzy(lab_knee(*as_matrix)) * np.asarray(knee_signs(knee))


def frames_offset(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """How two ``(N, 3, 3)`` series of the same segment's frames differ by one world rotation:
    ``(angle of the mean world rotation b a^T, largest angle of any sample's from it)``, deg."""
    d = Rotation.from_matrix(b @ np.swapaxes(a, 1, 2))
    mean = d.mean()
    return float(np.degrees(mean.magnitude())), float(np.degrees((mean.inv() * d).magnitude().max()))


def stand_pose(frames: np.ndarray) -> tuple[float, float]:
    """A lab segment's pose over the stand: ``(tilt of its z from the vertical, elevation of its
    y (kneejax's X, the flexion axis) above the horizontal)``, deg; ``frames``: ``(N, 3, 3)``
    segment -> lab world (z up), its mean taken."""
    r = nearest_rotation(frames.mean(axis=0))
    return float(np.degrees(np.arccos(np.clip(r[2, 2], -1.0, 1.0)))), float(np.degrees(np.arcsin(r[2, 1])))


def raw_truth(mat: dict, raw: tuple[np.ndarray, np.ndarray], window: tuple[int, int], lab: list[np.ndarray], knee: str, still: slice):
    """The raw .mat's truth beside the CSV's: ``(stand, check, pose)``; ``raw``: its
    :func:`raw_segments` for ``knee``.

    ``stand``: the lab's mean FE, IE, AA over the ``still`` samples (deg, ``(3,)``, signed for
    ``knee``); ``check``: how the raw frames over the CSV's ``window`` (``[start, stop)`` frames)
    agree with the CSV's ``lab`` frames (thigh, shank; ``(n, 3, 3)`` segment -> world): the
    largest knee-angle difference and the world offset and its spread per segment (deg), and
    how far the skeleton's knee (:func:`skeleton_knee`) is from a hinge;
    ``pose``: the lab's angles and each segment's :func:`stand_pose` at the stand.
    """
    first, last = window
    stand = truth_angles(*(r[still] for r in raw), knee).mean(axis=0)
    offsets = [frames_offset(r[first:last], c) for r, c in zip(raw, lab)]
    rotvec, joint = skeleton_knee(mat, knee)
    check = {"knee_angles_max_deg": float(np.abs(truth_angles(*(r[first:last] for r in raw), knee) - truth_angles(*lab, knee)).max()),
             "world_offset_deg": [o[0] for o in offsets], "spread_deg": [o[1] for o in offsets],
             # the skeleton's knee is a hinge about the femur's x: no IE / AA truth there
             "skeleton_hinge_max_deg": float(np.abs(rotvec[:, 0] - joint).max()),
             "skeleton_off_axis_max_deg": float(np.abs(rotvec[:, 1:]).max())}
    pose = {"angles_deg": stand.tolist(),
            **{seg: dict(zip(("z_tilt_deg", "flexion_axis_elevation_deg"), stand_pose(r[still]))) for seg, r in zip(("thigh", "shank"), raw)}}
    return stand, check, pose


# --------------------------------------------------------------------------- comparison
def sync_lag(truth: np.ndarray, estimate: np.ndarray, start: int, max_lag: int = MAX_LAG) -> float:
    """The lag (samples, sub-sample by a parabola through the peak) of ``estimate`` behind
    ``truth`` at the best cross-correlation: ``truth`` ``(n,)`` is the window ``[start, start + n)``
    of the recording, ``estimate`` ``(N,)`` the whole recording; positive: the estimate is late."""
    n = len(truth)
    lags = np.arange(max(-max_lag, -start), min(max_lag, len(estimate) - start - n) + 1)
    r = np.array([np.corrcoef(truth, estimate[start + k : start + k + n])[0, 1] for k in lags])
    i = int(np.argmax(r))
    if 0 < i < len(r) - 1:
        den = r[i - 1] - 2 * r[i] + r[i + 1]
        return float(lags[i] + (0.5 * (r[i - 1] - r[i + 1]) / den if den < 0 else 0.0))
    return float(lags[i])


def rate_norm(frames: np.ndarray, fs: float) -> np.ndarray:
    """``(N,)`` angular rate magnitudes (rad/s) of a segment from its ``(N, 3, 3)`` frames
    (segment -> world) at ``fs`` Hz: consecutive relative rotations, averaged onto the samples.
    The magnitude does not depend on the frame the rate is expressed in, so it compares directly
    with a gyroscope's ``|w|`` on the same segment whatever the IMU's placement."""
    w = np.linalg.norm(log_rotation(np.swapaxes(frames[:-1], 1, 2) @ frames[1:]), axis=1) * fs
    return np.concatenate([w[:1], 0.5 * (w[1:] + w[:-1]), w[-1:]])


def agreement(estimate: np.ndarray, truth: np.ndarray, stand: np.ndarray | None = None) -> dict[str, dict[str, float]]:
    """Per angle (``fe``, ``ie``, ``aa``): ``rms``, ``rms_demeaned`` (each angle's mean removed from
    both), ``r`` (Pearson), ``slope`` (least squares of the estimate on the truth), ``mean_diff``
    (estimate minus truth), and with ``stand`` (``(3,)``, the truth's mean at the stand, deg)
    ``rms_stand`` (against the truth minus it). ``estimate``, ``truth``: ``(n, 3)`` deg, one window."""
    out = {}
    for j, name in enumerate(ANGLES):
        e, t = estimate[:, j], truth[:, j]
        de, dt = e - e.mean(), t - t.mean()
        m = {"rms": float(np.sqrt(np.mean((e - t) ** 2))), "rms_demeaned": float(np.sqrt(np.mean((de - dt) ** 2))),
             "r": float(np.corrcoef(e, t)[0, 1]), "slope": float(np.sum(de * dt) / np.sum(dt * dt)),
             "mean_diff": float(np.mean(e - t))}
        if stand is not None:
            m["rms_stand"] = float(np.sqrt(np.mean((e - (t - stand[j])) ** 2)))
        out[name] = m
    return out


def axis_angle_deg(u: np.ndarray, v: np.ndarray) -> float:
    """Angle (deg) between two directions, signs kept (180: opposite)."""
    u, v = np.asarray(u, np.float64), np.asarray(v, np.float64)
    return float(np.degrees(np.arccos(np.clip(u @ v / (np.linalg.norm(u) * np.linalg.norm(v)), -1.0, 1.0))))


def axis_direction_deg(calibration, segment: str, axis: np.ndarray, knee: str) -> dict[str, float]:
    """Where a direction ``axis`` (``(3,)``, the ``segment`` IMU's sensor frame, e.g. the lab's
    flexion axis) points in kneejax's anatomical frame of that segment: :func:`kneejax.frames.axis_direction`
    of ``calibration``'s superior and hinge axes, deg, in the right knee's sense (negated on a left
    knee). ``turn`` positive: the medial end posterior (:func:`kneejax.sim_human.landmark_frame`'s
    ``turn=+1``; to first order it moves flexion into AA); ``elevation`` positive: the medial end up
    (it moves flexion into IE)."""
    a0, n = (jnp.asarray(getattr(calibration, f"{k}_{segment}")) for k in ("a0", "n"))
    turn, elevation = (1.0 if knee == "right" else -1.0) * np.degrees(np.asarray(axis_direction(a0, n, jnp.asarray(axis)), np.float64))
    return {"turn": float(turn), "elevation": float(elevation)}


# --------------------------------------------------------------------------- the floor
@dataclasses.dataclass(frozen=True)
class ConstantFrames:
    """Constant frames of a pair: ``thigh``, ``shank`` ``(3, 3)`` (IMU sensor -> lab segment
    coordinates in kneejax's axes), ``heading`` (rad, the shank IMU's world turned about the
    vertical into the thigh IMU's), ``cost`` (RMS rotation residual of the fit, deg)."""

    thigh: np.ndarray
    shank: np.ndarray
    heading: float
    cost: float

    def knee(self, r_thigh: np.ndarray, r_shank: np.ndarray) -> np.ndarray:
        """``(N, 3, 3)`` knee rotations ``A_T R_T^T Rz(heading) R_S A_S^T`` of IMU orientations
        ``R``: ``(N, 3, 3)`` sensor -> the IMU's world (z up)."""
        return self.thigh @ np.swapaxes(r_thigh, 1, 2) @ rot_z(self.heading) @ r_shank @ self.shank.T

    def flexion_axis(self, segment: str) -> np.ndarray:
        """The lab's flexion axis (kneejax's X) in the ``segment`` IMU's sensor frame, ``(3,)``."""
        return (self.thigh if segment == "thigh" else self.shank)[0]


def segment_start(r_imu: np.ndarray, lab: np.ndarray, step_deg: float = 5.0) -> tuple[np.ndarray, float]:
    """A starting point for one segment: ``(A, heading)`` minimising ``sum ||L - Rz(heading) R A^T||``
    over a heading grid, ``A`` (IMU sensor -> lab segment, kneejax's axes) by Procrustes at each;
    ``r_imu``: ``(N, 3, 3)`` sensor -> IMU world, ``lab``: ``(N, 3, 3)`` lab segment (kneejax's
    axes) -> lab world. Both worlds are z up, so they differ by a heading."""
    best = None
    for h in np.radians(np.arange(0.0, 360.0, step_deg)):
        m = np.einsum("nji,jk,nkl->il", r_imu, rot_z(h).T, lab)  # sum R^T Rz^T L: A^T for every sample
        a_transposed = nearest_rotation(m)
        score = np.trace(a_transposed.T @ m)
        if best is None or score > best[0]:
            best = (score, a_transposed.T, h)
    return best[1], best[2]


def fit_constant_frames(r_thigh: np.ndarray, r_shank: np.ndarray, lab_thigh: np.ndarray, lab_shank: np.ndarray) -> ConstantFrames:
    """The constant frames that best explain the lab's knee rotation from the IMUs' orientations.

    Least squares on rotation: minimises ``sum_t |log(K_lab(t)^T K(t))|^2`` (rad^2) over the two
    frames and the heading of :class:`ConstantFrames`, with ``K_lab = L_T^T L_S`` (the lab's knee
    in kneejax's axes), from :func:`segment_start`'s per-segment fits (which need only that both
    worlds are z up).

    Args:
        r_thigh, r_shank: ``(N, 3, 3)`` IMU orientations, sensor -> the IMU's world (z up).
        lab_thigh, lab_shank: ``(N, 3, 3)`` lab segment frames in kneejax's axes (``R M^T`` of
            :func:`segment_frames`), segment -> lab world.
    """
    a_t, h_t = segment_start(r_thigh, lab_thigh)
    a_s, h_s = segment_start(r_shank, lab_shank)
    k_lab_inv = np.swapaxes(lab_shank, 1, 2) @ lab_thigh  # K_lab^T = L_S^T L_T

    def frames(p):
        return ConstantFrames(Rotation.from_rotvec(p[:3]).as_matrix(), Rotation.from_rotvec(p[3:6]).as_matrix(), float(p[6]), 0.0)

    def residual(p):
        return log_rotation(k_lab_inv @ frames(p).knee(r_thigh, r_shank)).ravel()

    p0 = np.concatenate([Rotation.from_matrix(a_t).as_rotvec(), Rotation.from_matrix(a_s).as_rotvec(), [h_s - h_t]])
    sol = least_squares(residual, p0, method="lm", xtol=1e-10, ftol=1e-10)
    heading = float(np.angle(np.exp(1j * sol.x[6])))  # in (-pi, pi]
    rms_angle = np.sqrt(np.mean(np.sum(sol.fun.reshape(-1, 3) ** 2, axis=1)))  # |rotation vector| = angle
    return dataclasses.replace(frames(sol.x), heading=heading, cost=float(np.degrees(rms_angle)))


def floor(r_thigh: np.ndarray, r_shank: np.ndarray, lab_thigh: np.ndarray, lab_shank: np.ndarray, knee: str) -> dict:
    """The best-constant-frames floor over one window (``(n, 3, 3)`` each, as
    :func:`fit_constant_frames`): fitted on one half, scored on the other, both ways.

    Returns ``rms`` (per angle, deg, pooled over both held-out halves), ``rms_demeaned`` (each
    half's mean error removed), ``heading_deg`` (each half's fit), ``axis_split_deg`` (angle between the two halves' flexion axes, per segment) and
    ``whole`` (the :class:`ConstantFrames` fitted on the whole window, for the axes).
    """
    n = len(r_thigh)
    halves = (slice(0, n // 2), slice(n // 2, n))
    truth = decompose_xzy(np.swapaxes(lab_thigh, 1, 2) @ lab_shank) * np.asarray(knee_signs(knee))
    err, fits = [], []
    for fit_on, score_on in (halves, halves[::-1]):
        f = fit_constant_frames(r_thigh[fit_on], r_shank[fit_on], lab_thigh[fit_on], lab_shank[fit_on])
        est = decompose_xzy(f.knee(r_thigh[score_on], r_shank[score_on])) * np.asarray(knee_signs(knee))
        err.append(est - truth[score_on])
        fits.append(f)
    e = np.concatenate(err)
    e0 = np.concatenate([x - x.mean(axis=0) for x in err])
    return {
        "rms": {a: float(np.sqrt(np.mean(e[:, j] ** 2))) for j, a in enumerate(ANGLES)},
        "rms_demeaned": {a: float(np.sqrt(np.mean(e0[:, j] ** 2))) for j, a in enumerate(ANGLES)},
        "heading_deg": [float(np.degrees(f.heading)) for f in fits],
        "axis_split_deg": {s: axis_angle_deg(fits[0].flexion_axis(s), fits[1].flexion_axis(s)) for s in ("thigh", "shank")},
        "whole": fit_constant_frames(r_thigh, r_shank, lab_thigh, lab_shank),
    }


# --------------------------------------------------------------------------- stand against walk
def heading_deg(r: np.ndarray) -> np.ndarray:
    """``(N,)`` heading (deg, in (-180, 180]) of ``(N, 3, 3)`` rotations of a z-up world: the
    turn about ``z`` of their nearest heading-only rotation (exact for a pure turn about ``z``)."""
    return np.degrees(np.arctan2(r[:, 1, 0] - r[:, 0, 1], r[:, 0, 0] + r[:, 1, 1]))


def relation_turn(r_imu: np.ndarray, lab: np.ndarray, fit_on: np.ndarray, still: slice) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How one segment's IMU turns against its lab frame over time: ``(turn, x_fit, x_stand)``.

    ``r_imu``: ``(N, 3, 3)`` sensor -> the IMU's world (z up); ``lab``: ``(N, 3, 3)`` lab segment
    (kneejax's axes) -> lab world (z up); ``fit_on``: ``(N,)`` bool, the samples the constant
    relation is fitted on (:func:`segment_start`: a sensor -> segment rotation ``A`` and a heading
    ``h`` between the worlds, ``L = Rz(h) R A^T``). ``turn``: ``(N,)`` deg, the heading of ``L A
    R^T`` (the IMU's world -> lab world that sample implies) minus ``h``: about 0 where the fitted
    relation holds; on a segment near the vertical (a stand) a non-zero value is a turn of the
    lab's frame against the IMU about the segment's long axis, or a turn of the IMU's own world
    (which :func:`strapdown_heading_drift` tells apart). ``x_fit``, ``x_stand``: ``(3,)`` the lab's
    flexion axis (kneejax's ``X``) in the sensor frame, ``A``'s first row, and the same over the
    ``still`` samples with the worlds' heading ``h`` (the first row of the mean ``L^T Rz(h) R``,
    made a rotation).
    """
    a, h = segment_start(r_imu[fit_on], lab[fit_on])
    turn = angle_error(heading_deg(lab @ a @ np.swapaxes(r_imu, 1, 2)), np.degrees(h))
    a_stand = nearest_rotation(np.mean(np.swapaxes(lab[still], 1, 2) @ rot_z(h) @ r_imu[still], axis=0))
    return turn, a[0], a_stand[0]


def strapdown_heading_drift(quat: np.ndarray, gyr: np.ndarray, fs: float, start: int, stop: int, still: slice) -> np.ndarray:
    """The vendor's heading against the gyroscope's over ``[start, stop)``: ``(stop - start,)`` deg.

    The orientation is integrated from the vendor's at ``start`` with the body rates ``gyr``
    (``(N, 3)`` rad/s, sensor frame) less their mean over ``still`` (the stand's bias): ``R_{k+1}
    = R_k exp(w_k / fs)``; the result is the heading of ``R_vendor R_integrated^T``. A 9D filter
    whose heading follows a disturbed magnetic field turns away from it; a consumer gyroscope
    drifts by about a degree over ten seconds of walking (its scale error at the swing's rates
    adds a few). ``quat``: ``(N, 4)`` sensor -> world, scalar first.
    """
    r_vendor = quat_matrix(quat[start:stop])
    steps = Rotation.from_rotvec((gyr[start:stop - 1] - gyr[still].mean(axis=0)) / fs)
    r, integrated = Rotation.from_matrix(r_vendor[0]), [r_vendor[0]]
    for step in steps:
        r = r * step
        integrated.append(r.as_matrix())
    return heading_deg(r_vendor @ np.swapaxes(np.asarray(integrated), 1, 2))


def stand_against_walk(session, raw: tuple[np.ndarray, np.ndarray], window: tuple[int, int], knee: str, lab_stand_ie: float) -> dict:
    """Whether each IMU keeps its relation to its lab segment from the stand to the walk.

    ``raw``: the raw .mat's thigh and shank frames over the whole trial (segment -> lab world;
    frame ``i`` is the recording's sample ``i``), ``window``: the walking window's ``[start,
    stop)``, ``lab_stand_ie``: the lab's IE at the stand (deg, signed for ``knee``). Per segment
    (:func:`relation_turn`, fitted on the walk): the turn over the stand (``session.still``, before
    the walk) and after the walk (from 1 s after the window to the end; ``None`` where nothing is
    left), medians, deg; the vendor heading against its gyroscope (:func:`strapdown_heading_drift`,
    integrated from the stand's end), its median over the walk (a turn of the IMU's world between
    the stand and the walk shows there, with the turn's sign) and its largest value up to the
    walk's end; ``x_walk``, ``x_stand``, the lab's flexion axis in the sensor frame from the walk's
    fit and at the stand (:func:`relation_turn`), and the angle between them. ``ie_offset_deg``:
    the mean IE difference over the walk that the stand's turns alone predict for a
    stand-referenced estimate, ``knee sign x (turn_shank - turn_thigh) - lab_stand_ie`` (a turn
    about the near-vertical long axes at the stand is IE).
    """
    first, last = window
    walk = np.zeros(len(raw[0]), bool)
    walk[first:last] = True
    still = slice(*(int(v) for v in session.still))
    if still.stop > first:
        raise ValueError(f"the stand {still} must end before the walk {window} starts")
    after = slice(last + int(session.fs), len(walk))
    out = {}
    for seg, lab in zip(("thigh", "shank"), raw):
        quat, gyr = getattr(session, f"{seg}_quat"), getattr(session, f"{seg}_gyr")
        turn, x_fit, x_stand = relation_turn(quat_matrix(quat), lab @ LAB_TO_KNEEJAX.T, walk, still)
        drift = strapdown_heading_drift(np.asarray(quat), np.asarray(gyr), session.fs, still.stop, last, still)
        out[seg] = {"stand_deg": float(np.median(turn[still])), "after_deg": float(np.median(turn[after])) if len(turn[after]) else None,
                    "walk_spread_deg": float(np.std(turn[walk])), "x_walk": x_fit.tolist(), "x_stand": x_stand.tolist(),
                    "x_walk_to_stand_deg": axis_angle_deg(x_fit, x_stand),
                    "vendor_heading_walk_deg": float(np.median(drift[first - still.stop:])),
                    "vendor_heading_max_deg": float(np.abs(drift).max())}
    out["ie_offset_deg"] = float(knee_signs(knee)[1] * (out["shank"]["stand_deg"] - out["thigh"]["stand_deg"]) - lab_stand_ie)
    return out


# --------------------------------------------------------------------------- one pair
def frame_sway_deg(frames: np.ndarray) -> float:
    """RMS (deg) of a segment frame's medio-lateral axis (the toolbox's ``y``) elevation in the
    world beyond what the segment's own swing about it explains: its least-squares fit on the
    vertical's other two components in the segment's frame taken out. As
    :func:`kneejax.movement_calibration.hinge_sway` does for kneejax's axes, but without its ridge:
    the lab's frame is its own axis, with no fitted error to keep small."""
    v = frames[:, 2, :]  # the world's vertical in the segment's frame (row 2 of segment -> world)
    e = v[:, 1] - v[:, 1].mean()
    x = v[:, [0, 2]] - v[:, [0, 2]].mean(axis=0)
    left = e - x @ np.linalg.lstsq(x, e, rcond=None)[0]
    return float(np.degrees(np.arcsin(np.sqrt(np.mean(left * left)))))


def imu_path(data: str, sensor: str) -> str:
    """The MT Manager export of one sensor."""
    return os.path.join(data, "imu", f"{TRIAL}-000_{sensor}.txt")


def load_pair(data: str, thigh: str, shank: str):
    """``(session dict, Session, vicon_start)``: the pair as ``kneejax estimate --thigh --shank`` reads
    it (windows detected), and the session's sample of the Vicon CSV's first row (the packet at
    the thigh export's data row :data:`VICON_ROW0`)."""
    t_path, s_path = imu_path(data, thigh), imu_path(data, shank)
    d = readers.read_recording(t_path, shank=s_path)
    session, _ = readers.load_recording_dict(d, t_path)
    packet = read_xsens_file(t_path)["counter"][VICON_ROW0]
    return d, session, int(np.searchsorted(d["xsens_counter"], packet))


def kneejax_variant(session, variant: str, knee: str, cache: dict):
    """``(angles (N, 3) deg signed for knee, Calibration, correction, UncertaintyModel)`` of one
    :data:`VARIANTS` entry through the public API, as the command line maps its options (the
    calibration and model the summary's uncertainty is of, :func:`kneejax.uncertainty.judged`);
    calibrations shared via ``cache``."""
    axes, correction, crosstalk = VARIANTS[variant]
    if axes not in cache:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the calibration's warnings are the CLI's summary, not this table's
            cache[axes] = kneejax.calibrate(session, axes=axes)
    cal = cache[axes]
    params = dataclasses.replace(kneejax.Params.default(), correction=correction or kneejax.default_correction(cal))
    if crosstalk:
        cal = kneejax.crosstalk.minimise_crosstalk(session, cal, params).calibration
    if correction is None:  # what kneejax estimate runs unnamed (kneejax.estimate_default)
        result, done, agreement = kneejax.estimate_default(session, cal, params)
        correction = name_of(done.correction)
    else:  # named: its knee tested for the uncertainty alone, as the summary's
        result = kneejax.estimate(session, cal, params)
        agreement = hinge_test(session, cal, result, params)
    sigma_cal, model = judged(cal, agreement)
    return np.asarray(kneejax.for_knee(result, knee).angles, np.float64), sigma_cal, correction, model


def qmt_variant(qmt, d: dict, session, knee: str) -> np.ndarray:
    """qmt's pipeline (benchmarks/qmt_side_by_side.py: Olsson's axes on the whole recording,
    ``headingCorrection``), ``(N, 3)`` deg in kneejax's convention, signed for ``knee``."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from qmt_side_by_side import OLSSON_KNEE, qmt_knee

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # qmt's sample selection divides by zero rates
        angles, _ = qmt_knee(qmt, dict(d, still=np.asarray(session.still)), tuple(session.still), None, OLSSON_KNEE)
    return angles * np.asarray(knee_signs(knee))


def evaluate_pair(data: str, pair: tuple, variants, qmt=None, with_floor: bool = True, mat: dict | None = None) -> dict:
    """All figures of one pair (see the module docstring) as a JSON-ready dict."""
    name, knee, thigh_id, shank_id = pair
    d, session, start = load_pair(data, thigh_id, shank_id)
    header, cols = read_vicon_csv(os.path.join(data, "vicon", f"{TRIAL}.csv"))
    lab = [quat_matrix(cols[c]) for c in CSV_SEGMENTS[knee]]
    truth = truth_angles(*lab, knee)
    n = len(truth)
    win = slice(start, start + n)
    out = {"pair": name, "knee": knee, "thigh": thigh_id, "shank": shank_id, "vicon_start_sample": start,
           "still_s": [float(v / session.fs) for v in session.still], "variants": {}}
    stand = None
    if mat is not None:
        if csv_window(header)[0] != start:  # the raw frames are indexed as the recording's samples below
            raise ValueError(f"{TRIAL}: the Vicon CSV's first frame {csv_window(header)[0]} is not the IMU sample {start}")
        raw = raw_segments(mat, knee)
        stand, out["raw_vs_csv"], out["lab_stand"] = raw_truth(mat, raw, csv_window(header), lab, knee, slice(*session.still))
        out["stand_vs_walk"] = stand_against_walk(session, raw, csv_window(header), knee, float(stand[1]))
    r_imu = [quat_matrix(session.thigh_quat[win]), quat_matrix(session.shank_quat[win])]
    lab_k = [r @ LAB_TO_KNEEJAX.T for r in lab]
    out["imu_lag_samples"] = {seg: sync_lag(rate_norm(r, session.fs), np.linalg.norm(g, axis=1), start)
                              for seg, r, g in zip(("thigh", "shank"), lab, (session.thigh_gyr, session.shank_gyr))}
    fl = floor(*r_imu, *lab_k, knee) if with_floor else None
    if fl is not None:
        whole = fl.pop("whole")
        out["floor"] = {**fl, "heading_whole_deg": float(np.degrees(whole.heading)), "fit_cost_deg": whole.cost}
        if "stand_vs_walk" in out:  # two fits of the same walk: the knee's rotation, or each segment's orientation
            for seg in ("thigh", "shank"):
                out["stand_vs_walk"][seg]["x_knee_fit_to_segment_fit_deg"] = axis_angle_deg(whole.flexion_axis(seg), out["stand_vs_walk"][seg]["x_walk"])
    cache: dict = {}
    runs = [(v, *kneejax_variant(session, v, knee, cache)) for v in variants]
    if qmt is not None:
        runs.append(("qmt", qmt_variant(qmt, d, session, knee), None, "qmt headingCorrection", None))
    for variant, angles, cal, correction, model in runs:
        row = {"correction": correction, "lag_samples": sync_lag(truth[:, 0], angles[:, 0], start),
               "angles": agreement(angles[win], truth, stand),
               "stand_deg": angles[slice(*session.still)].mean(axis=0).tolist()}
        # how much of IE / AA no function of the truth's FE explains: the truth's, the estimate's, the error's
        err, every = angles[win] - truth, np.ones(n, bool)
        row["beyond_fe"] = {k: beyond_fe_share(x[:, 1:], truth[:, 0], every).tolist()
                            for k, x in (("truth", truth), ("estimate", angles[win]), ("error", err))}
        if cal is not None:
            walking = np.zeros(len(angles), bool)
            walking[win] = True
            row["sigma_deg"] = dict(zip(ANGLES, uncertainty_of(angles, cal, valid=walking, model=model)))
        if cal is not None and fl is not None:
            row["axes_to_lab_deg"] = {"thigh": axis_angle_deg(cal.n_thigh, whole.flexion_axis("thigh")),
                                      "shank": axis_angle_deg(cal.n_shank, whole.flexion_axis("shank"))}
            row["lab_axis_direction_deg"] = {seg: axis_direction_deg(cal, seg, whole.flexion_axis(seg), knee) for seg in ("thigh", "shank")}
        if "stand_vs_walk" in out:  # the IE error with the level the stand's turns predict taken out; the axes at the stand
            w = out["stand_vs_walk"]
            row["ie_rms_turns_removed"] = float(np.sqrt(np.mean((angles[win, 1] - truth[:, 1] - w["ie_offset_deg"]) ** 2)))
            if cal is not None:
                row["axes_to_lab_stand_deg"] = {seg: axis_angle_deg(n, w[seg]["x_stand"]) for seg, n in (("thigh", cal.n_thigh), ("shank", cal.n_shank))}
                row["lab_axis_direction_stand_deg"] = {seg: axis_direction_deg(cal, seg, np.asarray(w[seg]["x_stand"]), knee) for seg in ("thigh", "shank")}
        out["variants"][variant] = row
    # how far the hinges leave the horizontal beyond their swing: the lab's frames, and the movement
    # calibration's axes as its relative sign is decided on them (before the default turns the
    # shank's by the movement's mean IE, kneejax.api)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sway = hinge_sway(session, calibrate_movement(session))
    out["hinge_sway_deg"] = {"lab": {seg: frame_sway_deg(f) for seg, f in zip(("thigh", "shank"), lab)},
                             "kneejax": {"thigh": sway.thigh_deg, "shank": sway.shank_deg}, "correlation": sway.correlation}
    return out


# --------------------------------------------------------------------------- report
def _cell(m: dict) -> str:
    return f"{m['rms']:.1f} / {m['rms_demeaned']:.1f} / {m['r']:.2f} / {m['slope']:.2f}"


def _sigma_cells(row: dict) -> str:
    """The reported IE / AA sigma, and its ratio to the RMS and to the demeaned RMS (empty for qmt)."""
    s = row.get("sigma_deg")
    if s is None:
        return " | | "
    a = row["angles"]
    return (f"{s['ie']:.1f} / {s['aa']:.1f} | {s['ie'] / a['ie']['rms']:.2f} / {s['aa'] / a['aa']['rms']:.2f} | "
            f"{s['ie'] / a['ie']['rms_demeaned']:.2f} / {s['aa'] / a['aa']['rms_demeaned']:.2f}")


def table(rows: list[dict]) -> str:
    """The Markdown tables of :func:`main`: agreement per pair and variant, then the floor and the lab's stand."""
    lines = ["| pair | variant | lag (samples) | FE RMS / demeaned / r / slope | IE | AA | RMS vs stand-referenced truth FE / IE / AA | "
             "hinge axes to the lab's, thigh / shank (deg) | the same, the lab's frames at the stand | reported 1 sigma IE / AA | "
             "sigma / RMS IE / AA | sigma / demeaned RMS IE / AA |",
             "|---|---|---:|---|---|---|---|---|---|---|---|---|"]
    for p in rows:
        for v, row in p["variants"].items():
            a = row["angles"]
            stand = " / ".join(f"{a[k]['rms_stand']:.1f}" for k in ANGLES) if "rms_stand" in a["fe"] else ""
            axes, axes_stand = (f"{ax['thigh']:.1f} / {ax['shank']:.1f}" if ax else ""
                                for ax in (row.get("axes_to_lab_deg"), row.get("axes_to_lab_stand_deg")))
            lines.append(f"| {p['pair']} | {v} | {row['lag_samples']:+.1f} | {_cell(a['fe'])} | {_cell(a['ie'])} | {_cell(a['aa'])} | "
                         f"{stand} | {axes} | {axes_stand} | {_sigma_cells(row)} |")
    if any("lab_axis_direction_deg" in row for p in rows for row in p["variants"].values()):
        lines += ["", "| pair | variant | the lab's flexion axis from kneejax's, turn / elevation (deg, right-knee sense): thigh | shank | "
                  "the same, the lab's frames at the stand: thigh | shank |", "|---|---|---|---|---|---|"]
        for p in rows:
            for v, row in p["variants"].items():
                if "lab_axis_direction_deg" in row:
                    cells = [f"{d[seg]['turn']:+.1f} / {d[seg]['elevation']:+.1f}" if d else ""
                             for d in (row["lab_axis_direction_deg"], row.get("lab_axis_direction_stand_deg")) for seg in ("thigh", "shank")]
                    lines.append(f"| {p['pair']} | {v} | {' | '.join(cells)} |")
    lines += ["", "| pair | variant | beyond FE, IE / AA (the share of the SD no cubic in the truth's FE explains): truth | estimate | error |",
              "|---|---|---|---|---|"]
    for p in rows:
        for v, row in p["variants"].items():
            cells = " | ".join(" / ".join(f"{x:.2f}" for x in row["beyond_fe"][k]) for k in ("truth", "estimate", "error"))
            lines.append(f"| {p['pair']} | {v} | {cells} |")
    if any("floor" in p for p in rows):
        lines += ["", "| pair | IMU lag behind Vicon, thigh / shank (samples) | floor RMS FE / IE / AA (held-out half) | "
                  "the same, demeaned | heading between the IMUs' worlds (deg, halves) | "
                  "halves' flexion axes apart, thigh / shank (deg) |", "|---|---|---|---|---|---|"]
        for p in rows:
            if "floor" in p:
                f, lag = p["floor"], p["imu_lag_samples"]
                rms = " / ".join(f"{f['rms'][k]:.1f}" for k in ANGLES)
                rms0 = " / ".join(f"{f['rms_demeaned'][k]:.1f}" for k in ANGLES)
                lines.append(f"| {p['pair']} | {lag['thigh']:+.1f} / {lag['shank']:+.1f} | {rms} | {rms0} | "
                             f"{' / '.join(f'{h:+.1f}' for h in f['heading_deg'])} | "
                             f"{f['axis_split_deg']['thigh']:.1f} / {f['axis_split_deg']['shank']:.1f} |")
    if any("hinge_sway_deg" in p for p in rows):
        lines += ["", "| pair | hinge sway beyond the swing, the lab's frames, thigh / shank (deg) | the movement calibration's axes, thigh / shank | "
                  "their correlation |", "|---|---|---|---|"]
        for p in rows:
            if "hinge_sway_deg" in p:
                h = p["hinge_sway_deg"]
                lines.append(f"| {p['pair']} | {h['lab']['thigh']:.2f} / {h['lab']['shank']:.2f} | "
                             f"{h['kneejax']['thigh']:.2f} / {h['kneejax']['shank']:.2f} | {h['correlation']:+.2f} |")
    if any("lab_stand" in p for p in rows):
        lines += ["", "| pair | lab's angles at the stand FE / IE / AA (deg) | thigh z from vertical / flexion axis elevation | "
                  "shank | raw .mat vs CSV: knee angles max diff (deg), world offset thigh / shank (deg) |", "|---|---|---|---|---|"]
        for p in rows:
            if "lab_stand" in p:
                s, c = p["lab_stand"], p["raw_vs_csv"]
                lines.append(f"| {p['pair']} | {' / '.join(f'{v:+.1f}' for v in s['angles_deg'])} | "
                             f"{s['thigh']['z_tilt_deg']:.1f} / {s['thigh']['flexion_axis_elevation_deg']:+.1f} | "
                             f"{s['shank']['z_tilt_deg']:.1f} / {s['shank']['flexion_axis_elevation_deg']:+.1f} | "
                             f"{c['knee_angles_max_deg']:.1g}, {c['world_offset_deg'][0]:.2f} / {c['world_offset_deg'][1]:.2f} |")
    if any("stand_vs_walk" in p for p in rows):
        lines += ["", "| pair | the lab's frame turned against the IMU at the stand, thigh / shank (deg) | after the walk | "
                  "spread over the walk | vendor heading against its gyroscope over the walk, median (largest) | "
                  "IE offset the stand's turns predict | measured IE mean difference, first variant | "
                  "the lab's flexion axis, walk to stand | the knee's fit (the floor's) to each segment's | "
                  "first variant: IE RMS, that offset removed | its reported IE sigma / that RMS |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        for p in rows:
            if "stand_vs_walk" in p:
                w = p["stand_vs_walk"]
                lead = next(iter(p["variants"].values()))
                first = lead["angles"]["ie"]["mean_diff"]
                ratio = f"{lead['sigma_deg']['ie'] / lead['ie_rms_turns_removed']:.2f}" if "sigma_deg" in lead else ""
                cells = [" / ".join(f"{w[seg][k]:{fmt}}" if w[seg][k] is not None else "" for seg in ("thigh", "shank"))
                         for k, fmt in (("stand_deg", "+.1f"), ("after_deg", "+.1f"), ("walk_spread_deg", ".1f"))]
                drift = " / ".join(f"{w[seg]['vendor_heading_walk_deg']:+.1f} ({w[seg]['vendor_heading_max_deg']:.1f})" for seg in ("thigh", "shank"))
                axes = [" / ".join(f"{w[seg][k]:.1f}" if k in w[seg] else "" for seg in ("thigh", "shank"))
                        for k in ("x_walk_to_stand_deg", "x_knee_fit_to_segment_fit_deg")]
                lines.append(f"| {p['pair']} | {' | '.join(cells)} | {drift} | {w['ie_offset_deg']:+.1f} | {first:+.1f} | {' | '.join(axes)} | "
                             f"{lead['ie_rms_turns_removed']:.1f} | {ratio} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", default=DATA, help="the gaittoolbox folder (imu/, vicon/, rawvicon/)")
    p.add_argument("--pairs", type=int, default=len(PAIRS), choices=range(1, len(PAIRS) + 1), help="the first N pairs of PAIRS")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS), help="kneejax's options to compare")
    p.add_argument("--no-qmt", action="store_true", help="leave out qmt's pipeline")
    p.add_argument("--no-floor", action="store_true", help="leave out the best-constant-frames floor (and the axes' angles)")
    p.add_argument("--json", help="write the figures here")
    a = p.parse_args(argv)
    if not os.path.isdir(a.data):
        print(f"{a.data}: not found (the gaittoolbox recording, ../shared/data/README.md)", file=sys.stderr)
        return 2
    qmt = None
    if not a.no_qmt:
        try:
            import qmt
        except ImportError:
            print("qmt is not installed (pip install qmt): no qmt rows")
    raw_path = os.path.join(a.data, "rawvicon", f"{TRIAL}.mat")
    mat = loadmat(raw_path, simplify_cells=True) if os.path.exists(raw_path) else None
    if mat is None:
        print(f"{raw_path}: not found: no truth at the stand")
    rows = [evaluate_pair(a.data, pair, a.variants, qmt, not a.no_floor, mat) for pair in PAIRS[: a.pairs]]
    print(table(rows))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
