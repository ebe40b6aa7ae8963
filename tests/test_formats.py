"""The angles file's formats (kneejax.formats) and the C3D truth reader (kneejax.readers.c3d).

The CSV writer against the row-by-row ``%`` formatting it replaces (tests/reference_csv.py),
OpenSim's ``.mot`` / ``.sto`` field by field against its documented storage format (and read by
the ``opensim`` package where it is installed), C3D through ``ezc3d`` and Parquet through
``pyarrow`` (written, read back), the errors of a missing extra and of an unknown extension.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from reference_csv import row_by_row_csv

from kneejax import formats
from kneejax.formats import FormatError
from kneejax.session import SessionError, load_session

DATA = Path(__file__).resolve().parents[1] / "data"

def _series(n=40, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 100.0
    angles = np.column_stack([np.linspace(0, 60, n), rng.normal(0, 5, n), rng.normal(0, 3, n)])
    return t, angles, (rng.random(n) < 0.3).astype(float), (rng.random(n) < 0.2).astype(float)


# --------------------------------------------------------------------------- CSV
def _hard_values(rng, n):
    """Angles that stress the rounding: ordinary, exact binary ties (x.xxxx5 exactly), negative
    zero, values that round to -0.0000, tiny and huge magnitudes, and a few not finite."""
    a = rng.normal(size=(n, 3)) * 10.0 ** rng.uniform(-7, 8, size=(n, 3))
    ties = rng.random((n, 3)) < 0.15
    a[ties] = rng.integers(-10**7, 10**7, size=ties.sum()) / 2.0 ** rng.integers(1, 15, size=ties.sum())
    special = rng.random((n, 3)) < 0.05
    a[special] = rng.choice([-0.0, 0.0, -0.00004, 0.00005, -0.00005, 0.00015, 2.5e-5, 5e-324, -1e-300,
                             4.49e11, 4.51e11, -3e15, 1e20, 9.999995, -99.99995, 179.99999], size=special.sum())
    return a


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_csv_bytes_are_those_of_the_row_by_row_formatting(seed):
    rng = np.random.default_rng(seed)
    n = 3000
    t = np.arange(n) / 128.0 * 10.0 ** rng.uniform(-2, 6)
    a = _hard_values(rng, n)
    c1a, c1b, used = rng.random(n), rng.random(n), rng.random(n)
    got, want = formats.format_csv(t, a, c1a, c1b, used), row_by_row_csv(t, a, c1a, c1b, used)
    assert got == want, next((i, w, g) for i, (w, g) in enumerate(zip(want.splitlines(), got.splitlines())) if w != g)


def test_csv_rows_not_finite_or_beyond_exact_rounding_are_formatted_by_percent():
    t = np.arange(6) / 10.0
    a = np.array([[np.nan, 1, 2], [np.inf, -np.inf, 0], [1e300, -0.0, 3], [4.6e11, 1, 1], [1.25, -0.00005, 0.00005], [0, 0, 0]])
    c = np.array([0, 1, 0, 1, 0, 1.0])
    assert formats.format_csv(t, a, c, 1 - c) == row_by_row_csv(t, a, c, 1 - c)
    assert "nan" in formats.format_csv(t, a, c, c)


def test_csv_across_blocks_and_empty(monkeypatch):
    monkeypatch.setattr(formats, "_BLOCK", 7)
    t, a, c1a, c1b = _series(50)
    a[10:13] = np.nan
    assert formats.format_csv(t, a, c1a, c1b) == row_by_row_csv(t, a, c1a, c1b)
    empty = np.zeros((0, 3))
    assert formats.format_csv(np.zeros(0), empty, np.zeros(0), np.zeros(0)) == formats.CSV_HEADER


@pytest.mark.parametrize("decimals", [1, 2, 3, 5, 8])
def test_format_rows_is_percent_formatting_for_any_decimals(decimals):
    rng = np.random.default_rng(decimals)
    x = _hard_values(rng, 700).reshape(-1)
    y = rng.integers(-10**6, 10**6, x.size) / 2.0 ** rng.integers(1, 12, x.size)  # exact binary ties
    flags = rng.integers(0, 2, x.size)
    want = "".join(f"%.{decimals}f\t%.{decimals}f\t%d\n" % r for r in zip(x.tolist(), y.tolist(), flags.tolist()))
    assert formats.format_rows([x, y, flags], (decimals, decimals, None), sep="\t").decode("ascii") == want
    with pytest.raises(ValueError, match="at least 1"):
        formats.format_rows([x], (0,))


def test_csv_hand_computed_rows():
    # exact binary ties round to even (0.03125 -> 0.0312, 0.09375 -> 0.0938); a negative value that
    # rounds to zero keeps its sign, as printf's does
    text = formats.format_csv([0.0, 1 / 128], [[-0.0, 0.03125, -0.00004], [100.0, 0.09375, -179.99996]], [1, 0], [0, 0.6])
    assert text.splitlines() == ["t,fe,ie,aa,case1a,case1b,update,used", "0.000000,-0.0000,0.0312,-0.0000,1,0,1,1",
                                 "0.007812,100.0000,0.0938,-180.0000,0,1,1,1"]
    # a sample the correction used that is no update (a tracked variant's own measurement)
    used = formats.format_csv([0.0, 0.5], [[0.0, 0.0, 0.0]] * 2, [0, 0], [0, 0], used=[1.0, 0.0])
    assert used.splitlines()[1:] == ["0.000000,0.0000,0.0000,0.0000,0,0,0,1", "0.500000,0.0000,0.0000,0.0000,0,0,0,0"]


# --------------------------------------------------------------------------- OpenSim
def _parse_storage(text: str):
    """OpenSim's storage format (Storage / STOFileAdapter): header lines up to ``endheader``
    (``name=value`` pairs after the first line, the file's name), then a tab-separated table
    with a header row, ``time`` first."""
    lines = text.split("\n")
    end = lines.index("endheader")
    header = dict(line.split("=", 1) for line in lines[1:end])
    labels = lines[end + 1].split("\t")
    rows = [line.split("\t") for line in lines[end + 2:] if line]
    return lines[0], header, labels, np.array(rows, dtype=np.float64)


@pytest.mark.parametrize("knee, suffix", [("right", "r"), ("left", "l")])
def test_opensim_storage_field_by_field(knee, suffix):
    t, a, c1a, c1b = _series()
    text = formats.write_opensim(t, a, c1a, c1b, knee=knee, meta={"input": "/data/a b.npz", "nRows": "x", "options": {"k": 1}}).decode("ascii")
    assert "\r" not in text and text.endswith("\n")
    name, header, labels, data = _parse_storage(text)
    assert name and "=" not in name
    assert header["version"] == "1" and header["inDegrees"] == "yes"
    assert int(header["nRows"]) == len(t) == len(data) and int(header["nColumns"]) == len(labels) == data.shape[1] == 4
    assert header["knee"] == knee and header["input"] == "/data/a b.npz" and header["kneejax_nRows"] == "x"
    assert json.loads(header["options"]) == {"k": 1}
    assert labels == ["time", f"knee_angle_{suffix}", f"knee_adduction_{suffix}", f"knee_rotation_{suffix}"]
    np.testing.assert_allclose(data[:, 0], t, atol=5e-7)
    # angles signed for the knee: flexion = knee_angle, adduction = -abduction, internal rotation = knee_rotation
    np.testing.assert_allclose(data[:, 1:], np.column_stack([a[:, 0], -a[:, 2], a[:, 1]]), atol=5e-5)
    assert np.all(np.diff(data[:, 0]) > 0)


def test_opensim_hand_computed_mapping():
    # 30 deg flexion, 5 deg internal rotation, 2 deg abduction (valgus) -> OpenSim 30, adduction -2, rotation 5
    np.testing.assert_array_equal(formats.flexion_adduction_rotation([[30.0, 5.0, 2.0]]), [[30.0, -2.0, 5.0]])
    np.testing.assert_array_equal(formats.from_flexion_adduction_rotation([[30.0, -2.0, 5.0]]), [[30.0, 5.0, 2.0]])
    with pytest.raises(ValueError, match="knee"):
        formats.opensim_columns("both")


@pytest.mark.parametrize("ext", [".mot", ".sto"])
def test_opensim_reads_the_file(tmp_path, ext, monkeypatch):
    monkeypatch.chdir(tmp_path)  # opensim writes its opensim.log into the working folder
    osim = pytest.importorskip("opensim")
    t, a, c1a, c1b = _series()
    path = tmp_path / f"angles{ext}"
    path.write_bytes(formats.write_angles(path, t, a, c1a, c1b, knee="left", meta={"input": "x.npz"}))
    storage = osim.Storage(str(path))
    assert storage.getSize() == len(t) and storage.isInDegrees()
    labels = storage.getColumnLabels()
    assert [labels.get(i) for i in range(labels.getSize())] == ["time", *formats.opensim_columns("left")]
    table = osim.TimeSeriesTable(str(path))
    np.testing.assert_allclose(np.asarray(table.getIndependentColumn()), t, atol=5e-7)
    np.testing.assert_allclose(table.getDependentColumn("knee_adduction_l").to_numpy(), -a[:, 2], atol=5e-5)
    assert table.getTableMetaDataAsString("knee") == "left"


# --------------------------------------------------------------------------- C3D
@pytest.mark.parametrize("knee", ["right", "left"])
def test_c3d_round_trip(tmp_path, knee):
    ezc3d = pytest.importorskip("ezc3d")
    t, a, c1a, c1b = _series()
    t = t + 2.5
    path = tmp_path / "angles.c3d"
    options = {f"option_{i}": "x" * i for i in range(40)}  # as JSON, longer than a C3D string's 255 characters
    path.write_bytes(formats.write_c3d(t, a, c1a, c1b, knee=knee, meta={"input": "x.npz", "options": options}))
    c = ezc3d.c3d(str(path))
    point = c["parameters"]["POINT"]
    label = {"right": "RKneeAngles", "left": "LKneeAngles"}[knee]
    assert point["LABELS"]["value"] == [label] and point["ANGLES"]["value"] == [label]
    assert point["ANGLE_UNITS"]["value"] == ["deg"]
    assert point["RATE"]["value"][0] == pytest.approx(100.0) and c["header"]["points"]["frame_rate"] == pytest.approx(100.0)
    xyz = c["data"]["points"][:3, 0, :].T
    # Plug-in Gait: X flexion, Y varus (adduction), Z internal rotation
    np.testing.assert_allclose(xyz, np.column_stack([a[:, 0], -a[:, 2], a[:, 1]]), atol=1e-4)
    analog = c["parameters"]["ANALOG"]
    assert analog["LABELS"]["value"] == ["case1a", "case1b", "update", "used"] and analog["RATE"]["value"][0] == pytest.approx(100.0)
    np.testing.assert_array_equal(c["data"]["analogs"][0], np.stack(formats._flags(c1a, c1b)))
    group = c["parameters"]["KNEEJAX"]
    assert group["KNEE"]["value"] == [knee] and group["INPUT"]["value"] == ["x.npz"]
    assert len(group["OPTIONS"]["value"]) > 1 and json.loads("".join(group["OPTIONS"]["value"])) == options
    assert group["START_TIME"]["value"][0] == pytest.approx(2.5)


def test_c3d_refuses_more_frames_than_its_header_counts(monkeypatch):
    pytest.importorskip("ezc3d")
    monkeypatch.setattr(formats, "C3D_MAX_FRAMES", 30)
    t, a, c1a, c1b = _series(31)
    with pytest.raises(FormatError, match="at most 30 frames.*not 31"):
        formats.write_c3d(t, a, c1a, c1b)


def test_c3d_reader_gives_kneejax_angles_back(tmp_path):
    pytest.importorskip("ezc3d")
    from kneejax.readers.c3d import read_c3d_knee_angles

    t, a, c1a, c1b = _series()
    path = tmp_path / "lab.c3d"
    path.write_bytes(formats.write_c3d(t, a, c1a, c1b, knee="left"))
    got = read_c3d_knee_angles(path, "left")
    assert got.label == "LKneeAngles" and got.rate == pytest.approx(100.0)
    np.testing.assert_allclose(got.t, t, atol=1e-9)
    np.testing.assert_allclose(got.angles, a, atol=1e-4)
    with pytest.raises(SessionError, match=r"no point 'RKneeAngles'.*LKneeAngles"):
        read_c3d_knee_angles(path, "right")
    with pytest.raises(SessionError, match="file not found"):
        read_c3d_knee_angles(tmp_path / "none.c3d", "left")


def _nexus_like(path, labels, angles_xyz, rate=100.0, unit="deg", invalid=()):
    """A C3D as Nexus writes model outputs: points with a subject prefix, POINT:ANGLES."""
    ezc3d = pytest.importorskip("ezc3d")
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([rate])
    c["parameters"]["POINT"]["LABELS"]["value"] = list(labels)
    c.add_parameter("POINT", "ANGLES", [lab for lab in labels if lab.endswith("Angles")])
    c.add_parameter("POINT", "ANGLE_UNITS", [unit])
    pts = np.ones((4, len(labels), len(angles_xyz)))
    pts[:3] = np.transpose(angles_xyz)[:, None, :]
    c["data"]["points"] = pts
    c.write(str(path))
    if invalid:  # a negative residual marks a frame without a valid value
        c = ezc3d.c3d(str(path))
        res = c["data"]["meta_points"]["residuals"]
        res[0, :, list(invalid)] = -1
        c["data"]["meta_points"]["residuals"] = res
        c.write(str(path))


def test_c3d_reader_nexus_prefix_radians_and_signs(tmp_path):
    from kneejax.readers.c3d import read_c3d_knee_angles

    path = tmp_path / "nexus.c3d"
    xyz = np.tile(np.radians([30.0, -2.0, 5.0]), (20, 1))  # flexion 30, valgus 2 (adduction -2), internal 5
    _nexus_like(path, ["Sub01:LKneeAngles", "Sub01:RHipAngles"], xyz, unit="rad")
    got = read_c3d_knee_angles(path, "left")
    assert got.label == "Sub01:LKneeAngles"
    np.testing.assert_allclose(got.angles, np.tile([30.0, 5.0, 2.0], (20, 1)), atol=1e-4)  # FE, IE, AA
    with pytest.raises(SessionError, match="Sub01:LKneeAngles, Sub01:RHipAngles"):
        read_c3d_knee_angles(path, "right")


def test_c3d_truth_on_a_session(tmp_path):
    from kneejax.readers.c3d import with_c3d_truth

    s = load_session(DATA / "pure_fe.npz")
    t = np.arange(int(s.n * 100 / s.fs) + 5) / 100.0  # a lab at 100 Hz covering the whole session
    flex = 20 * np.sin(t)
    path = tmp_path / "lab.c3d"
    _nexus_like(path, ["RKneeAngles"], np.column_stack([flex, -np.ones_like(t), 0.5 * flex]))
    got = with_c3d_truth(s, path, "right")
    np.testing.assert_array_equal(got.trials, s.trials)
    assert got.truth_convention == "knee"  # a lab's angles, signed for the knee
    inside = np.zeros(s.n, bool)
    for a, b in s.trials:
        inside[a:b] = True
    want = np.column_stack([20 * np.sin(s.t), 10 * np.sin(s.t), np.ones(s.n)])
    np.testing.assert_allclose(got.truth_deg[inside], want[inside], atol=2e-3)  # linear interpolation of 100 Hz
    assert np.all(got.truth_deg[~inside] == 0)
    with pytest.raises(SessionError, match="reaches outside"):
        with_c3d_truth(s, path, "right", offset_s=10.0)
    gap = tmp_path / "gap.c3d"
    frame = int(s.t[s.trials[0, 0] + 10] * 100)
    _nexus_like(gap, ["RKneeAngles"], np.column_stack([flex, flex, flex]), invalid=(frame,))
    with pytest.raises(SessionError, match="no valid value"):
        with_c3d_truth(s, gap, "right")


# --------------------------------------------------------------------------- Parquet
def test_parquet_round_trip():
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    t, a, c1a, c1b = _series()
    used = np.zeros(len(t))
    used[::5] = 1.0
    table = pq.read_table(pa.BufferReader(formats.write_parquet(t, a, c1a, c1b, knee="left", meta={"input": "x.npz"}, used=used)))
    assert table.column_names == ["t", "fe", "ie", "aa", "case1a", "case1b", "update", "used"]
    np.testing.assert_array_equal(table["t"].to_numpy(), t)
    np.testing.assert_array_equal(np.column_stack([table[c].to_numpy() for c in ("fe", "ie", "aa")]), a)
    upd = (np.asarray(c1a) > 0.5) | (np.asarray(c1b) > 0.5)
    np.testing.assert_array_equal(table["update"].to_numpy(), upd)
    np.testing.assert_array_equal(table["used"].to_numpy(), upd | (used > 0.5))  # an update is always used
    assert table.schema.field("case1a").type == pa.bool_()
    meta = {k.decode(): v.decode() for k, v in table.schema.metadata.items()}
    assert meta["knee"] == "left" and meta["input"] == "x.npz" and meta["kneejax"] == formats.__version__


# --------------------------------------------------------------------------- the registry
@pytest.mark.parametrize("ext, module, extra", [(".c3d", "ezc3d", "c3d"), (".parquet", "pyarrow", "parquet")])
def test_missing_extra_is_named_before_anything_is_written(tmp_path, monkeypatch, ext, module, extra):
    monkeypatch.setitem(sys.modules, module, None)  # import fails as if the package were not installed
    monkeypatch.delitem(sys.modules, f"{module}.parquet", raising=False)
    path = tmp_path / f"angles{ext}"
    with pytest.raises(FormatError, match=rf"angles\{ext}: .*pip install 'kneejax\[{extra}\]'"):
        formats.output_format(path)
    t, a, c1a, c1b = _series()
    with pytest.raises(FormatError, match=rf"kneejax\[{extra}\]"):
        formats.write_angles(path, t, a, c1a, c1b)
    assert not path.exists()


def test_unknown_extension_names_the_supported_ones():
    with pytest.raises(FormatError, match=r"'\.xlsx'.*\.csv, \.mot, \.sto, \.c3d, \.parquet"):
        formats.output_format("angles.xlsx")
    with pytest.raises(FormatError, match="no extension"):
        formats.output_format("angles")
    assert formats.output_format("A.MOT").name == "OpenSim" and formats.output_format("a.csv").write is formats.write_csv
    t, a, c1a, c1b = _series()
    assert formats.write_angles("a.csv", t, a, c1a, c1b).decode("ascii") == row_by_row_csv(t, a, c1a, c1b)


# --------------------------------------------------------------------------- the command line
def test_cli_estimate_writes_an_opensim_motion(session_file, fe_session, tmp_path, capsys):
    from kneejax.cli import main

    path, _ = session_file
    s = fe_session[1]
    out = tmp_path / "angles.mot"
    assert main(["estimate", str(path), "--out", str(out), "--knee", "left"]) == 0
    _, header, labels, data = _parse_storage(out.read_text())
    assert int(header["nRows"]) == s.n == len(data) and header["knee"] == "left"
    assert header["input"] == str(path.resolve()) and json.loads(header["options"])["knee"] == "left"
    assert labels == ["time", "knee_angle_l", "knee_adduction_l", "knee_rotation_l"]
    np.testing.assert_allclose(data[:, 0], s.t, atol=5e-7)
    fe = s.truth_deg[:, 0]
    assert np.corrcoef(data[:, 1], fe)[0, 1] > 0.99  # knee_angle: flexion positive, as kneejax's FE


@pytest.mark.parametrize("out, missing, words", [
    ("angles.xlsx", None, ["unsupported output format '.xlsx'", ".csv, .mot, .sto, .c3d, .parquet"]),
    ("angles.c3d", "ezc3d", ["pip install 'kneejax[c3d]'"]),
    ("angles.parquet", "pyarrow", ["pip install 'kneejax[parquet]'"]),
])
def test_cli_refuses_a_format_before_any_work(tmp_path, capsys, monkeypatch, out, missing, words):
    from kneejax import outputs
    from kneejax.cli import main

    if missing:
        monkeypatch.setitem(sys.modules, missing, None)
    monkeypatch.setattr(outputs, "load_file", lambda *a, **k: pytest.fail("read before the output format was checked"))
    assert main(["estimate", str(DATA / "pure_fe.npz"), "--out", str(tmp_path / out)]) == 2
    err = capsys.readouterr().err
    assert all(w in err for w in words), err
    assert not (tmp_path / out).exists()
    with pytest.raises(outputs.OutputError, match=words[0].replace("[", r"\[").replace("]", r"\]").replace(".", r"\.")):
        outputs.estimate_file(str(DATA / "pure_fe.npz"), str(tmp_path / out), outputs.EstimateOptions())


# --------------------------------------------------------------------------- tune --truth FILE=TRUTH.c3d
def test_tune_truth_from_c3d(tmp_path, capsys):
    from kneejax.cli import main
    from kneejax.cli.common import CliError
    from kneejax.cli.tune import parse_truths, with_truths
    from tuning import Knee

    session = str(DATA / "pure_fe.npz")
    s = load_session(session)
    t = np.arange(int(s.n * 100 / s.fs) + 5) / 100.0
    c3d = tmp_path / "lab.c3d"
    _nexus_like(c3d, ["LKneeAngles"], np.column_stack([40 * np.sin(t), np.zeros_like(t), np.ones_like(t)]))
    truths = parse_truths([f"{session}={c3d}"], [session])
    (got,), (knee,) = with_truths([session], [s], [Knee("left", "computed", "given")], truths)
    assert knee == Knee("left", "knee", "given")  # a lab's angles: signed for the knee
    a, b = s.trials[0]
    np.testing.assert_allclose(got.truth_deg[a:b], np.column_stack([40 * np.sin(s.t[a:b]), np.ones(b - a), np.zeros(b - a)]),
                               atol=2e-2)
    for bad, words in [([f"{session}"], "expected FILE=TRUTH.c3d"), ([f"other.npz={c3d}"], "not a training or held-out"),
                       ([f"{session}={c3d}", f"{session}=b.c3d"], "given twice")]:
        with pytest.raises(CliError, match=words):
            parse_truths(bad, [session])
    # the right knee's point is missing: an error naming it, before any calibration, nothing written
    out = tmp_path / "PARAMS.json"
    assert main(["tune", session, "--out", str(out), "--knee", "right", "--truth", f"{session}={c3d}"]) == 2
    assert "no point 'RKneeAngles'" in capsys.readouterr().err and not out.exists()


def test_batch_mode_writes_the_format_asked_for(session_file, fe_session, tmp_path, capsys, monkeypatch):
    from kneejax import outputs
    from kneejax.cli import main

    path, _ = session_file
    out_dir = tmp_path / "angles"
    assert main(["estimate", str(path), "--out-dir", str(out_dir), "--out-format", "mot"]) == 0
    _, header, labels, data = _parse_storage((out_dir / "session.mot").read_text())
    assert int(header["nRows"]) == fe_session[1].n == len(data) and labels[0] == "time"
    assert (out_dir / "session.mot.json").exists() and not (out_dir / "session.csv").exists()
    assert "1 ok" in capsys.readouterr().out
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # a format whose extra is missing: refused before any work
    monkeypatch.setattr(outputs, "load_file", lambda *a, **k: pytest.fail("read before the output format was checked"))
    assert main(["estimate", str(path), "--out-dir", str(out_dir), "--out-format", "parquet"]) == 2
    assert "pip install 'kneejax[parquet]'" in capsys.readouterr().err
