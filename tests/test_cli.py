"""The command line, run in-process (so it shares compiled functions with the other tests)."""

import csv
import json
import os
import re

import numpy as np
import pytest

from kneejax.cli import main
from kneejax.sim import save_session


def test_estimate_writes_csv_and_summary(session_file, tmp_path, capsys):
    path, d = session_file
    out = tmp_path / "angles.csv"
    assert main(["estimate", str(path), "--out", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert lines[0].startswith("t,fe,ie,aa")
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape == (len(d["thigh_gyr"]), 8)
    assert np.all(np.isfinite(data))
    np.testing.assert_allclose(data[1, 0], 1.0 / 128.0, atol=1e-6)
    m = np.zeros(len(data), bool)
    for a, b in d["trials"]:
        m[a:b] = True
    rms = np.sqrt(np.mean((data[m, 1:4] - d["truth_deg"][m]) ** 2, axis=0))
    assert np.all(rms < 0.6)
    text = capsys.readouterr().out
    assert "updates" in text and "longest gap" in text and "residual" in text and "vs truth_deg" in text


def test_no_correction_and_calibration_file(session_file, tmp_path):
    path, d = session_file
    out = tmp_path / "eq5.csv"
    assert main(["estimate", str(path), "--out", str(out), "--no-correction", "--calibration", str(path)]) == 0
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert np.sqrt(np.mean((data[:, 1:4] - d["truth_deg"]) ** 2)) > 5.0


def test_bad_input_fails_cleanly(session_file, tmp_path, capsys):
    path, d = session_file
    bad = tmp_path / "bad.npz"
    dd = dict(d)
    dd["thigh_gyr"] = np.degrees(d["thigh_gyr"])
    save_session(bad, dd)
    out = tmp_path / "never.csv"
    assert main(["estimate", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "bad.npz" in err and "thigh_gyr" in err and "deg/s" in err
    assert not out.exists()
    assert list(tmp_path.glob(".tmp-*")) == []


def test_params_file_and_strict(session_file, tmp_path, capsys):
    path, _ = session_file
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"acc_tol_g": 0.0, "tilt_max_deg": 0.0, "rate_min_dps": 1e5}))
    out = tmp_path / "strict.csv"
    assert main(["estimate", str(path), "--out", str(out), "--params", str(params), "--strict"]) == 2
    assert "never held" in capsys.readouterr().err
    assert not out.exists()
    params.write_text(json.dumps({"acc_tol": 0.02}))
    assert main(["estimate", str(path), "--out", str(out), "--params", str(params)]) == 2
    assert "unknown parameter" in capsys.readouterr().err
    # the summary says what a PARAMS.json applied: the values that differ from the paper's, the offsets
    params.write_text(json.dumps({"tilt_max_deg": 4.0, "calibration": {"mirrored": True, "hinge_offsets_deg": {
        "thigh": [1.5, -2.0], "shank": [0.0, 0.5]}, "superior_offsets_deg": {"thigh": 0.0, "shank": 3.0}}}))
    assert main(["estimate", str(path), "--out", str(out), "--params", str(params), "--knee", "left"]) == 0
    text = capsys.readouterr().out
    assert f"params       {params}: tilt_max_deg 4" in text and "acc_tol_g" not in text
    assert "calibration offsets (deg, mirrored for the left knee): hinge thigh [+1.50, -2.00], shank [+0.00, +0.50]" in text
    assert "superior thigh +0.00, shank +3.00" in text


def test_batch_continues_past_bad_files_and_skips_up_to_date(session_file, tmp_path, capsys):
    import shutil

    path, d = session_file
    src = tmp_path / "in"
    src.mkdir()
    shutil.copy(path, src / "a.npz")
    shutil.copy(path, src / "b.npz")
    (src / "broken.npz").write_bytes(b"truncated")
    dd = dict(d)
    dd["shank_acc"] = d["shank_acc"] / 9.81
    save_session(src / "in_g.npz", dd)
    out = tmp_path / "out"
    assert main(["estimate", str(src), "--out-dir", str(out)]) == 1
    text = capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["a.csv", "a.csv.json", "b.csv", "b.csv.json", "cohort.csv"]
    assert json.loads((out / "a.csv.json").read_text())["options"]["correction"] is None
    table = list(csv.DictReader((out / "cohort.csv").open()))  # a row per recording, in the inputs' order
    assert [os.path.basename(r["file"]) for r in table] == ["a.npz", "b.npz", "broken.npz", "in_g.npz"]
    assert [r["status"] for r in table] == ["ok", "ok", "FAILED", "FAILED"]
    assert "not an NPZ archive" in table[2]["error"] and table[2]["update_pct"] == "" and table[0]["error"] == ""
    assert float(table[0]["duration_s"]) == pytest.approx(len(d["thigh_acc"]) / float(d["fs"]))
    assert "broken.npz" in text and "not an NPZ archive" in text
    assert "in_g.npz" in text and "units of g" in text
    assert "2 ok, 0 up to date, 2 failed" in text
    # second run: the good ones are up to date
    assert main(["estimate", str(src / "a.npz"), str(src / "b.npz"), "--out-dir", str(out)]) == 0
    assert "0 ok, 2 up to date, 0 failed" in capsys.readouterr().out
    assert list(csv.DictReader((out / "cohort.csv").open())) == table[:2]  # the skipped ones' rows, from their records
    assert main(["estimate", str(src / "a.npz"), "--out-dir", str(out), "--force"]) == 0
    assert "1 ok, 0 up to date, 0 failed" in capsys.readouterr().out
    # other options: not up to date (the record next to each output says what it was made with)
    assert main(["estimate", str(src / "a.npz"), "--out-dir", str(out), "--no-correction"]) == 0
    assert "1 ok, 0 up to date, 0 failed" in capsys.readouterr().out
    assert main(["estimate", str(src / "a.npz"), "--out-dir", str(out), "--no-correction", "--strict"]) == 0
    assert "0 ok, 1 up to date, 0 failed" in capsys.readouterr().out  # --strict changes no output
    (out / "a.csv.json").unlink()  # an output without a record (an older kneejax): redone
    assert main(["estimate", str(src / "a.npz"), "--out-dir", str(out), "--no-correction"]) == 0
    assert "1 ok, 0 up to date, 0 failed" in capsys.readouterr().out


def test_batch_cohort_table_as_asked_for(session_file, tmp_path, capsys):
    path, _ = session_file
    out = tmp_path / "out"
    assert main(["estimate", str(path), "--table", str(tmp_path / "t.csv"), "--out", str(tmp_path / "a.csv")]) == 2
    assert "--table is batch mode's" in capsys.readouterr().err
    assert main(["estimate", str(path), "--out-dir", str(out), "--table", str(tmp_path / "t.xlsx")]) == 2
    assert ".csv or .parquet" in capsys.readouterr().err and not out.exists()
    # the table may not overwrite an angles file
    assert main(["estimate", str(path), "--out-dir", str(out), "--table", str(out / "session.csv")]) == 2
    capsys.readouterr()
    pq = pytest.importorskip("pyarrow.parquet", reason="Parquet needs pyarrow (pip install 'kneejax[parquet]')")
    assert main(["estimate", str(path), "--out-dir", str(out), "--table", str(tmp_path / "t.parquet")]) == 0
    assert "cohort table -> " in capsys.readouterr().out and not (out / "cohort.csv").exists()
    t = pq.read_table(tmp_path / "t.parquet").to_pydict()
    assert t["status"] == ["ok"] and t["file"] == [str(path)]


def test_batch_refuses_two_sessions_with_one_output(session_file, tmp_path, capsys):
    import shutil

    path, _ = session_file
    for sub in ("x", "y"):
        (tmp_path / sub).mkdir()
        shutil.copy(path, tmp_path / sub / "walk.npz")
    out = tmp_path / "out"
    assert main(["estimate", str(tmp_path / "x"), str(tmp_path / "y"), "--out-dir", str(out)]) == 2
    assert "would both write" in capsys.readouterr().err
    assert not out.exists()


def test_knee_left_negates_ie_and_aa(session_file, tmp_path):
    path, _ = session_file
    right, left = tmp_path / "right.csv", tmp_path / "left.csv"
    assert main(["estimate", str(path), "--out", str(right)]) == 0
    assert main(["estimate", str(path), "--out", str(left), "--knee", "left"]) == 0
    r, lft = (np.loadtxt(p, delimiter=",", skiprows=1) for p in (right, left))
    np.testing.assert_array_equal(lft[:, [0, 1, 4, 5, 6]], r[:, [0, 1, 4, 5, 6]])  # t, FE, flags
    np.testing.assert_array_equal(lft[:, 2:4], -r[:, 2:4])
    assert json.loads((tmp_path / "left.csv.json").read_text())["recording"]["knee_from"] == "--knee"


def test_the_knee_a_recording_names_is_its_default(session_file, tmp_path, capsys):
    """An NPZ's ``knee`` key (the qmt reader's ``--side`` alike) signs the angles without ``--knee``;
    a ``--knee`` it contradicts is an error with nothing written; the run record says which knee
    and where that came from, in single-file mode too."""
    path, d = session_file
    named = tmp_path / "named.npz"
    save_session(named, dict(d, knee=np.array("left")))
    right, left = tmp_path / "right.csv", tmp_path / "left.csv"
    assert main(["estimate", str(path), "--out", str(right)]) == 0
    assert "right knee (assumed: the recording names no knee" in capsys.readouterr().out
    assert main(["estimate", str(named), "--out", str(left)]) == 0
    assert "left knee (named by the recording)" in capsys.readouterr().out
    r, lft = (np.loadtxt(p, delimiter=",", skiprows=1) for p in (right, left))
    np.testing.assert_array_equal(lft[:, 2:4], -r[:, 2:4])
    record = json.loads((tmp_path / "left.csv.json").read_text())["recording"]
    assert record["knee"] == "left" and record["knee_from"] == "named by the recording" and "abduction positive" in record["signs"]
    bad = tmp_path / "bad.csv"
    assert main(["estimate", str(named), "--out", str(bad), "--knee", "right"]) == 2
    assert "--knee right, but the recording is a left knee" in capsys.readouterr().err
    assert not bad.exists() and not (tmp_path / "bad.csv.json").exists()


def test_atomic_write_leaves_nothing_on_interruption(tmp_path):
    from kneejax.files import atomic_write

    target = tmp_path / "angles.csv"

    def boom(f):
        f.write("t,fe,ie,aa\n0,1,2,3\n")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, boom)
    assert list(tmp_path.iterdir()) == []
    target.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, boom)
    assert target.read_text() == "old"


def test_plot_command_writes_figure_and_csv(session_file, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    path, d = session_file
    fig, csv = tmp_path / "fig.png", tmp_path / "angles.csv"
    assert main(["plot", str(path), "--out", str(fig), "--csv", str(csv)]) == 0
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(csv.read_text().splitlines()) == len(d["thigh_gyr"]) + 1
    text = capsys.readouterr().out
    assert "from the session" in text and "hinge fit" in text


@pytest.mark.parametrize(
    "out, extra, words",
    [
        ("{input}", [], ["is an input", "refusing to overwrite"]),
        ("params.json", ["--params", "params.json"], ["is an input"]),
        ("adir", [], ["is a directory"]),
        ("afile/out.csv", [], ["afile is not a directory"]),
        ("out.csv", ["--plot", "fig.xyz"], ["fig.xyz", "format 'xyz' not supported"]),
        ("out.csv", ["--plot", "out.csv"], ["out.csv", "another output"]),
    ],
)
def test_outputs_checked_before_anything_is_written(session_file, tmp_path, capsys, monkeypatch, out, extra, words):
    path, _ = session_file
    monkeypatch.chdir(tmp_path)
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("x")
    (tmp_path / "params.json").write_text("{}")
    (tmp_path / "out.csv").write_text("SENTINEL\n")
    before = path.read_bytes()
    assert main(["estimate", str(path), "--out", out.format(input=path), *extra]) == 2
    err = capsys.readouterr().err
    assert all(w in err for w in words) and "Traceback" not in err, err
    assert path.read_bytes() == before and (tmp_path / "out.csv").read_text() == "SENTINEL\n"
    assert (tmp_path / "params.json").read_text() == "{}"
    assert list(tmp_path.glob(".tmp-*")) == []


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs /proc, where nothing can be created")
def test_figure_that_cannot_be_written_leaves_the_csv_untouched(session_file, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    path, _ = session_file
    out = tmp_path / "out.csv"
    out.write_text("SENTINEL\n")
    assert main(["estimate", str(path), "--out", str(out), "--plot", "/proc/kneejax-fig.png"]) == 2
    err = capsys.readouterr().err
    assert "/proc/kneejax-fig.png: cannot write" in err and "Traceback" not in err, err
    assert out.read_text() == "SENTINEL\n" and list(tmp_path.glob(".tmp-*")) == []


def test_batch_reports_unexpected_errors_and_goes_on(session_file, tmp_path, capsys, monkeypatch):
    import shutil

    import kneejax.outputs

    path, _ = session_file
    src = tmp_path / "in"
    src.mkdir()
    for name in ("a.npz", "b.npz"):
        shutil.copy(path, src / name)
    real = kneejax.outputs.load_with_options

    def flaky(p, args):
        if p.endswith("a.npz"):
            raise KeyError("fs")
        return real(p, args)

    monkeypatch.setattr(kneejax.outputs, "load_with_options", flaky)
    assert main(["estimate", str(src), "--out-dir", str(tmp_path / "out")]) == 1
    cap = capsys.readouterr()
    assert "a.npz: unexpected KeyError" in cap.err and "a.npz: unexpected KeyError" in cap.out
    assert "1 ok, 0 up to date, 1 failed" in cap.out
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["b.csv", "b.csv.json", "cohort.csv"]


def test_folder_without_npz_names_its_other_recordings(tmp_path, capsys):
    (tmp_path / "rec.csv").write_text("t\n0\n")
    (tmp_path / "walk.h5").write_bytes(b"")
    assert main(["estimate", str(tmp_path), "--out-dir", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "no session files (*.npz)" in err and "2 other recording(s)" in err and "rec.csv" in err and "as files" in err


def test_tune_names_the_sessions_a_fit_made_worse():
    from kneejax.cli.tune import WORSE_MIN_DEG, worse_sessions

    before = np.array([[1.0, 4.0, 3.0], [1.0, 2.0, 3.0], [0.2, 0.3, 0.4]])
    after = np.array([[1.0, 9.0, 5.0], [0.5, 1.0, 1.0], [0.4, 0.6, 0.8]])  # worse, better, worse by under WORSE_MIN_DEG
    assert np.mean(after[2]) - np.mean(before[2]) < WORSE_MIN_DEG
    (line,) = worse_sessions(["cut.npz", "drop.npz", "tiny.npz"], before, after)
    assert line == "cut.npz: 2.67 -> 5.00 deg (FE / IE / AA 1.00 / 4.00 / 3.00 -> 1.00 / 9.00 / 5.00)"
    assert worse_sessions(["cut.npz"], before[:1], before[:1] * 1.2) == []  # 20%: within the share


def test_tune_per_session_table_names_every_column_and_angle():
    from kneejax.cli.tune import per_session_table

    cols = {"paper's defaults": np.full((2, 3), 1.5), "gradient fit": np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])}
    head, axes, *rows = per_session_table(["a_long_session_name.npz", "b.npz"], cols)
    assert "paper's defaults" in head and "gradient fit" in head  # not truncated
    assert axes.split() == ["session", "FE", "IE", "AA", "FE", "IE", "AA"]
    assert rows[0].split() == ["a_long_session_name.npz", "1.500", "1.500", "1.500", "0.100", "0.200", "0.300"]
    assert rows[1].split()[0] == "b.npz" and len(rows) == 2


def test_squats_summary_says_why_the_movement_calibrates(tmp_path, capsys):
    """A person's squats without a calibration movement: the detected flexion-only window leaves the
    axes undetermined, and the summary's method line says so (a calibration from the movement)."""
    from kneejax import sim_human

    d = sim_human.simulate_human("squats", seed=1, duration_s=20)
    d = {k: v for k, v in d.items() if k != "hinge_cal" and not k.startswith("sim_")}
    path = tmp_path / "squats.npz"
    np.savez(path, **d)
    assert main(["estimate", str(path), "--out", str(tmp_path / "a.csv")]) == 0
    text = capsys.readouterr().out
    assert "hinge_cal" in text and "detected" in text
    assert "from ordinary movement" in text and "leaves the hinge axes undetermined" in text
    rms = re.search(r"vs truth_deg \(trial windows\): RMS FE ([0-9.]+)", text)
    assert rms and float(rms[1]) < 3.0, text
