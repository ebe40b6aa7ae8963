"""The cohort table: one row per recording, the figures people compare across a cohort.

* :class:`Movement` / :func:`movement_of`: a recording's strides and landings (gait events on the
  shank's sagittal rate about the calibration's shank hinge axis, :func:`kneejax.events.gait_events`;
  landing contacts from the impacts, :func:`kneejax.events.landing_contacts`) and their tables
  (:mod:`kneejax.strides`).
* :func:`cohort_row` / :data:`COHORT_COLUMNS`: one row per recording -- its duration, correction,
  update share and longest gap, the calibration's method and quality, the IE/AA uncertainty, the
  warnings, and the means of its stride and landing metrics; a recording that fails is a row with its
  error. Units are in the column names (``_s``, ``_pct``, ``_deg``, ``_deg_s``); angles in
  degrees, signed for each knee (docs/CONVENTIONS.md); docs/report.md defines every column.
* :func:`cohort_csv` / :func:`cohort_parquet`: the table's bytes (the standard library's ``csv``;
  ``pyarrow``, the ``parquet`` extra); :func:`cohort_writer` picks one by the file's extension.
* :func:`record_row` / :func:`row_of_record`: a row in a run record's JSON (``null`` for a figure not
  measured) and back, so that batch mode's table holds the recordings a rerun skips.

Written by ``kneejax estimate FOLDER --out-dir D`` (``D/cohort.csv``, or ``--table``) and by
``kneejax report FOLDER --table``.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from .corrections import name_of
from .events import GaitEvents, gait_events, landing_contacts, sagittal_rate
from .formats import require
from .strides import LANDING_METRICS, STRIDE_METRICS, Table, landing_table, stride_table

__all__ = [
    "COHORT_COLUMNS",
    "COHORT_FORMATS",
    "MEAN_COLUMNS",
    "Movement",
    "cohort_csv",
    "cohort_parquet",
    "cohort_row",
    "cohort_writer",
    "movement_of",
    "record_row",
    "row_of_record",
]


class Movement(NamedTuple):
    """The events of one recording and their tables: ``gait`` (strides, :func:`kneejax.events.gait_events`
    on the shank's sagittal rate about the calibration's shank hinge axis), ``contacts`` (landing
    contacts, :func:`kneejax.events.landing_contacts`), ``strides`` and ``landings``
    (:func:`kneejax.strides.stride_table` / :func:`~kneejax.strides.landing_table`, empty with a note where none)."""

    gait: GaitEvents
    contacts: np.ndarray
    strides: Table
    landings: Table


def movement_of(session, calibration, angles) -> Movement:
    """The strides and landings of an estimated recording: ``session`` (its shank's rate, rad/s, and
    specific force, m/s^2, sensor frame), ``calibration`` (its ``n_shank``), ``angles`` ``(N, 3)``
    FE, IE, AA in degrees signed for the knee."""
    fs = float(session.fs)
    angles = np.asarray(angles, np.float64)
    gait = gait_events(sagittal_rate(np.asarray(session.shank_gyr), np.asarray(calibration.n_shank)), fs)
    contacts = landing_contacts(np.asarray(session.shank_acc), fs)
    return Movement(gait, contacts, stride_table(angles, gait, fs), landing_table(angles, contacts, fs))


# --------------------------------------------------------------------------- the cohort
#: the cohort table's per-recording columns before the metrics' means (:func:`cohort_row`)
BASE_COLUMNS = (
    "file", "status", "error", "knee", "duration_s", "correction", "update_pct", "longest_gap_s",
    "calibration_method", "identifiability", "residual_deg_s", "sign_agreement", "ie_sigma_deg", "aa_sigma_deg",
    "warnings", "n_strides", "n_landings",
)
#: the means over a recording's strides / landings (the event times left out: they say when, not how)
MEAN_COLUMNS = tuple(f"mean_{m.name}" for m in (*STRIDE_METRICS, *LANDING_METRICS) if m.name not in ("start_s", "contact_s"))
#: every column of the cohort table, in order; numbers are floats (NaN: not measured), the rest text
COHORT_COLUMNS = BASE_COLUMNS + MEAN_COLUMNS
#: the columns that hold text (the others are floats, NaN where not measured)
TEXT_COLUMNS = frozenset({"file", "status", "error", "knee", "correction", "calibration_method", "warnings"})


def cohort_row(path: str, estimated=None, error: str = "") -> dict:
    """One row of the cohort table (:data:`COHORT_COLUMNS`): a recording's figures (``estimated``:
    a :class:`kneejax.outputs.Estimated`, with its :class:`Movement`), or, with ``error``, a failed
    recording's file and error (its numbers NaN)."""
    row = {c: ("" if c in TEXT_COLUMNS else float("nan")) for c in COHORT_COLUMNS}
    row["file"] = path
    if estimated is None:
        return {**row, "status": "FAILED", "error": error}
    est, mv, cal = estimated, estimated.movement, estimated.calibration
    row.update(
        status="ok", knee=est.knee, duration_s=est.session.n / float(est.session.fs),
        correction=name_of(est.params.correction), update_pct=100.0 * float(est.result.update_share),
        longest_gap_s=float(est.result.longest_gap_s),
        calibration_method="movement" if float(cal.movement) > 0 else "paper",
        identifiability=float(cal.identifiability), residual_deg_s=float(np.degrees(float(cal.residual_rms))),
        sign_agreement=float(cal.sign_agreement),
        ie_sigma_deg=float("nan") if est.sigma is None else float(est.sigma.ie),
        aa_sigma_deg=float("nan") if est.sigma is None else float(est.sigma.aa),
        warnings="; ".join(est.problems), n_strides=float(len(mv.strides.rows)), n_landings=float(len(mv.landings.rows)),
    )
    for table in (mv.strides, mv.landings):
        for m, mean in zip(table.metrics, table.mean, strict=True):
            if f"mean_{m.name}" in row:
                row[f"mean_{m.name}"] = float(mean)
    return row


def _cell(value) -> str:
    if isinstance(value, str):
        return value
    return "" if not np.isfinite(value) else f"{value:.6g}"


def cohort_csv(rows: Sequence[dict]) -> bytes:
    """The cohort table as CSV (UTF-8, a header of :data:`COHORT_COLUMNS`, an empty cell where a
    figure is not measured)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COHORT_COLUMNS)
    w.writerows([_cell(r[c]) for c in COHORT_COLUMNS] for r in rows)
    return buf.getvalue().encode("utf-8")


def cohort_parquet(rows: Sequence[dict]) -> bytes:
    """The cohort table as Parquet (``pyarrow``, the ``parquet`` extra): text columns as strings,
    the others float64 (null where not measured)."""
    pa = require("pyarrow", "parquet", "writing the cohort table as Parquet")
    pq = require("pyarrow.parquet", "parquet", "writing the cohort table as Parquet")
    cols = {}
    for c in COHORT_COLUMNS:
        values = [r[c] for r in rows]
        cols[c] = (pa.array(values, pa.string()) if c in TEXT_COLUMNS
                   else pa.array([None if not np.isfinite(v) else float(v) for v in values], pa.float64()))
    buf = io.BytesIO()
    pq.write_table(pa.table(cols), buf)
    return buf.getvalue()


#: the cohort table's writers by the file's extension
COHORT_FORMATS = {".csv": cohort_csv, ".parquet": cohort_parquet}


def cohort_writer(path: str):
    """The writer of the cohort table ``path`` (by its extension, :data:`COHORT_FORMATS`); a
    ``ValueError`` naming the extensions, or (Parquet) the extra to install, before any work."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in COHORT_FORMATS:
        raise ValueError(f"{path}: the cohort table is written as {' or '.join(COHORT_FORMATS)} (from the extension)")
    if ext == ".parquet":
        require("pyarrow.parquet", "parquet", "writing the cohort table as Parquet")
    return COHORT_FORMATS[ext]


def record_row(row: Mapping) -> dict:
    """A cohort row for a JSON run record: a figure not measured (NaN) as ``None``."""
    return {c: (None if not isinstance(v, str) and not np.isfinite(v) else v) for c, v in row.items()}


def row_of_record(record: Mapping, path: str) -> dict:
    """The cohort row of ``path`` kept in its run record (:func:`record_row`), with this run's
    column set (a column the record lacks: not measured); a ``ValueError`` where the record has none
    (written by an older kneejax)."""
    kept = record.get("cohort")
    if not isinstance(kept, Mapping):
        raise ValueError(f"{path}: its run record has no cohort row (written by an older kneejax; --force redoes it)")
    row = cohort_row(path, error="")
    for c in COHORT_COLUMNS:
        v = kept.get(c)
        if c in TEXT_COLUMNS:
            row[c] = "" if v is None else str(v)
        else:
            row[c] = float("nan") if v is None else float(v)
    row["file"] = path
    return row
