"""Reports people read: one recording as a self-contained HTML page, a cohort as one table and one page.

* :func:`recording_report`: one recording (:func:`kneejax.outputs.estimate_recording`) with its
  events and tables (:class:`kneejax.cohort.Movement`: the strides and the landings found,
  :mod:`kneejax.events`, :mod:`kneejax.strides`); :func:`report_html` its page: the summary and
  warnings, the stride table and the gait-cycle figure where the recording has strides, the landing
  table and the landing figure where it has landings, a note saying that there are none where it
  has neither (no metric is made up), and the estimator's own figure
  (:func:`kneejax.plots.render_figure`) under "diagnostics".
* :func:`cohort_html`: a cohort's page, the table of :mod:`kneejax.cohort` (one row per recording,
  a recording that fails a row with its error) and each recording's summary.

The pages hold everything they show: the figures as PNG ``data:`` URIs, the style inline, no script
and nothing fetched from the network, so that a page can be mailed or archived and opened anywhere.
Angles are in degrees, signed for the knee (docs/CONVENTIONS.md).
"""

from __future__ import annotations

import base64
import html
import os
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from ._version import __version__
from .cohort import COHORT_COLUMNS, TEXT_COLUMNS, Movement
from .outputs import Estimated, EstimateOptions, estimate_recording
from .plots import render_figure  # matplotlib is imported when a figure is made
from .report_figures import gait_cycle_figure, landing_figure
from .strides import Table, gait_cycle

__all__ = [
    "Recording",
    "cohort_html",
    "recording_report",
    "report_html",
    "table_html",
]


class Recording(NamedTuple):
    """One recording estimated (:class:`kneejax.outputs.Estimated`, its strides and landings in
    ``estimated.movement``)."""

    path: str
    estimated: Estimated

    @property
    def movement(self) -> Movement:
        return self.estimated.movement


def recording_report(path: str, options: EstimateOptions, calibration=None) -> Recording:
    """One recording read, calibrated, estimated (:func:`kneejax.outputs.estimate_recording`: the
    summary and warnings of ``kneejax estimate``, and its events); nothing written."""
    estimated = estimate_recording(path, options, calibration)
    return Recording(path, estimated)


# --------------------------------------------------------------------------- HTML pieces
_STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 70em; color: #222; line-height: 1.4; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; border-bottom: 1px solid #ccc; margin-top: 2em; }
pre { background: #f6f6f6; padding: 0.8em; white-space: pre-wrap; font-size: 0.85em; }
table { border-collapse: collapse; font-size: 0.85em; margin: 0.5em 0; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.5em; text-align: right; }
th { background: #f0f0f0; } td.text, th.text { text-align: left; } td.long { min-width: 25em; }
tr.spread td { font-weight: bold; background: #fafafa; }
tr.failed td { background: #fdecea; }
.warning { color: #8a4b00; } .note { font-style: italic; color: #555; }
figure { margin: 1em 0; } img { max-width: 100%; height: auto; }
dt { font-family: monospace; } dd { margin: 0 0 0.3em 1.5em; color: #444; font-size: 0.9em; }
"""


def _e(x) -> str:
    return html.escape(str(x), quote=True)


def _page(title: str, body: Sequence[str]) -> str:
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{_e(title)}</title>\n<style>{_STYLE}</style>\n</head>\n<body>\n"
            f"<h1>{_e(title)}</h1>\n" + "\n".join(body) + "\n</body>\n</html>\n")


def _figure(png: bytes, caption: str) -> str:
    src = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
    return f'<figure><img src="{src}" alt="{_e(caption)}"><figcaption>{_e(caption)}</figcaption></figure>'


def _number(value: float, unit: str) -> str:
    return "n/a" if not np.isfinite(value) else f"{value:.{2 if unit == 's' else 1}f}"


def table_html(table: Table) -> str:
    """One stride / landing table as HTML: a row per stride or landing, the mean and SD rows, the
    metrics' definitions; or its note where it has no rows."""
    if len(table.rows) == 0:
        return f'<p class="note">{_e(table.note)}</p>'
    head = "".join(f'<th title="{_e(m.definition)}">{_e(m.name)} ({_e(m.unit)})</th>' for m in table.metrics)

    def row(label, values, cls=""):
        cells = "".join(f"<td>{_number(v, m.unit)}</td>" for m, v in zip(table.metrics, values, strict=True))
        return f"<tr{cls}><td class=\"text\">{label}</td>{cells}</tr>"

    body = [row(str(i + 1), r) for i, r in enumerate(table.rows)]
    body += [row("mean", table.mean, ' class="spread"'), row("SD", table.sd, ' class="spread"')]
    terms = "".join(f"<dt>{_e(m.name)} ({_e(m.unit)})</dt><dd>{_e(m.definition)}</dd>" for m in table.metrics)
    return (f'<table class="{_e(table.kind)}"><thead><tr><th class="text">#</th>{head}</tr></thead>'
            f"<tbody>{''.join(body)}</tbody></table>\n<details><summary>definitions</summary><dl>{terms}</dl></details>")


def _summary_html(estimated: Estimated) -> list[str]:
    out = ["<h2>summary</h2>", f"<pre>{_e(chr(10).join(estimated.lines))}</pre>"]
    if estimated.problems:
        out.append('<ul class="warnings">' + "".join(f'<li class="warning">warning: {_e(p)}</li>' for p in estimated.problems) + "</ul>")
    return out


def report_html(recording: Recording) -> str:
    """The page of one recording (module docstring); matplotlib draws its figures (the ``plot`` extra)."""
    est, mv = recording.estimated, recording.movement
    name = os.path.basename(recording.path)
    angles = np.asarray(est.result.angles, np.float64)
    fs = float(est.session.fs)
    body = [f'<p>{_e(recording.path)}: {_e(est.knee)} knee; kneejax {_e(__version__)}. Angles in degrees: '
            "flexion, internal rotation and abduction positive (docs/CONVENTIONS.md).</p>", *_summary_html(est)]
    if len(mv.strides.rows):
        sigma = None if est.sigma is None else {est.knee: (est.sigma.fe, est.sigma.ie, est.sigma.aa)}
        png = gait_cycle_figure({est.knee: gait_cycle(angles, mv.gait)}, fmt="png", title=name, uncertainty=sigma)
        body += [f"<h2>strides ({len(mv.strides.rows)})</h2>", table_html(mv.strides),
                 _figure(png, f"gait cycle of the {est.knee} knee: mean +- 1 SD over {len(mv.strides.rows)} strides")]
    if len(mv.landings.rows):
        png = landing_figure(angles, mv.contacts, fs, fmt="png", title=name)
        body += [f"<h2>landings ({len(mv.landings.rows)})</h2>", table_html(mv.landings),
                 _figure(png, f"{len(mv.landings.rows)} landings aligned at initial contact")]
    if not len(mv.strides.rows) and not len(mv.landings.rows):
        body += ["<h2>strides and landings</h2>",
                 f'<p class="note">{_e(mv.strides.note)}; {_e(mv.landings.note)}. No stride or landing metrics for this recording.</p>']
    diag = render_figure(est.session, est.result, est.calibration, "png", title=name)
    body += ["<h2>diagnostics</h2>", _figure(diag, "the estimator: angles, the correction's updates, the correction angle, hinge yaw")]
    return _page(f"kneejax report: {name}", body)


#: the cohort page's columns: the table's, with the long texts last (the warnings as their count)
_PAGE_COLUMNS = tuple(c for c in COHORT_COLUMNS if c not in ("error", "warnings")) + ("warnings", "error")


def _shown(column: str, value) -> str:
    """A cohort cell as the page shows it: the file's name (its path in the title), the number of
    warnings (their text in the title and in the recording's summary), numbers to 3 digits."""
    if column == "file":
        return f'<td class="text" title="{_e(value)}">{_e(os.path.basename(value))}</td>'
    if column == "warnings":
        count = len(value.split("; ")) if value else 0
        return f'<td title="{_e(value)}">{count}</td>'
    if isinstance(value, str):
        return f'<td class="text{" long" if column == "error" else ""}">{_e(value)}</td>'
    shown = "" if not np.isfinite(value) else f"{value:.0f}" if column.startswith("n_") else f"{value:.3g}" if abs(value) < 100 else f"{value:.0f}"
    return f"<td>{shown}</td>"


def cohort_html(rows: Sequence[dict], folder: str, summaries: Sequence[tuple[str, list[str]]] = ()) -> str:
    """The cohort page: the table (one row per recording, failed ones with their error; the cohort
    table's figures, rounded) and each recording's summary and warnings (``summaries``: ``(file, lines)``)."""
    head = "".join(f'<th class="{"text" if c in TEXT_COLUMNS else ""}">{_e(c).replace("_", "_<wbr>")}</th>' for c in _PAGE_COLUMNS)
    body = []
    for r in rows:
        failed = ' class="failed"' if r["status"] != "ok" else ""
        body.append(f"<tr{failed}>" + "".join(_shown(c, r[c]) for c in _PAGE_COLUMNS) + "</tr>")
    ok = sum(r["status"] == "ok" for r in rows)
    parts = [f"<p>{_e(folder)}: {len(rows)} recording(s), {ok} estimated, {len(rows) - ok} failed; kneejax {_e(__version__)}. "
             "Angles in degrees, signed for each knee; a mean is empty where the recording has no strides or landings; "
             "the columns are those of the cohort table (docs/report.md).</p>",
             "<h2>cohort table</h2>", f'<div style="overflow-x: auto"><table class="cohort"><thead><tr>{head}</tr></thead>'
             f"<tbody>{''.join(body)}</tbody></table></div>"]
    if summaries:
        parts.append("<h2>summaries</h2>")
        parts += [f"<details><summary>{_e(f)}</summary><pre>{_e(chr(10).join(lines))}</pre></details>" for f, lines in summaries]
    return _page(f"kneejax cohort report: {os.path.basename(os.path.normpath(folder)) or folder}", parts)
