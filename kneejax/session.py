"""Sessions: the NPZ file contract, its validation, and atomic writing of outputs.

A session is one recording of both IMUs at one sample rate (see ``docs/CONVENTIONS.md``):

========================  ======  ==========================================================
key                       shape   meaning
========================  ======  ==========================================================
``fs``                    ()      sample rate, Hz
``thigh_gyr``/``shank_gyr``  (N,3)  angular rate, rad/s, sensor frame
``thigh_acc``/``shank_acc``  (N,3)  specific force, m/s^2, sensor frame (+9.81 up at rest)
``thigh_mag``/``shank_mag``  (N,3)  optional, any consistent unit
``thigh_quat``/``shank_quat`` (N,4) scalar-first unit quaternions, sensor -> own world (z up)
``still``                 (2,)    [start, stop) of the still period (the zero pose)
``hinge_cal``             (2,)    [start, stop) of the flexion-only calibration movement
``trials``                (K,2)   optional [start, stop) trial windows
``truth_deg``             (N,3)   optional true [FE, IE, AA] in degrees
``t``                     (N,)    optional time stamps, s: checked (increasing, uniform, at ``fs``)
========================  ======  ==========================================================

Unknown keys are ignored. :func:`validate_session` turns every problem into a :class:`SessionError`
that names the file, the field and the problem.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from typing import Any, Mapping

import equinox as eqx
import numpy as np

from . import units


class SessionError(ValueError):
    """A session file or dictionary that kneejax cannot use; the message names file and field."""


#: below this the gyro's 99.9th percentile rate (rad/s) is plausible; above it looks like deg/s
MAX_PLAUSIBLE_RATE = 35.0
#: least still-period length (s) and calibration-movement length (s)
MIN_STILL_S = 0.5
MIN_HINGE_S = 2.0
#: largest accepted deviation of a quaternion's norm from 1 (smaller ones are renormalised)
QUAT_NORM_TOL = 0.1

#: an orientation step this much larger than the gyroscope's turn over the same sample is a jump
#: (a filter reset or a glitch), deg
QUAT_JUMP_DEG = 10.0

_SEGMENTS = ("thigh", "shank")


class Session(eqx.Module):
    """A validated recording (NumPy arrays; SI units; see the module docstring for the fields)."""

    fs: float
    thigh_gyr: np.ndarray
    shank_gyr: np.ndarray
    thigh_acc: np.ndarray
    shank_acc: np.ndarray
    thigh_quat: np.ndarray | None
    shank_quat: np.ndarray | None
    still: np.ndarray
    hinge_cal: np.ndarray
    thigh_mag: np.ndarray | None = None
    shank_mag: np.ndarray | None = None
    trials: np.ndarray | None = None
    truth_deg: np.ndarray | None = None
    source: str = eqx.field(default="<session>", static=True)

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.thigh_gyr.shape[0])

    @property
    def t(self) -> np.ndarray:
        """Time in seconds from 0."""
        return np.arange(self.n) / self.fs

    def window(self, name: str) -> slice:
        """``still`` or ``hinge_cal`` as a slice."""
        w = getattr(self, name)
        return slice(int(w[0]), int(w[1]))


def _err(source: str, field: str, problem: str) -> SessionError:
    return SessionError(f"{source}: field '{field}': {problem}")


def _array(d: Mapping[str, Any], key: str, source: str, shape_tail: tuple[int, ...], required: bool) -> np.ndarray | None:
    if key not in d or d[key] is None:
        if required:
            raise _err(source, key, "missing (required)")
        return None
    try:
        a = np.asarray(d[key], dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise _err(source, key, f"not numeric ({e})") from e
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail:
        want = "(N," + ",".join(map(str, shape_tail)) + ")"
        raise _err(source, key, f"shape {a.shape}, expected {want}")
    bad = ~np.isfinite(a)
    if bad.any():
        rows = np.flatnonzero(bad.reshape(len(a), -1).any(axis=1))
        raise _err(source, key, f"{len(rows)} sample(s) with NaN or inf (first at sample {rows[0]})")
    return a


def sample_rate_from_time(t, source: str, field: str) -> float:
    """The sample rate (Hz) of time stamps ``t`` (s), which must be increasing and uniform.

    Raises :class:`SessionError` naming ``source`` and ``field`` for fewer than two stamps,
    repeated or decreasing stamps (duplicated samples) and steps more than half a step off the
    median (dropped samples or irregular sampling), each with the first sample where it happens.
    """
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if len(t) < 2:
        raise _err(source, field, f"only {len(t)} time stamp(s)")
    if not np.all(np.isfinite(t)):
        raise _err(source, field, f"NaN or inf time stamp (first at sample {int(np.flatnonzero(~np.isfinite(t))[0])})")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0])
        what = "repeated (duplicated sample?)" if dt[i] == 0 else "going backwards"
        raise _err(source, field, f"time stamps not increasing: {what} at sample {i + 1}")
    step = float(np.median(dt))
    off = np.abs(dt - step) > 0.5 * step
    if np.any(off):
        i = int(np.flatnonzero(off)[0])
        missing = int(round(dt[i] / step)) - 1
        hint = f"about {missing} sample(s) missing" if missing >= 1 else "irregular sampling"
        raise _err(source, field, f"step {dt[i]:.6g} s at sample {i + 1} (typical {step:.6g} s): {hint}")
    return 1.0 / step


def quat_step_angles(quat: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between consecutive unit quaternions, ``2 acos |q_k . q_{k+1}|`` (either sign), (N-1,)."""
    q = np.asarray(quat, np.float64)
    q = q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12)
    return 2.0 * np.arccos(np.clip(np.abs(np.sum(q[1:] * q[:-1], axis=1)), 0.0, 1.0))


def orientation_jumps(quat: np.ndarray, gyr: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples where the orientation turns by more than the gyroscope says, and by how much.

    The step between consecutive unit quaternions (scalar-first) is :func:`quat_step_angles`; the gyroscope's turn over the sample is at most about
    ``max(|w_k|, |w_{k+1}|) / fs``. A step that exceeds it by more than :data:`QUAT_JUMP_DEG` is a
    jump (a vendor filter's reset, a heading snap). Returns the sample indices ``k + 1`` and the
    excess in degrees.
    """
    rate = np.linalg.norm(gyr, axis=1)
    excess = np.degrees(quat_step_angles(quat) - np.maximum(rate[:-1], rate[1:]) / fs)
    k = np.flatnonzero(excess > QUAT_JUMP_DEG)
    return k + 1, excess[k]


def _window(d: Mapping[str, Any], key: str, source: str, n: int, fs: float, min_s: float) -> np.ndarray:
    if key not in d:
        raise _err(source, key, "missing (required): give [start, stop) sample indices")
    w = np.asarray(d[key])
    if w.shape != (2,):
        raise _err(source, key, f"shape {w.shape}, expected (2,) [start, stop)")
    if not np.all(np.isfinite(w.astype(float))) or np.any(w != np.round(w)):
        raise _err(source, key, f"{w.tolist()} are not integer sample indices")
    w = w.astype(np.int64)
    if not (0 <= w[0] < w[1] <= n):
        raise _err(source, key, f"window {w.tolist()} out of range for {n} samples")
    if (w[1] - w[0]) < min_s * fs:
        raise _err(source, key, f"window {w.tolist()} is {(w[1] - w[0]) / fs:.2f} s long; at least {min_s} s needed")
    return w


def validate_session(d: Mapping[str, Any], source: str = "<session>", require_quat: bool = False) -> Session:
    """Check a session dictionary against the contract and return a :class:`Session`.

    Raises :class:`SessionError` naming ``source``, the field and the problem for: missing or
    misshaped keys, lengths that disagree, NaN or inf samples, a gyro that looks like deg/s, an
    accelerometer that looks like g, quaternions far from unit norm, and calibration windows out of
    range or too short, and (where the session has time stamps ``t``) duplicated or dropped samples
    and a sample rate that disagrees with ``fs``. Quaternions near unit norm are renormalised;
    their sign is irrelevant; jumps of the orientation that the gyroscope does not show
    (:func:`orientation_jumps`) are used as given, with a warning.
    """
    if "fs" not in d:
        raise _err(source, "fs", "missing (required): the sample rate in Hz")
    try:
        fs = float(np.asarray(d["fs"]).reshape(()))
    except (TypeError, ValueError) as e:
        raise _err(source, "fs", f"must be a scalar sample rate in Hz ({e})") from e
    if not np.isfinite(fs) or fs <= 0:
        raise _err(source, "fs", f"sample rate must be positive and finite, got {fs}")

    arrays: dict[str, np.ndarray | None] = {}
    for seg in _SEGMENTS:
        arrays[f"{seg}_gyr"] = _array(d, f"{seg}_gyr", source, (3,), True)
        arrays[f"{seg}_acc"] = _array(d, f"{seg}_acc", source, (3,), True)
        arrays[f"{seg}_quat"] = _array(d, f"{seg}_quat", source, (4,), require_quat)
        arrays[f"{seg}_mag"] = _array(d, f"{seg}_mag", source, (3,), False)
    arrays["truth_deg"] = _array(d, "truth_deg", source, (3,), False)

    n = len(arrays["thigh_gyr"])
    for k, a in arrays.items():
        if a is not None and len(a) != n:
            raise _err(source, k, f"{len(a)} samples, but thigh_gyr has {n}")
    if n < 2:
        raise _err(source, "thigh_gyr", f"only {n} sample(s)")
    if d.get("t") is not None:
        t = np.asarray(d["t"])
        if t.shape != (n,):
            raise _err(source, "t", f"shape {t.shape}, expected ({n},) like thigh_gyr")
        fs_t = sample_rate_from_time(t, source, "t")
        if abs(fs_t - fs) > 0.01 * fs:
            raise _err(source, "t", f"time stamps step at {fs_t:.4g} Hz but fs is {fs:g} Hz")

    for seg in _SEGMENTS:
        k = f"{seg}_gyr"
        rate = np.linalg.norm(arrays[k], axis=1)
        p = float(np.percentile(rate, 99.9))
        if p > MAX_PLAUSIBLE_RATE:
            raise _err(source, k, f"angular rates up to {p:.0f} look like deg/s; kneejax expects rad/s")
        k = f"{seg}_acc"
        med = float(np.median(np.linalg.norm(arrays[k], axis=1)))
        if med < 0.3 * units.G:
            raise _err(source, k, f"median magnitude {med:.3g} looks like units of g; kneejax expects m/s^2")
        if med > 3.0 * units.G:
            raise _err(source, k, f"median magnitude {med:.3g} is not plausible for m/s^2")
        k = f"{seg}_quat"
        q = arrays[k]
        if q is not None:
            norm = np.linalg.norm(q, axis=1)
            off = np.abs(norm - 1.0) > QUAT_NORM_TOL
            if off.any():
                i = int(np.flatnonzero(off)[0])
                raise _err(source, k, f"{int(off.sum())} quaternion(s) far from unit norm (first at sample {i}, norm {norm[i]:.3g})")
            arrays[k] = q / norm[:, None]
            at, size = orientation_jumps(arrays[k], arrays[f"{seg}_gyr"], fs)
            if len(at):
                warnings.warn(
                    f"{source}: field '{k}': the orientation jumps at {len(at)} sample(s) (first at sample {at[0]}, "
                    f"up to {size.max():.0f} deg more than the gyroscope turns; a filter reset?): used as given, the "
                    "correction re-aligns the world frames at the next hinge update, angles in between may be off",
                    stacklevel=2,
                )

    still = _window(d, "still", source, n, fs, MIN_STILL_S)
    hinge = _window(d, "hinge_cal", source, n, fs, MIN_HINGE_S)
    for seg in _SEGMENTS:
        k = f"{seg}_acc"
        a_still = np.linalg.norm(arrays[k][still[0] : still[1]], axis=1)
        if abs(np.mean(a_still) - units.G) > 0.15 * units.G:
            raise _err(source, "still", f"{k} averages {np.mean(a_still):.2f} m/s^2 in the still window, not about 9.81: the window is not a still period")

    trials = None
    if "trials" in d and d["trials"] is not None:
        trials = np.asarray(d["trials"])
        if trials.ndim != 2 or trials.shape[1] != 2:
            raise _err(source, "trials", f"shape {trials.shape}, expected (K,2)")
        if np.any(trials != np.round(trials)):
            raise _err(source, "trials", "not integer sample indices")
        trials = trials.astype(np.int64)
        bad = ~((trials[:, 0] >= 0) & (trials[:, 0] < trials[:, 1]) & (trials[:, 1] <= n))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise _err(source, "trials", f"window {i} {trials[i].tolist()} out of range for {n} samples")

    return Session(
        fs=fs,
        still=still,
        hinge_cal=hinge,
        trials=trials,
        source=source,
        **arrays,
    )


def read_npz(path: str | os.PathLike) -> dict[str, Any]:
    """A session NPZ as a dictionary (not yet validated); unreadable files raise :class:`SessionError`."""
    path = os.fspath(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise SessionError(f"{path}: file not found") from None
    except Exception as e:  # zipfile.BadZipFile, ValueError, OSError, pickle refusal, ...
        raise SessionError(f"{path}: not a readable NPZ session file ({type(e).__name__}: {e})") from None


def load_session(path: str | os.PathLike, require_quat: bool = False) -> Session:
    """Read and validate a session NPZ file (see the module docstring for the contract).

    Sessions without ``thigh_quat`` / ``shank_quat`` are accepted (``require_quat=False``): the
    estimator then computes orientations with :func:`kneejax.orientation.estimate_orientation`.
    """
    path = os.fspath(path)
    return validate_session(read_npz(path), source=path, require_quat=require_quat)


def session_files(paths) -> list[str]:
    """Session NPZ files from paths that are files or folders (a folder's ``*.npz``, sorted)."""
    files = []
    for p in paths:
        p = os.fspath(p)
        if os.path.isdir(p):
            files += sorted(os.path.join(p, f) for f in os.listdir(p) if f.endswith(".npz"))
        else:
            files.append(p)
    return files


def atomic_write(path: str | os.PathLike, write, binary: bool = False) -> None:
    """Write a file atomically: ``write(fileobj)`` into a temporary file beside ``path``, then rename.

    Either the complete new file is at ``path`` afterwards or nothing changed. The file gets the
    usual permissions (``0666`` less the umask; ``mkstemp`` alone would leave ``0600``).
    """
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.basename(path), dir=d)
    try:
        with os.fdopen(fd, "wb" if binary else "w") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
