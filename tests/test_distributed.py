"""Batch mode on a Dask cluster (a small in-process LocalCluster): the same CSVs, byte for byte, and
the same records and skip rules as the local batch."""

from __future__ import annotations

import csv
import os

import pytest

pytest.importorskip("distributed")

from dask.distributed import Client, LocalCluster  # noqa: E402

from kneejax import sim  # noqa: E402
from kneejax.cli import main  # noqa: E402


@pytest.fixture(scope="module")
def client():
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        with Client(cluster) as c:
            yield c


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """Two short recordings of different lengths and rates."""
    d = tmp_path_factory.mktemp("dask_in")
    for i, (n_trials, fs) in enumerate([(1, 100.0), (2, 128.0)]):
        sim.save_session(d / f"rec{i}.npz", sim.simulate_session("combined", n_trials=n_trials, seed=60 + i, fs=fs,
                                                                 still_s=4.0, cal_s=8.0))
    return d


def _tree(d):
    return {n: (d / n).read_bytes() for n in sorted(os.listdir(d))}


def test_dask_batch_writes_the_local_batch_bytes(folder, client, tmp_path, capsys):
    local, remote = tmp_path / "local", tmp_path / "dask"
    assert main(["estimate", str(folder), "--out-dir", str(local)]) == 0
    assert main(["estimate", str(folder), "--out-dir", str(remote), "--scheduler", client.scheduler.address]) == 0
    capsys.readouterr()
    a, b = _tree(local), _tree(remote)
    assert sorted(a) == ["cohort.csv", "rec0.csv", "rec0.csv.json", "rec1.csv", "rec1.csv.json"] and sorted(b) == sorted(a)
    for name in a:
        if name.endswith(".csv"):
            assert a[name] == b[name], name
    # the records differ only in the output folder's name, which they do not contain
    assert all(a[n] == b[n] for n in a if n.endswith(".json"))

    # skip/resume: a rerun on the cluster skips both; one output removed is the only one redone
    assert main(["estimate", str(folder), "--out-dir", str(remote), "--scheduler", client.scheduler.address]) == 0
    assert "0 ok, 2 up to date, 0 failed" in capsys.readouterr().out
    os.unlink(remote / "rec1.csv")
    assert main(["estimate", str(folder), "--out-dir", str(remote), "--scheduler", client.scheduler.address]) == 0
    assert "1 ok, 1 up to date, 0 failed" in capsys.readouterr().out
    assert (remote / "rec1.csv").read_bytes() == a["rec1.csv"]


def test_python_api_takes_a_client_and_reports_bad_files(folder, client, tmp_path):
    from kneejax.distributed import estimate_folder

    bad = tmp_path / "in"
    bad.mkdir()
    (bad / "broken.npz").write_bytes(b"not a zip")
    rows = estimate_folder([str(folder / "rec0.npz"), str(bad)], str(tmp_path / "out"), client, chunk=1)
    assert [r[1] for r in rows] == ["ok", "FAILED"] and "broken.npz" in rows[1][2]
    assert sorted(os.listdir(tmp_path / "out")) == ["cohort.csv", "rec0.csv", "rec0.csv.json"]
    table = list(csv.DictReader(open(tmp_path / "out" / "cohort.csv")))
    assert [r["status"] for r in table] == ["ok", "FAILED"] and "broken.npz" in table[1]["error"], table
    again = estimate_folder([str(folder / "rec0.npz")], str(tmp_path / "out"), client, table=str(tmp_path / "again.csv"))
    assert again[0][1] == "skipped"
    kept = list(csv.DictReader(open(tmp_path / "again.csv")))
    assert kept == table[:1]  # the skipped recording's row, from its run record
    with pytest.raises(ValueError, match="cohort table"):
        estimate_folder([str(folder / "rec0.npz")], str(tmp_path / "out"), client, table=str(tmp_path / "t.txt"))
