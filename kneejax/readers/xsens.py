"""Reader for Xsens MT Manager text exports (``.txt``): one file per sensor.

An export starts with ``//`` header lines (``// Update Rate: 100.0Hz``, device and filter
settings), then a row of column names and one row per packet, tab-separated (``;`` and ``,``
are accepted too). The columns used, in Xsens' units and frames:

=====================================  ===========================================================
``PacketCounter``                      16-bit packet number (wraps from 65535 to 0), required
``Acc_X``, ``Acc_Y``, ``Acc_Z``        specific force, m/s^2, sensor frame, required
``Gyr_X``, ``Gyr_Y``, ``Gyr_Z``        angular rate, rad/s, sensor frame, required
``Mag_X``, ``Mag_Y``, ``Mag_Z``        magnetic field, arbitrary units (a.u., about 1 for the
                                       earth's field), sensor frame, optional
``Quat_q0`` ... ``Quat_q3``            orientation, scalar first, sensor -> the local earth frame
                                       ENU (x east, y north, z up: the z-up world kneejax
                                       expects), optional (kneejax's filter computes it otherwise)
``SampleTimeFine``                     10 kHz time stamps; ignored (the packet counter orders and
                                       pairs the samples), tolerated with NaN
=====================================  ===========================================================

Other columns (``Roll``/``Pitch``/``Yaw``, ``FreeAcc_*``, UTC fields, ...) are ignored. The sample
rate comes from ``// Update Rate: ...Hz`` (or ``fs=``).

The two sensors are paired by packet counter (:func:`pair_by_counter`; the wrap-around is
unwrapped): only the packets both files hold are kept. A packet repeated with the same counter
(exports often begin with one) keeps its first copy, with a note. Missing packets inside the
shared span (rows absent, or NaN in a used column: wireless sensors drop packets) are filled by
linear interpolation when at most ``max_fill`` in a row, again with a note; longer gaps are an
error. Problems raise :class:`~kneejax.SessionError` naming the file, the field and the problem.
"""

from __future__ import annotations

import os
import re
from typing import Any

import numpy as np

from ..session import SessionError
from ._common import err as _err

__all__ = ["COUNTER_WRAP", "XsensExport", "is_xsens_export", "pair_by_counter", "read_xsens", "read_xsens_file", "unwrap_counter"]

#: the packet counter is 16-bit
COUNTER_WRAP = 1 << 16
_BLOCKS = {"acc": ("Acc_X", "Acc_Y", "Acc_Z"), "gyr": ("Gyr_X", "Gyr_Y", "Gyr_Z"), "mag": ("Mag_X", "Mag_Y", "Mag_Z"),
           "quat": ("Quat_q0", "Quat_q1", "Quat_q2", "Quat_q3")}
_REQUIRED = ("acc", "gyr")
_RATE = re.compile(r"^//\s*update\s*rate\s*:\s*([0-9.eE+-]+)\s*hz", re.IGNORECASE)


class XsensExport(dict):
    """One file's contents (a ``dict``): ``counter`` (int64, unwrapped, duplicates removed),
    ``acc``, ``gyr`` and, where present, ``mag``, ``quat`` (float64 arrays, one row per packet),
    ``fs`` (Hz or ``None``), ``notes`` (list of str) and ``path``."""


def unwrap_counter(counter: np.ndarray, wrap: int = COUNTER_WRAP) -> np.ndarray:
    """A wrapping packet counter as a monotone int64 sequence: each step is taken modulo ``wrap``
    (a step of 65535 -> 0 is +1). A step of 0 (a repeated packet) stays 0."""
    c = np.asarray(counter, np.int64)
    if len(c) == 0:
        return c
    return c[0] + np.concatenate([[0], np.cumsum(np.mod(np.diff(c), wrap))])


def is_xsens_export(path: str | os.PathLike) -> bool:
    """Whether ``path`` starts like an MT Manager export: a ``//`` line first, or a header row
    with ``PacketCounter``. ``False`` for files that cannot be read (the reader says why)."""
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as fh:
            for _ in range(64):
                ln = fh.readline()
                if not ln:
                    return False
                if ln.strip():
                    return ln.lstrip().startswith("//") or "PacketCounter" in ln
    except OSError:
        return False
    return False


def _lines(path: str) -> list[str]:
    try:
        with open(path, encoding="utf-8-sig", errors="strict") as fh:
            return fh.read().splitlines()
    except FileNotFoundError:
        raise SessionError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise SessionError(f"{path}: is a directory, not an Xsens export file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SessionError(f"{path}: not a readable text file ({e})") from None


def _number(cell: str) -> float:
    c = cell.strip()
    return float("nan") if c == "" else float(c)


def read_xsens_file(path: str | os.PathLike) -> XsensExport:
    """One MT Manager export file (see the module docstring), before pairing.

    Rows with NaN in a used column are dropped (missing packets, filled when the files are
    paired); repeated packet counters keep their first row.
    """
    path = os.fspath(path)
    lines = _lines(path)
    fs, header_at = None, None
    for i, ln in enumerate(lines):
        s = ln.strip()
        if not s:
            continue
        if s.startswith("//"):
            m = _RATE.match(s)
            if m:
                try:
                    fs = float(m.group(1))
                except ValueError:
                    raise _err(path, "Update Rate", f"{s!r}: not a number of Hz") from None
                if not (np.isfinite(fs) and fs > 0):
                    raise _err(path, "Update Rate", f"{s!r}: the rate must be positive")
            continue
        header_at = i
        break
    if header_at is None:
        raise SessionError(f"{path}: no column header row after the '//' lines: not an MT Manager export")
    head = lines[header_at]
    sep = max(("\t", ";", ","), key=head.count)
    names = [h.strip() for h in head.split(sep)]
    while names and names[-1] == "":  # a trailing separator
        names.pop()
    index = {h: j for j, h in enumerate(names)}
    listing = ", ".join(names)
    if "PacketCounter" not in index:
        raise _err(path, "PacketCounter", f"column missing; the header has: {listing} (export the packet counter in MT Manager)")
    blocks = {}
    for key, cols in _BLOCKS.items():
        present = [c in index for c in cols]
        if all(present):
            blocks[key] = cols
        elif key in _REQUIRED or any(present):
            missing = ", ".join(c for c, p in zip(cols, present) if not p)
            raise _err(path, missing.split(", ")[0], f"column(s) {missing} missing; the header has: {listing}")
    used = ["PacketCounter"] + [c for cols in blocks.values() for c in cols]
    cols_at = [index[c] for c in used]
    rows = [(k, ln) for k, ln in enumerate(lines[header_at + 1 :], start=header_at + 2) if ln.strip() and not ln.lstrip().startswith("//")]
    if not rows:
        raise SessionError(f"{path}: no data rows after the header")
    data = np.empty((len(rows), len(used)))
    for r, (line_no, ln) in enumerate(rows):
        cells = ln.split(sep)
        try:
            data[r] = [_number(cells[j]) for j in cols_at]
        except (ValueError, IndexError):
            for name, j in zip(used, cols_at):
                cell = cells[j] if j < len(cells) else None
                try:
                    _number(cell)
                except (ValueError, TypeError, AttributeError):
                    what = "the row ends before this column" if cell is None else f"{cell.strip()!r} is not a number"
                    raise _err(path, name, f"line {line_no}: {what}") from None
            raise  # pragma: no cover - one of the cells failed above
    counter = data[:, 0]
    bad_counter = ~np.isfinite(counter) | (counter != np.round(counter)) | (counter < 0)
    if bad_counter.any():
        i = int(np.flatnonzero(bad_counter)[0])
        raise _err(path, "PacketCounter", f"line {rows[i][0]}: {counter[i]!r} is not a packet number (a non-negative integer)")
    notes: list[str] = []
    finite = np.isfinite(data[:, 1:]).all(axis=1)
    if not finite.all():
        notes.append(f"{path}: {int((~finite).sum())} packet(s) with NaN in a used column dropped (first at line {rows[int(np.flatnonzero(~finite)[0])][0]})")
    c = unwrap_counter(counter.astype(np.int64))
    # a counter that steps back by less than half the range is out of order, not a wrap
    back = np.flatnonzero(np.mod(np.diff(counter.astype(np.int64)), COUNTER_WRAP) > COUNTER_WRAP // 2)
    if len(back):
        i = int(back[0]) + 1
        raise _err(path, "PacketCounter", f"line {rows[i][0]}: the counter steps back from {int(counter[i - 1])} to {int(counter[i])}: "
                   "rows out of order, or two recordings in one file")
    dup = np.concatenate([[False], np.diff(c) == 0])
    if dup.any():
        first = int(np.flatnonzero(dup)[0])
        notes.append(f"{path}: {int(dup.sum())} repeated packet(s) dropped (packet {int(counter[first])} at line {rows[first][0]}"
                     f"{' and more' if dup.sum() > 1 else ''}; the first copy kept)")
    keep = finite & ~dup
    out = XsensExport(path=path, fs=fs, counter=c[keep], notes=notes)
    j = 1
    for key, cols in blocks.items():
        out[key] = data[keep, j : j + len(cols)]
        j += len(cols)
    if len(out["counter"]) == 0:
        raise SessionError(f"{path}: no usable data rows")
    return out


def pair_by_counter(thigh: XsensExport, shank: XsensExport, max_fill: int = 10) -> tuple[np.ndarray, dict[str, Any], list[str]]:
    """The packets both sensors hold: ``(counter, arrays, notes)``.

    ``arrays`` maps ``thigh_acc``, ``shank_gyr``, ... (and ``*_mag``, ``*_quat`` where both or
    either file has them) to ``(N, 3|4)`` float64 arrays on the shared, gap-free counter range.
    The counters, 16-bit in the files, are unwrapped per file and the shank's placed within half
    a wrap of the thigh's. Packets missing inside the shared range (at most ``max_fill`` in a row)
    are filled by linear interpolation (quaternions: componentwise, sign-aligned, renormalised).
    Raises :class:`SessionError` when the files share no packets, or a longer gap.
    """
    ct, cs = thigh["counter"], shank["counter"]
    cs = cs + COUNTER_WRAP * np.round((ct[0] - cs[0]) / COUNTER_WRAP).astype(np.int64)
    lo, hi = max(ct[0], cs[0]), min(ct[-1], cs[-1])
    src = f"{thigh['path']} and {shank['path']}"

    def span(c):
        return f"{int(c[0] % COUNTER_WRAP)}-{int(c[-1] % COUNTER_WRAP)}"

    if hi < lo:
        raise SessionError(
            f"{src}: field 'PacketCounter': the files share no packets (thigh {span(ct)}, shank {span(cs)}, "
            f"{len(ct)} and {len(cs)} packets): not recorded together?"
        )
    grid = np.arange(lo, hi + 1)
    notes: list[str] = []
    arrays: dict[str, Any] = {}
    for role, exp, c in (("thigh", thigh, ct), ("shank", shank, cs)):
        missing = ~np.isin(grid, c, assume_unique=True)
        if missing.any():
            runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], missing.astype(np.int8), [0]]))).reshape(-1, 2), axis=1)[:, 0]
            if runs.max() > max_fill:
                at = int(grid[np.flatnonzero(missing)[0]])
                raise _err(exp["path"], "PacketCounter",
                           f"{int(runs.max())} packets missing in a row (first missing packet {at % COUNTER_WRAP}; at most {max_fill} are "
                           "filled by interpolation): the recording has a gap")
            notes.append(f"{exp['path']}: {int(missing.sum())} missing packet(s) filled by linear interpolation "
                         f"(at most {int(runs.max())} in a row)")
        for key in ("acc", "gyr", "mag", "quat"):
            if key not in exp:
                continue
            v = exp[key]
            if key == "quat":  # q and -q are one rotation: align signs before interpolating
                flip = np.where(np.sum(v[1:] * v[:-1], axis=1) < 0, -1.0, 1.0)
                v = v * np.concatenate([[1.0], np.cumprod(flip)])[:, None]
            if missing.any():
                v = np.column_stack([np.interp(grid, c, v[:, i]) for i in range(v.shape[1])])
            else:
                v = v[(c >= lo) & (c <= hi)]
            if key == "quat":
                v = v / np.linalg.norm(v, axis=1, keepdims=True)
            arrays[f"{role}_{key}"] = v
    for key in ("mag", "quat"):
        if (f"thigh_{key}" in arrays) != (f"shank_{key}" in arrays):
            has, lacks = ("thigh", "shank") if f"thigh_{key}" in arrays else ("shank", "thigh")
            arrays.pop(f"{has}_{key}")
            notes.append(f"{(shank if lacks == 'shank' else thigh)['path']}: no {_BLOCKS[key][0][:-3]} columns; "
                         f"the {has} sensor's {key} is not used either")
    return grid, arrays, notes


def read_xsens(thigh: str | os.PathLike, shank: str | os.PathLike, *, fs: float | None = None, max_fill: int = 10) -> dict[str, Any]:
    """Thigh and shank MT Manager exports (one file each) as a session dictionary.

    Args:
        thigh, shank: the two ``.txt`` exports.
        fs: sample rate, Hz, for files without ``// Update Rate``; must agree with it otherwise.
        max_fill: longest run of missing packets filled by interpolation (:func:`pair_by_counter`).

    Returns the session contract (SI units; quaternions scalar-first, sensor -> ENU, z up) plus
    ``xsens_counter`` (the shared packet counters, unwrapped) and ``reader_notes`` (what was
    dropped or filled). Errors name the file, the field and the problem: a missing file or
    column, unequal rates, no shared packets.
    """
    paths = {"thigh": os.fspath(thigh), "shank": os.fspath(shank)}
    if os.path.realpath(paths["thigh"]) == os.path.realpath(paths["shank"]):
        raise SessionError(f"{paths['thigh']}: given as both the thigh and the shank file")
    for role, p in paths.items():
        if not os.path.exists(p):
            raise SessionError(f"{p}: file not found (the {role} sensor's export)")
    exports = {role: read_xsens_file(p) for role, p in paths.items()}
    rates = {role: e["fs"] for role, e in exports.items()}
    if fs is not None:
        if not (np.isfinite(fs) and fs > 0):
            raise _err(paths["thigh"], "fs", f"sample rate must be positive, got {fs}")
        for role, r in rates.items():
            if r is not None and abs(r - fs) > 1e-6 * fs:
                raise _err(paths[role], "Update Rate", f"{r:g} Hz in the file, but fs={fs:g} was given")
    else:
        for role, r in rates.items():
            if r is None:
                raise _err(paths[role], "Update Rate", "no '// Update Rate: ...Hz' header line; give the sample rate (fs=... / --fs)")
        fs = rates["thigh"]
        if abs(rates["shank"] - fs) > 1e-6 * fs:
            raise _err(paths["shank"], "Update Rate", f"{rates['shank']:g} Hz, but the thigh file ({paths['thigh']}) has {fs:g} Hz: "
                       "the sensors must be recorded at one rate")
    counter, arrays, notes = pair_by_counter(exports["thigh"], exports["shank"], max_fill=max_fill)
    out: dict[str, Any] = {"fs": float(fs), **arrays, "xsens_counter": counter}
    out["reader_notes"] = exports["thigh"]["notes"] + exports["shank"]["notes"] + notes
    return out
