"""CSV (or TSV, text) recordings: one row per sample, a header row, a column mapping and unit options."""

from __future__ import annotations

import csv
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..session import SessionError, sample_rate_from_time
from ._common import ACC_UNITS, GYR_UNITS, QUAT_ORDERS, TIME_UNITS, XYZ, choice, err, reorder_quat

#: the CSV columns :func:`read_csv` looks for when no mapping is given: ``t`` (or ``fs=``),
#: ``thigh_gyr_x`` ... ``shank_acc_z``, optional ``*_mag_*`` and ``*_quat_w/x/y/z``
CSV_DEFAULT_COLUMNS: dict[str, list[str]] = {
    **{f"{seg}_{k}": [f"{seg}_{k}_{a}" for a in XYZ] for seg in ("thigh", "shank") for k in ("gyr", "acc", "mag")},
    **{f"{seg}_quat": [f"{seg}_quat_{a}" for a in "wxyz"] for seg in ("thigh", "shank")},
    "t": ["t"],
}
_REQUIRED = ("thigh_gyr", "shank_gyr", "thigh_acc", "shank_acc")


def read_csv(
    path: str | os.PathLike,
    columns: Any = None,  # a mapping of fields to column names; anything else is a clear error below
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
    g_scale = choice(path, "gyr_unit", gyr_unit, GYR_UNITS)
    a_scale = choice(path, "acc_unit", acc_unit, ACC_UNITS)
    order = choice(path, "quat_order", quat_order, QUAT_ORDERS)
    t_scale = choice(path, "time_unit", time_unit, TIME_UNITS)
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
        raise err(path, "columns", f"a mapping {{session field: column name(s)}} is needed, got {type(columns).__name__}")
    for k, v in (columns or {}).items():
        if k not in mapping:
            raise err(path, k, f"not a session field a CSV column can map to; choose from {', '.join(mapping)}")
        names = [v] if isinstance(v, str) else v
        if not isinstance(names, (list, tuple)) or not all(isinstance(c, str) for c in names):
            raise err(path, k, f"column names must be a string or a list of strings, got {v!r}")
        mapping[k] = list(names)
    for k, names in mapping.items():
        want = 1 if k == "t" else (4 if k.endswith("quat") else 3)
        if len(names) != want:
            raise err(path, k, f"{len(names)} column name(s) given, {want} needed")

    def column(name: str, field: str) -> np.ndarray:
        j = index[name]
        out = np.empty(len(rows) - 1)
        for r, row in enumerate(rows[1:]):
            try:
                out[r] = float(row[j])
            except (ValueError, IndexError):
                cell = row[j] if j < len(row) else "<missing>"
                raise err(path, field, f"column '{name}', data row {r + 1} (line {r + 2}): {cell!r} is not a number") from None
        return out

    d: dict[str, Any] = {}
    for k, names in mapping.items():
        present = [n in index for n in names]
        if not all(present):
            if k in _REQUIRED or (any(present) and k != "t"):
                missing = [n for n, p in zip(names, present) if not p]
                raise err(path, k, f"column(s) {', '.join(repr(m) for m in missing)} not in the header ({', '.join(header)})")
            continue
        a = np.column_stack([column(n, k) for n in names])
        if k == "t":
            d["t"] = a[:, 0] * t_scale
        elif k.endswith("gyr"):
            d[k] = a * g_scale
        elif k.endswith("acc"):
            d[k] = a * a_scale
        elif k.endswith("quat"):
            d[k] = reorder_quat(a, order)
        else:
            d[k] = a
    t = d.get("t")  # kept: with fs given, validate_session checks the stamps against it
    if fs is not None:
        if not (np.isfinite(fs) and fs > 0):
            raise err(path, "fs", f"sample rate must be positive, got {fs}")
        d["fs"] = float(fs)
    elif t is not None:
        d["fs"] = sample_rate_from_time(t, path, f"t (column '{mapping['t'][0]}')")
    else:
        raise err(path, "fs", f"no time column '{mapping['t'][0]}' and no sample rate given (fs=... / --fs)")
    return d
