"""Readers: recordings from real sensors, each returned as a session dictionary (the NPZ contract).

Every reader returns a plain ``dict`` in the contract of ``docs/CONVENTIONS.md`` (SI units,
scalar-first sensor -> world quaternions), without ``still`` / ``hinge_cal`` unless the file has
them; :func:`load_recording` then fills missing windows (:mod:`kneejax.windows`) and validates
(:func:`kneejax.validate_session`). Problems raise :class:`~kneejax.SessionError` naming the
file, the field and the problem.

* :func:`read_apdm` -- APDM Opal HDF5 (``.h5``), the paper's sensors: ``Sensors/<id>/Accelerometer``
  (m/s^2), ``Gyroscope`` (rad/s), ``Magnetometer`` (uT), ``Time`` (microseconds), the label in
  ``Sensors/<id>/Configuration`` attribute ``Label 0``; orientation (scalar-first, sensor -> world)
  in ``Processed/<id>/Orientation`` or ``Sensors/<id>/Orientation``. Thigh and shank are chosen by
  label or id. Needs ``h5py`` (``pip install kneejax[apdm]``).
* :func:`read_csv` -- one row per sample, a header row, a column mapping and unit options.
* :func:`read_qmt_mat` -- the ``.mat`` layout of qmt's full-body example (segments such as
  ``upper_leg_left`` with ``acc``, ``gyr``, ``quat``; time ``t`` in s).
* ``.npz`` files are read as session files as they are.
"""

from __future__ import annotations

import csv
import os
from typing import Any, Mapping, Sequence

import numpy as np

from . import units
from .session import Session, SessionError, check_signals, numeric_array, read_npz, sample_rate, sample_rate_from_time, validate_session

__all__ = [
    "CSV_DEFAULT_COLUMNS",
    "FORMATS",
    "detect_format",
    "load_recording",
    "load_recording_dict",
    "read_apdm",
    "read_csv",
    "read_npz",
    "read_qmt_mat",
    "read_recording",
    "with_estimated_orientation",
]

FORMATS = ("auto", "npz", "apdm", "csv", "qmt")
GYR_UNITS = {"rad/s": 1.0, "deg/s": units.DEG}
ACC_UNITS = {"m/s^2": 1.0, "m/s2": 1.0, "g": units.G}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
QUAT_ORDERS = ("wxyz", "xyzw")
#: file name endings of each format (:func:`detect_format`)
EXTENSIONS = {"npz": (".npz",), "apdm": (".h5", ".hdf5", ".hdf"), "csv": (".csv", ".tsv", ".txt"), "qmt": (".mat",)}
_XYZ = ("x", "y", "z")

#: the CSV columns :func:`read_csv` looks for when no mapping is given: ``t`` (or ``fs=``),
#: ``thigh_gyr_x`` ... ``shank_acc_z``, optional ``*_mag_*`` and ``*_quat_w/x/y/z``
CSV_DEFAULT_COLUMNS: dict[str, list[str]] = {
    **{f"{seg}_{k}": [f"{seg}_{k}_{a}" for a in _XYZ] for seg in ("thigh", "shank") for k in ("gyr", "acc", "mag")},
    **{f"{seg}_quat": [f"{seg}_quat_{a}" for a in "wxyz"] for seg in ("thigh", "shank")},
    "t": ["t"],
}
_REQUIRED = ("thigh_gyr", "shank_gyr", "thigh_acc", "shank_acc")


def _err(source, field, problem) -> SessionError:
    return SessionError(f"{source}: field '{field}': {problem}")


def _choice(source, field, value, allowed):
    if value not in allowed:
        raise _err(source, field, f"unknown option {value!r}; choose one of {', '.join(allowed)}")
    return allowed[value] if isinstance(allowed, dict) else value


def _reorder_quat(q: np.ndarray, order: str) -> np.ndarray:
    return q if order == "wxyz" else q[:, [3, 0, 1, 2]]


# --------------------------------------------------------------------------- NPZ
# --------------------------------------------------------------------------- APDM Opal HDF5
def _h5py(path):
    try:
        import h5py
    except ImportError:
        raise SessionError(f"{path}: reading APDM HDF5 files needs h5py: pip install 'kneejax[apdm]' (or pip install h5py)") from None
    return h5py


def _attr_str(v) -> str:
    if isinstance(v, bytes):
        v = v.decode("utf-8", "replace")
    elif isinstance(v, np.ndarray):
        v = v.reshape(-1)[0] if v.size else ""
        return _attr_str(v)
    return str(v).replace("\x00", "").strip()


def apdm_sensors(path: str | os.PathLike) -> dict[str, str]:
    """``{sensor id: label}`` of an APDM file (label ``""`` where none is stored)."""
    path = os.fspath(path)
    h5py = _h5py(path)
    try:
        f = h5py.File(path, "r")
    except FileNotFoundError:
        raise SessionError(f"{path}: file not found") from None
    except OSError as e:
        raise SessionError(f"{path}: not a readable HDF5 file ({e})") from None
    with f:
        if "Sensors" not in f:
            raise _err(path, "Sensors", "missing: not an APDM Opal file (no group 'Sensors')")
        out = {}
        for sid, g in f["Sensors"].items():
            label = ""
            if "Configuration" in g and "Label 0" in g["Configuration"].attrs:
                label = _attr_str(g["Configuration"].attrs["Label 0"])
            elif "Label 0" in g.attrs:
                label = _attr_str(g.attrs["Label 0"])
            out[str(sid)] = label
        return out


def _pick_sensor(sensors: dict[str, str], want: str, role: str, path: str) -> str:
    listing = ", ".join(f"{sid} ({lab or 'no label'})" for sid, lab in sensors.items())
    if want in sensors:
        return want
    hits = [sid for sid, lab in sensors.items() if lab.lower() == want.lower()]
    if not hits:
        hits = [sid for sid, lab in sensors.items() if lab and want.lower() in lab.lower()]
    if len(hits) == 1:
        return hits[0]
    if not hits:
        raise _err(path, f"Sensors ({role})", f"no sensor with id or label {want!r}; the file has: {listing}")
    raise _err(path, f"Sensors ({role})", f"{want!r} matches several sensors ({', '.join(hits)}); give the id. The file has: {listing}")


def read_apdm(path: str | os.PathLike, thigh: str, shank: str) -> dict[str, Any]:
    """Thigh and shank IMUs of an APDM Opal HDF5 file, as a session dictionary.

    Args:
        path: the ``.h5`` file.
        thigh, shank: sensor id (the group name under ``Sensors``) or label (``Label 0``; exact,
            case-insensitive, else a unique substring such as ``"Right Thigh"`` / ``"thigh"``).

    Time stamps (microseconds) set ``fs``; when the two sensors' stamps differ, only the samples
    they share are kept. Orientation quaternions (scalar-first, sensor -> world, as APDM stores
    them) come from ``Processed/<id>/Orientation`` or ``Sensors/<id>/Orientation`` when present.
    """
    path = os.fspath(path)
    sensors = apdm_sensors(path)
    ids = {"thigh": _pick_sensor(sensors, thigh, "thigh", path), "shank": _pick_sensor(sensors, shank, "shank", path)}
    if ids["thigh"] == ids["shank"]:
        raise _err(path, "Sensors", f"thigh and shank are the same sensor ({ids['thigh']})")
    h5py = _h5py(path)
    raw: dict[str, dict[str, np.ndarray]] = {}
    with h5py.File(path, "r") as f:
        for seg, sid in ids.items():
            g = f["Sensors"][sid]
            r = {}
            for key, name, need in (("acc", "Accelerometer", True), ("gyr", "Gyroscope", True), ("mag", "Magnetometer", False), ("time", "Time", True)):
                if name in g:
                    r[key] = np.asarray(g[name][()])
                elif need:
                    raise _err(path, f"Sensors/{sid}/{name}", f"missing ({seg} sensor)")
            for grp in ("Processed", "Sensors"):
                if grp in f and sid in f[grp] and "Orientation" in f[grp][sid]:
                    r["quat"] = np.asarray(f[grp][sid]["Orientation"][()])
                    r["quat_field"] = f"{grp}/{sid}/Orientation"
                    break
            raw[seg] = r
    # align on shared time stamps
    t_t, t_s = (np.asarray(raw[s]["time"], dtype=np.int64).reshape(-1) for s in ("thigh", "shank"))
    if len(t_t) == len(t_s) and np.array_equal(t_t, t_s):
        keep = {"thigh": slice(None), "shank": slice(None)}
        t = t_t
    else:
        t, i_t, i_s = np.intersect1d(t_t, t_s, assume_unique=True, return_indices=True)
        if len(t) < 2:
            raise _err(path, f"Sensors/{ids['shank']}/Time", f"no time stamps shared with the thigh sensor {ids['thigh']}: not recorded together")
        keep = {"thigh": i_t, "shank": i_s}
    out: dict[str, Any] = {"fs": sample_rate_from_time((t - t[0]) * 1e-6, path, f"Sensors/{ids['thigh']}/Time")}
    for seg, sid in ids.items():
        r = raw[seg]
        for key, name in (("acc", "Accelerometer"), ("gyr", "Gyroscope"), ("mag", "Magnetometer")):
            if key not in r:
                continue
            a = np.asarray(r[key], dtype=np.float64)
            if a.ndim != 2 or a.shape[1] != 3:
                raise _err(path, f"Sensors/{sid}/{name}", f"shape {a.shape}, expected (N,3)")
            if len(a) != len(raw[seg]["time"]):
                raise _err(path, f"Sensors/{sid}/{name}", f"{len(a)} samples but {len(raw[seg]['time'])} time stamps")
            out[f"{seg}_{key}"] = a[keep[seg]]
        if "quat" in r:
            q = np.asarray(r["quat"], dtype=np.float64)
            if q.ndim != 2 or q.shape[1] != 4 or len(q) != len(raw[seg]["time"]):
                raise _err(path, r["quat_field"], f"shape {q.shape}, expected ({len(raw[seg]['time'])},4)")
            out[f"{seg}_quat"] = q[keep[seg]]
    out["apdm_ids"] = np.array([ids["thigh"], ids["shank"]])
    return out


# --------------------------------------------------------------------------- CSV
def read_csv(
    path: str | os.PathLike,
    columns: Mapping[str, Sequence[str] | str] | None = None,
    *,
    fs: float | None = None,
    gyr_unit: str = "rad/s",
    acc_unit: str = "m/s^2",
    quat_order: str = "wxyz",
    time_unit: str = "s",
    delimiter: str | None = None,
) -> dict[str, Any]:
    """A CSV file with a header row, one row per sample, as a session dictionary.

    Args:
        columns: contract key -> column names, e.g. ``{"thigh_gyr": ["gx1", "gy1", "gz1"], ...,
            "thigh_quat": [...4 names...], "t": "time"}``; keys not given fall back to
            :data:`CSV_DEFAULT_COLUMNS` (``thigh_gyr_x`` ...). Gyro and acc of both IMUs are
            required, magnetometer and quaternions optional (taken when all their columns exist).
        fs: sample rate in Hz; without it the time column sets it.
        gyr_unit: ``"rad/s"`` or ``"deg/s"``. acc_unit: ``"m/s^2"`` or ``"g"``.
        quat_order: ``"wxyz"`` (scalar first) or ``"xyzw"`` (scalar last); quaternions map sensor
            -> world either way.
        time_unit: ``"s"``, ``"ms"`` or ``"us"``.
        delimiter: column separator; sniffed (``,`` ``;`` tab) when ``None``.
    """
    path = os.fspath(path)
    g_scale = _choice(path, "gyr_unit", gyr_unit, GYR_UNITS)
    a_scale = _choice(path, "acc_unit", acc_unit, ACC_UNITS)
    order = _choice(path, "quat_order", quat_order, QUAT_ORDERS)
    t_scale = _choice(path, "time_unit", time_unit, TIME_UNITS)
    try:
        with open(path, newline="") as fh:
            text = fh.read()
    except FileNotFoundError:
        raise SessionError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SessionError(f"{path}: not a readable text file ({e})") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if len(lines) < 2:
        raise SessionError(f"{path}: a header row and at least one data row are needed")
    if delimiter is None:
        head = lines[0]
        delimiter = max((",", ";", "\t"), key=head.count)
    rows = list(csv.reader(lines, delimiter=delimiter))
    header = [h.strip() for h in rows[0]]
    index = {h: i for i, h in enumerate(header)}
    mapping = dict(CSV_DEFAULT_COLUMNS)
    if not isinstance(columns or {}, Mapping):
        raise _err(path, "columns", f"a mapping {{session field: column name(s)}} is needed, got {type(columns).__name__}")
    for k, v in (columns or {}).items():
        if k not in mapping:
            raise _err(path, k, f"not a session field a CSV column can map to; choose from {', '.join(mapping)}")
        names = [v] if isinstance(v, str) else v
        if not isinstance(names, (list, tuple)) or not all(isinstance(c, str) for c in names):
            raise _err(path, k, f"column names must be a string or a list of strings, got {v!r}")
        mapping[k] = list(names)
    for k, names in mapping.items():
        want = 1 if k == "t" else (4 if k.endswith("quat") else 3)
        if len(names) != want:
            raise _err(path, k, f"{len(names)} column name(s) given, {want} needed")

    def column(name: str, field: str) -> np.ndarray:
        j = index[name]
        out = np.empty(len(rows) - 1)
        for r, row in enumerate(rows[1:]):
            try:
                out[r] = float(row[j])
            except (ValueError, IndexError):
                cell = row[j] if j < len(row) else "<missing>"
                raise _err(path, field, f"column '{name}', data row {r + 1} (line {r + 2}): {cell!r} is not a number") from None
        return out

    d: dict[str, Any] = {}
    for k, names in mapping.items():
        present = [n in index for n in names]
        if not all(present):
            if k in _REQUIRED or (any(present) and k != "t"):
                missing = [n for n, p in zip(names, present) if not p]
                raise _err(path, k, f"column(s) {', '.join(repr(m) for m in missing)} not in the header ({', '.join(header)})")
            continue
        a = np.column_stack([column(n, k) for n in names])
        if k == "t":
            d["t"] = a[:, 0] * t_scale
        elif k.endswith("gyr"):
            d[k] = a * g_scale
        elif k.endswith("acc"):
            d[k] = a * a_scale
        elif k.endswith("quat"):
            d[k] = _reorder_quat(a, order)
        else:
            d[k] = a
    t = d.get("t")  # kept: with fs given, validate_session checks the stamps against it
    if fs is not None:
        if not (np.isfinite(fs) and fs > 0):
            raise _err(path, "fs", f"sample rate must be positive, got {fs}")
        d["fs"] = float(fs)
    elif t is not None:
        d["fs"] = sample_rate_from_time(t, path, f"t (column '{mapping['t'][0]}')")
    else:
        raise _err(path, "fs", f"no time column '{mapping['t'][0]}' and no sample rate given (fs=... / --fs)")
    return d


# --------------------------------------------------------------------------- qmt .mat
def read_qmt_mat(
    path: str | os.PathLike, side: str = "left", thigh: str | None = None, shank: str | None = None
) -> dict[str, Any]:
    """A knee of qmt's full-body example recording (``.mat``), as a session dictionary.

    Args:
        side: ``"left"`` or ``"right"``: segments ``upper_leg_<side>`` and ``lower_leg_<side>``.
        thigh, shank: other segment names instead (e.g. for a differently named recording).

    Each segment holds ``acc`` (m/s^2), ``gyr`` (rad/s) and ``quat`` (w, x, y, z; sensor -> the
    recording's world, 6D, no magnetometer); ``t`` (s) sets ``fs``.
    """
    path = os.fspath(path)
    try:
        import scipy.io
    except ImportError:
        raise SessionError(f"{path}: reading .mat files needs scipy (pip install scipy)") from None
    if side not in ("left", "right"):
        raise _err(path, "side", f"{side!r}: choose left or right")
    thigh = thigh or f"upper_leg_{side}"
    shank = shank or f"lower_leg_{side}"
    try:
        m = scipy.io.loadmat(path, simplify_cells=True)
    except FileNotFoundError:
        raise SessionError(f"{path}: file not found") from None
    except Exception as e:
        raise SessionError(f"{path}: not a readable MATLAB file ({type(e).__name__}: {e})") from None
    segments = sorted(k for k, v in m.items() if isinstance(v, dict) and not k.startswith("__"))
    if "t" not in m:
        raise _err(path, "t", "missing: the time vector in seconds")
    out: dict[str, Any] = {"fs": sample_rate_from_time(m["t"], path, "t")}
    for role, name in (("thigh", thigh), ("shank", shank)):
        if name not in m or not isinstance(m[name], dict):
            raise _err(path, name, f"no such segment ({role}); the file has: {', '.join(segments)}")
        for key, need in (("gyr", True), ("acc", True), ("quat", False), ("mag", False)):
            if key in m[name]:
                out[f"{role}_{key}"] = numeric_array(m[name][key], path, f"{name}.{key}")
            elif need:
                raise _err(path, f"{name}.{key}", "missing")
    return out


# --------------------------------------------------------------------------- dispatch
def detect_format(path: str | os.PathLike) -> str:
    """``npz``, ``apdm``, ``csv`` or ``qmt`` from the file name (and the HDF5 signature)."""
    p = os.fspath(path).lower()
    for fmt, ext in EXTENSIONS.items():
        if p.endswith(ext):
            return fmt
    try:
        with open(path, "rb") as fh:
            sig = fh.read(8)
    except OSError:
        raise SessionError(f"{os.fspath(path)}: file not found") from None
    if sig == b"\x89HDF\r\n\x1a\n":
        return "apdm"
    if sig[:2] == b"PK":
        return "npz"
    raise SessionError(f"{os.fspath(path)}: cannot tell the format from the name; give one of {', '.join(FORMATS[1:])}")


def read_recording(path: str | os.PathLike, format: str = "auto", **options) -> dict[str, Any]:
    """Any supported recording as a session dictionary (see the module docstring).

    ``options`` go to the reader: ``thigh=``/``shank=`` (APDM, qmt), ``side=`` (qmt), ``columns=``,
    ``fs=``, ``gyr_unit=``, ``acc_unit=``, ``quat_order=``, ``time_unit=`` (CSV). Options that
    are ``None`` are dropped.
    """
    fmt = detect_format(path) if format == "auto" else format
    options = {k: v for k, v in options.items() if v is not None}
    readers = {"npz": read_npz, "apdm": read_apdm, "csv": read_csv, "qmt": read_qmt_mat}
    if fmt not in readers:
        raise SessionError(f"{os.fspath(path)}: unknown format {format!r}; choose one of {', '.join(FORMATS)}")
    if fmt == "apdm" and not ("thigh" in options and "shank" in options):
        raise SessionError(f"{os.fspath(path)}: APDM file: name the thigh and shank sensors (label or id): --thigh ... --shank ...; it has: "
                           + ", ".join(f"{k} ({v or 'no label'})" for k, v in apdm_sensors(path).items()))
    try:
        return readers[fmt](path, **options)
    except TypeError as e:  # an option that reader does not take
        raise SessionError(f"{os.fspath(path)}: option not understood by the {fmt} reader ({e})") from None


def with_estimated_orientation(d: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of ``d`` whose ``thigh_quat`` / ``shank_quat`` come from :mod:`kneejax.orientation` (6D).

    For recordings without orientation, or whose quaternions do not describe the IMU frames (the
    qmt example's, see docs/real_data.md).
    """
    from .orientation import estimate_pair

    out = dict(d)
    out["thigh_quat"], out["shank_quat"] = estimate_pair(
        np.asarray(d["thigh_gyr"]), np.asarray(d["shank_gyr"]), np.asarray(d["thigh_acc"]), np.asarray(d["shank_acc"]),
        sample_rate(d, "<recording>"),
    )
    return out


def load_recording_dict(
    d: Mapping[str, Any],
    source: str | os.PathLike = "<recording>",
    *,
    still: tuple[int, int] | None = None,
    hinge_cal: tuple[int, int] | None = None,
    detect: bool = True,
    orientation: str = "file",
    require_quat: bool = True,
):
    """A session dictionary from a reader -> ``(Session, WindowReport or None)``.

    ``orientation``: ``"file"`` keeps the recording's quaternions; ``"estimate"`` replaces them
    with :func:`with_estimated_orientation` (also used when the file has none and
    ``require_quat``). ``still`` /
    ``hinge_cal``: ``[start, stop)`` samples given by hand (they override the file's). Missing
    windows are detected when ``detect`` (:func:`kneejax.windows.fill_windows`).
    """
    from .windows import fill_windows

    source = os.fspath(source)
    _choice(source, "orientation", orientation, ("file", "estimate"))
    check_signals(d, source)  # before the orientation filter or the window detection compute with the arrays
    if orientation == "estimate" or (require_quat and ("thigh_quat" not in d or "shank_quat" not in d)):
        d = with_estimated_orientation(d)
    report = None
    if detect:
        d, report = fill_windows(d, still=still, hinge_cal=hinge_cal, source=source)
    else:
        d = dict(d)
        if still is not None:
            d["still"] = np.asarray(still)
        if hinge_cal is not None:
            d["hinge_cal"] = np.asarray(hinge_cal)
    session: Session = validate_session(d, source=source, require_quat=require_quat)
    return session, report


def load_recording(
    path: str | os.PathLike,
    format: str = "auto",
    *,
    still: tuple[int, int] | None = None,
    hinge_cal: tuple[int, int] | None = None,
    detect: bool = True,
    orientation: str = "file",
    require_quat: bool = True,
    **options,
):
    """Read (:func:`read_recording`), fill missing windows, validate: ``(Session, WindowReport)``.

    See :func:`load_recording_dict` for ``still``, ``hinge_cal``, ``detect`` and ``orientation``.
    """
    d = read_recording(path, format, **options)
    return load_recording_dict(d, path, still=still, hinge_cal=hinge_cal, detect=detect, orientation=orientation, require_quat=require_quat)


# --------------------------------------------------------------------------- command line
def add_reader_arguments(p) -> None:
    """The reader options of ``kneejax estimate`` / ``kneejax plot`` (argparse)."""
    g = p.add_argument_group("input (APDM .h5, CSV, qmt .mat; see docs/real_data.md)")
    g.add_argument("--format", choices=FORMATS, default="auto", help="input format (default: from the file name)")
    g.add_argument("--thigh", help="APDM: thigh sensor label or id; qmt .mat: thigh segment name")
    g.add_argument("--shank", help="APDM: shank sensor label or id; qmt .mat: shank segment name")
    g.add_argument("--side", choices=("left", "right"), help="qmt .mat: which knee (default left)")
    g.add_argument("--columns", help="CSV: JSON file mapping session fields to column names")
    g.add_argument("--fs", type=float, help="CSV: sample rate in Hz (else from the time column)")
    g.add_argument("--gyr-unit", choices=tuple(GYR_UNITS), help="CSV: gyroscope unit (default rad/s)")
    g.add_argument("--acc-unit", choices=("m/s^2", "g"), help="CSV: accelerometer unit (default m/s^2)")
    g.add_argument("--quat-order", choices=QUAT_ORDERS, help="CSV: quaternion component order (default wxyz)")
    g.add_argument("--time-unit", choices=tuple(TIME_UNITS), help="CSV: unit of the time column (default s)")
    g.add_argument("--still", help="still window START:STOP in seconds (default: the file's, else detected)")
    g.add_argument("--hinge", help="hinge_cal window START:STOP in seconds (default: the file's, else detected)")


def _seconds_window(text, fs, source, name):
    """``START:STOP`` in seconds -> ``(start, stop)`` samples at ``fs`` (already checked)."""
    if text is None:
        return None
    try:
        a, b = (float(x) for x in str(text).split(":"))
    except ValueError:
        raise _err(source, name, f"expected START:STOP in seconds, got {text!r}") from None
    if not (np.isfinite(a) and np.isfinite(b)):
        raise _err(source, name, f"expected START:STOP in seconds (finite numbers), got {text!r}")
    return int(round(a * fs)), int(round(b * fs))


def _read_columns(path: str) -> dict:
    """The ``--columns`` JSON file: an object mapping session fields to column name(s)."""
    import json

    try:
        with open(path) as f:
            columns = json.load(f)
    except (OSError, ValueError) as e:
        raise SessionError(f"{path}: not a readable JSON column mapping ({e})") from None
    if not isinstance(columns, dict):
        raise SessionError(f"{path}: the column mapping must be a JSON object {{\"thigh_gyr\": [...], ...}}, got a {type(columns).__name__}")
    return columns


def session_from_args(path: str, args):
    """``(Session, WindowReport or None)`` for ``path`` with the options of :func:`add_reader_arguments`.

    Quaternions are not required here: the command line then applies
    :func:`kneejax.with_orientation` (``--orientation vendor|recompute``); with ``recompute`` the
    file's quaternions are dropped before validation (they are replaced, so they are not checked).
    """
    fmt = detect_format(path) if getattr(args, "format", "auto") == "auto" else args.format
    opts: dict[str, Any] = {}
    if fmt in ("apdm", "qmt"):
        opts.update(thigh=getattr(args, "thigh", None), shank=getattr(args, "shank", None))
    if fmt == "qmt":
        opts["side"] = getattr(args, "side", None)
    if fmt == "csv":
        opts.update(fs=args.fs, gyr_unit=args.gyr_unit, acc_unit=args.acc_unit, quat_order=args.quat_order, time_unit=args.time_unit)
        if args.columns:
            opts["columns"] = _read_columns(args.columns)
    d = read_recording(path, fmt, **opts)
    if getattr(args, "orientation", None) == "recompute":
        d = {k: v for k, v in d.items() if k not in ("thigh_quat", "shank_quat")}
    fs = sample_rate(d, path)
    still = _seconds_window(getattr(args, "still", None), fs, path, "still")
    hinge = _seconds_window(getattr(args, "hinge", None), fs, path, "hinge_cal")
    return load_recording_dict(d, path, still=still, hinge_cal=hinge, require_quat=False)
