"""kneejax report: one recording's page, a cohort's page and table, opened in a headless browser.

Two short simulated walks with the paper's flexion-only calibration movement (the same length:
one compiled calibration and estimate) and a file that is no recording, in one folder shared by
the module.
"""

from __future__ import annotations

import csv
import os
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from kneejax import sim, sim_human
from kneejax.cli import main
from kneejax.cohort import COHORT_COLUMNS, MEAN_COLUMNS, Movement, cohort_csv, cohort_parquet, cohort_row
from kneejax.events import GaitEvents
from kneejax.outputs import EstimateOptions
from kneejax.strides import landing_table, stride_table

pytest.importorskip("matplotlib", reason="the report's figures need matplotlib (pip install 'kneejax[plot]')")
from kneejax import report  # noqa: E402

#: Debian's chromium (playwright's own browser download is not reachable here)
CHROMIUM = os.environ.get("KNEEJAX_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("cohort")
    for seed in (1, 2):
        walk = sim_human.simulate_human("walking", seed=seed, duration_s=8.0, still_s=3.0, calibration_movement=True, cal_s=8.0)
        sim.save_session(d / f"walk{seed}.npz", walk)
    (d / "bad.npz").write_text("t,fe\n0,1\n")
    return d


@pytest.fixture(scope="module")
def walk(folder):
    return report.recording_report(str(folder / "walk1.npz"), EstimateOptions())


@pytest.fixture(scope="module")
def single(folder, tmp_path_factory):
    out = tmp_path_factory.mktemp("single")
    rc = main(["report", str(folder / "walk1.npz"), "--out", str(out / "walk1.html"), "--table", str(out / "walk1.csv")])
    return rc, out / "walk1.html", out / "walk1.csv"


@pytest.fixture(scope="module")
def cohort(folder, tmp_path_factory):
    out = tmp_path_factory.mktemp("cohort_out")
    rc = main(["report", str(folder), "--out", str(out / "cohort.html"), "--table", str(out / "cohort.csv")])
    return rc, out / "cohort.html", out / "cohort.csv"


def _no_network(page: str) -> None:
    assert "<script" not in page.lower()
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", page), "the page fetches from the network"
    assert "@import" not in page and "url(" not in page


def test_recording_page_holds_summary_strides_and_figures(single, walk):
    rc, page, table = single
    assert rc == 0
    text = page.read_text()
    _no_network(text)
    n = len(walk.movement.strides.rows)
    assert n >= 2, "the simulated walk has strides"
    assert f"strides ({n})" in text and 'class="strides"' in text and "diagnostics" in text
    assert "landings (" not in text and "no stride or landing metrics" not in text.lower()
    assert text.count('<img src="data:image/png;base64,') == 2  # the gait cycle and the diagnostics
    assert walk.estimated.lines[0].strip().split()[0] in text  # the summary
    rows = list(csv.DictReader(table.open()))
    assert len(rows) == 1 and rows[0]["status"] == "ok" and float(rows[0]["n_strides"]) == n
    assert np.isclose(float(rows[0]["mean_stride_time_s"]), walk.movement.strides.column("stride_time_s").mean(), rtol=1e-5)
    assert rows[0]["mean_peak_flexion_deg"] == ""  # no landings: no landing metric


def _with_movement(walk, strides, contacts):
    est = walk.estimated
    angles = np.asarray(est.result.angles, np.float64)
    gait = GaitEvents(*(np.zeros(0, np.int64),) * 3, np.asarray(strides, np.int64).reshape(-1, 3))
    fs, contacts = float(est.session.fs), np.asarray(contacts, np.int64)
    mv = Movement(gait, contacts, stride_table(angles, gait, fs), landing_table(angles, contacts, fs))
    return walk._replace(estimated=walk.estimated._replace(movement=mv))


def test_landings_and_nothing_found(walk):
    landings = report.report_html(_with_movement(walk, [], [400, 700]))
    assert "landings (2)" in landings and 'class="landings"' in landings and "strides (" not in landings
    assert landings.count("<img ") == 2  # the landing figure and the diagnostics
    nothing = _with_movement(walk, [], [])
    page = report.report_html(nothing)
    assert "no strides found" in page and "no landings found" in page and "<table" not in page
    assert page.count("<img ") == 1  # the diagnostics only: no figure of nothing
    row = cohort_row("x.npz", nothing.estimated)
    assert row["n_strides"] == 0 and row["n_landings"] == 0
    assert all(np.isnan(row[c]) for c in MEAN_COLUMNS)


def test_cohort_page_and_table_have_a_row_per_recording(cohort, walk):
    rc, page, table = cohort
    assert rc == 1  # one recording failed; the others are in
    text = page.read_text()
    _no_network(text)
    rows = list(csv.DictReader(table.open()))
    assert list(rows[0]) == list(COHORT_COLUMNS)
    assert [os.path.basename(r["file"]) for r in rows] == ["bad.npz", "walk1.npz", "walk2.npz"]
    bad, *good = rows
    assert bad["status"] == "FAILED" and "bad.npz" in bad["error"] and bad["n_strides"] == ""
    assert all(r["status"] == "ok" and r["error"] == "" and float(r["n_strides"]) >= 2 and r["knee"] == "right" for r in good)
    duration = walk.estimated.session.n / float(walk.estimated.session.fs)
    assert all(float(r["duration_s"]) == pytest.approx(duration) and r["calibration_method"] in ("paper", "movement") for r in good)
    assert text.count('<tr class="failed">') == 1 and text.count("<tr") == 1 + 3


def test_cohort_parquet_keeps_the_columns(walk, tmp_path):
    pq = pytest.importorskip("pyarrow.parquet", reason="Parquet needs pyarrow (pip install 'kneejax[parquet]')")
    rows = [cohort_row("a.npz", walk.estimated), cohort_row("b.npz", error="b.npz: not a recording")]
    (tmp_path / "c.parquet").write_bytes(cohort_parquet(rows))
    t = pq.read_table(tmp_path / "c.parquet").to_pydict()
    assert list(t) == list(COHORT_COLUMNS)
    assert t["status"] == ["ok", "FAILED"] and t["error"][1] == "b.npz: not a recording"
    assert t["n_strides"] == [float(len(walk.movement.strides.rows)), None]  # not measured: null, not NaN
    csv_rows = list(csv.DictReader(cohort_csv(rows).decode().splitlines()))
    assert float(csv_rows[0]["update_pct"]) == pytest.approx(t["update_pct"][0], rel=1e-5)


def test_table_format_and_missing_extra_are_errors_before_any_work(tmp_path, monkeypatch, capsys):
    out = tmp_path / "r.html"
    assert main(["report", str(tmp_path / "none.npz"), "--out", str(out), "--table", str(tmp_path / "t.xlsx")]) == 2
    assert ".csv or .parquet" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # as if not installed
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    assert main(["report", str(tmp_path / "none.npz"), "--out", str(out), "--table", str(tmp_path / "t.parquet")]) == 2
    err = capsys.readouterr().err
    assert "kneejax[parquet]" in err and "none.npz" not in err  # the extra, before the recording is read
    assert main(["report", str(tmp_path / "none.npz"), "--out", str(tmp_path / "r.pdf")]) == 2
    assert ".html" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


# --------------------------------------------------------------------------- in a browser
@pytest.fixture(scope="module")
def browser():
    sync = pytest.importorskip("playwright.sync_api", reason="the browser test needs playwright (pip install 'kneejax[test]')")
    if not (os.path.exists(CHROMIUM) or shutil.which(CHROMIUM)):
        pytest.skip(f"no browser at {CHROMIUM} (apt-get install chromium, or KNEEJAX_CHROMIUM=PATH)")
    with sync.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


def _open(browser, path: Path):
    """The page loaded from ``path`` with what went wrong: console errors, page errors and any
    request that is not the file itself or a ``data:`` URI (the page must fetch nothing)."""
    page = browser.new_page()
    errors, fetched = [], []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("request", lambda r: fetched.append(r.url) if not r.url.startswith(("data:", path.as_uri())) else None)
    page.goto(path.as_uri(), wait_until="load")
    return page, errors, fetched


@pytest.mark.parametrize("which", ["single", "cohort"])
def test_pages_open_in_a_headless_browser(browser, which, request):
    _, path, _ = request.getfixturevalue(which)
    page, errors, fetched = _open(browser, path)
    try:
        images = page.eval_on_selector_all("img", "els => els.map(e => [e.complete, e.naturalWidth, e.naturalHeight])")
        svgs = page.eval_on_selector_all("svg", "els => els.map(e => { const r = e.getBoundingClientRect(); return r.width * r.height; })")
        tables = page.eval_on_selector_all("table", "els => els.map(e => [e.className, e.rows.length])")
        assert not errors and not fetched
        assert all(ok and w > 0 and h > 0 for ok, w, h in images) and all(a > 0 for a in svgs)
        if which == "single":
            assert len(images) == 2 and [c for c, _ in tables] == ["strides"] and tables[0][1] >= 2 + 2  # head, strides, mean, SD
        else:
            assert tables == [["cohort", 1 + 3]]
    finally:
        page.close()
