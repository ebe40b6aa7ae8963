"""Test helper: write a session dictionary as two Xsens MT Manager text exports (one per sensor)."""

from __future__ import annotations

import os

import numpy as np

_HEADER = (
    "// Start Time: Unknown\n"
    "// Update Rate: {fs:.1f}Hz\n"
    "// Filter Profile: human (46.1)\n"
    "// Option Flags: AHS Disabled, ICC Disabled\n"
    "// Firmware Version: 4.0.2\n"
)


def write_xsens_file(
    path: str | os.PathLike,
    d: dict,
    seg: str,
    *,
    counter0: int = 0,
    fs: float | None = None,
    duplicate_first: bool = False,
    mag: bool = True,
    quat: bool = True,
    sample_time_fine: bool = True,
    rows: slice = slice(None),
    drop: tuple[int, ...] = (),
    update_rate_line: bool = True,
    sep: str = "\t",
) -> None:
    """Write ``d``'s ``seg`` (``"thigh"``/``"shank"``) IMU as an MT Manager export.

    ``counter0``: packet counter of the first sample (the counter wraps at 65536). ``fs``: the
    rate written in the header (default ``d["fs"]``). ``duplicate_first``: repeat the first
    packet (as exports often begin). ``mag`` / ``quat`` / ``sample_time_fine``: include those
    columns. ``rows``: the samples written. ``drop``: sample indices left out (lost packets).
    """
    fs_file = float(d["fs"]) if fs is None else fs
    n = len(d[f"{seg}_gyr"])
    idx = np.arange(n)[rows]
    idx = idx[~np.isin(idx, drop)]
    names = ["PacketCounter"] + (["SampleTimeFine"] if sample_time_fine else [])
    cols = [((idx + counter0) % 65536)[:, None].astype(np.float64)]
    fmts = ["%d"]
    if sample_time_fine:
        cols.append(np.round(idx * 1e4 / float(d["fs"]))[:, None] % 2**32)
        fmts.append("%d")
    blocks = [("Acc", "acc", "XYZ"), ("Gyr", "gyr", "XYZ")]
    if mag and f"{seg}_mag" in d:
        blocks.append(("Mag", "mag", "XYZ"))
    if quat and f"{seg}_quat" in d:
        blocks.append(("Quat", "quat", ["q0", "q1", "q2", "q3"]))
    for prefix, key, axes in blocks:
        names += [f"{prefix}_{a}" for a in axes]
        a = np.asarray(d[f"{seg}_{key}"], np.float64)[idx]
        if key == "mag":
            a = a / 50.0  # uT -> a.u. (about 1 for the earth's field)
        cols.append(a)
        fmts += ["%.6f"] * a.shape[1]
    data = np.concatenate(cols, axis=1)
    if duplicate_first:
        data = np.concatenate([data[:1], data], axis=0)
    header = _HEADER.format(fs=fs_file)
    if not update_rate_line:
        header = "".join(ln + "\n" for ln in header.splitlines() if "Update Rate" not in ln)
    with open(path, "w") as fh:
        fh.write(header)
        fh.write(sep.join(names) + "\n")
        np.savetxt(fh, data, fmt=fmts, delimiter=sep)


def write_xsens_pair(directory, d: dict, *, thigh: dict | None = None, shank: dict | None = None, **common) -> tuple[str, str]:
    """Both sensors of ``d`` as ``directory/thigh.txt`` and ``directory/shank.txt`` (options as
    :func:`write_xsens_file`; ``thigh=`` / ``shank=`` hold per-sensor ones); returns the paths."""
    paths = []
    for seg, extra in (("thigh", thigh), ("shank", shank)):
        p = os.path.join(os.fspath(directory), f"{seg}.txt")
        write_xsens_file(p, d, seg, **{**common, **(extra or {})})
        paths.append(p)
    return paths[0], paths[1]
