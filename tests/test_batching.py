"""Cohorts of recordings: length buckets, padding, vmapped calls over recordings, sharding over
devices, and the batch pipeline (reader thread, records, resume) give the plain path's angles."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

import kneejax
from kneejax import batching, sim
from kneejax.batch_mode import estimate_files, up_to_date
from kneejax.calibration import Calibration
from kneejax.estimator import estimate_one
from kneejax.outputs import estimate_file, record_path

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: the equality the issue asks of every batched path against the plain one (deg)
TOL_DEG = 1e-4


def truth_calibration(d) -> Calibration:
    """The simulator's own hinge axes and still-period gravity: a sound calibration without the fit."""
    a, b = d["still"]
    f = lambda x: jnp.asarray(np.asarray(x, np.float32))  # noqa: E731
    return Calibration(a0_thigh=f(np.mean(d["thigh_acc"][a:b], axis=0)), a0_shank=f(np.mean(d["shank_acc"][a:b], axis=0)),
                       n_thigh=f(d["sim_hinge_thigh"]), n_shank=f(d["sim_hinge_shank"]))


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    """Three short recordings of different lengths at 100 and 128 Hz, saved, with calibrations."""
    folder = tmp_path_factory.mktemp("cohort")
    out = []
    for i, (n_trials, fs) in enumerate([(1, 100.0), (2, 128.0), (1, 128.0)]):
        d = sim.simulate_session("combined", n_trials=n_trials, seed=40 + i, fs=fs, still_s=4.0, cal_s=8.0)
        path = folder / f"rec{i}.npz"
        sim.save_session(path, d)
        s = kneejax.load_session(path)
        out.append((str(path), s, truth_calibration(d)))
    return out


def test_bucket_lengths_and_group_sizes():
    assert batching.bucket_length(1) == batching.BUCKET_BASE
    assert batching.bucket_length(batching.BUCKET_BASE) == batching.BUCKET_BASE
    assert batching.bucket_length(batching.BUCKET_BASE + 1) == 2 * batching.BUCKET_BASE
    # 1.5-10 min at 100-128 Hz: four shapes
    lengths = {batching.bucket_length(int(m * 60 * fs)) for m in np.linspace(1.5, 10, 50) for fs in (100, 128)}
    assert len(lengths) == 4 and max(lengths) <= batching.PIECE
    assert batching.group_size(1 << 14) == batching.PIECE >> 14
    assert batching.group_size(batching.PIECE) == 1
    assert batching.group_size(batching.PIECE, n_devices=2) == 2 and batching.group_size(1 << 15, n_devices=3) == 6


@pytest.mark.parametrize("n", [1, 8192, 8193, 9216, 9217, 16385, 86_400, 131_073, 460_800, 10**7 + 3])
def test_fine_buckets_hold_a_recording_with_at_most_an_eighth_more_samples(n):
    length = batching.fine_bucket_length(n)
    assert length >= n and (length <= max(batching.BUCKET_BASE, n * 9 / 8))
    assert batching.fine_bucket_length(length) == length  # a bucket's own length is not padded again
    assert len({batching.fine_bucket_length(m) for m in range(n, 2 * n + 1, max(1, n // 97))}) <= 9  # 8 per doubling


def test_fine_buckets_by_hand():
    assert [batching.fine_bucket_length(n) for n in (2948, 8193, 11_082, 16_384, 16_385, 86_400)] == [
        8192, 9216, 11_264, 16_384, 18_432, 90_112]


def test_padded_fields_mark_the_padding_invalid(cohort):
    _, s, _ = cohort[0]
    row = batching.padded_fields(s, batching.bucket_length(s.n))
    assert row["valid"].sum() == s.n and not row["valid"][s.n:].any()
    np.testing.assert_array_equal(row["thigh_gyr"][s.n:], np.broadcast_to(row["thigh_gyr"][s.n - 1], row["thigh_gyr"][s.n:].shape))
    with pytest.raises(ValueError, match="do not fit"):
        batching.padded_fields(s, s.n - 1)


def test_one_recording_is_estimated_padded_to_its_bucket(cohort):
    """``kneejax.estimate`` pads a recording to its bucket's length and cuts the result back: the
    unpadded call's angles to float rounding, and a recording of another length in the bucket
    calls the program already compiled."""
    _, s, c = cohort[0]
    sig = kneejax.Signals.from_session(kneejax.with_orientation(s))
    assert batching.fine_bucket_length(s.n) > s.n
    got, want = kneejax.estimate(sig, c), estimate_one(sig, c, kneejax.Params.default())
    assert got.fe.shape == want.fe.shape == (s.n,)
    assert _max_diff(got, want) < TOL_DEG
    np.testing.assert_array_equal(np.asarray(got.update), np.asarray(want.update))
    np.testing.assert_array_equal(np.asarray(got.since_update), np.asarray(want.since_update))
    for k in ("longest_gap_s", "update_share", "calibration_residual"):
        assert float(getattr(got, k)) == pytest.approx(float(getattr(want, k)), rel=1e-6), k
    assert bool(got.result == want.result)
    shorter = kneejax.Signals.from_session(kneejax.with_orientation(s), 0, s.n - 101)
    programs = estimate_one._cache_size()
    r = kneejax.estimate(shorter, c)
    assert estimate_one._cache_size() == programs  # only the small pad and cut compiled for the new length
    assert r.fe.shape == (s.n - 101,) and r.status == "successful"


@pytest.fixture(scope="module")
def plain(cohort):
    return [kneejax.estimate(s, c) for _, s, c in cohort]


def _max_diff(a, b) -> float:
    return max(float(np.max(np.abs(np.asarray(getattr(a, k)) - np.asarray(getattr(b, k))))) for k in ("fe", "ie", "aa"))


def test_cohort_equals_plain_path(cohort, plain):
    sessions = [s for _, s, _ in cohort]
    results = kneejax.estimate_cohort(sessions, [c for _, _, c in cohort])
    for s, r, r0 in zip(sessions, results, plain):
        assert r.fe.shape == (s.n,)
        assert _max_diff(r, r0) < TOL_DEG
        np.testing.assert_array_equal(np.asarray(r.case1a), np.asarray(r0.case1a))
        assert float(r.longest_gap_s) == pytest.approx(float(r0.longest_gap_s))
        assert float(r.update_share) == pytest.approx(float(r0.update_share))
        assert bool(r.result == r0.result)


def test_sharded_over_two_devices_equals_unsharded(cohort, plain, tmp_path):
    """Two host devices (XLA_FLAGS) in a fresh process: the batch is split over both, same angles."""
    paths = [p for p, _, _ in cohort]
    cals = {f"{i}_{k}": np.asarray(getattr(c, k)) for i, (_, _, c) in enumerate(cohort) for k in ("a0_thigh", "a0_shank", "n_thigh", "n_shank")}
    np.savez(tmp_path / "cal.npz", **cals)
    want = {f"{i}_{k}": np.asarray(getattr(r, k)) for i, r in enumerate(plain) for k in ("fe", "ie", "aa")}
    np.savez(tmp_path / "want.npz", **want)
    script = textwrap.dedent(f"""
        import numpy as np, jax, kneejax
        from kneejax import batching
        from kneejax.calibration import Calibration
        assert jax.device_count() == 2, jax.devices()
        sharding, n = batching.recording_sharding()
        assert n == 2 and len(sharding.mesh.devices) == 2
        paths = {paths!r}
        c = np.load({str(tmp_path / "cal.npz")!r}); w = np.load({str(tmp_path / "want.npz")!r})
        cals = [Calibration(**{{k: c[f"{{i}}_{{k}}"] for k in ("a0_thigh", "a0_shank", "n_thigh", "n_shank")}}) for i in range(len(paths))]
        results = kneejax.estimate_cohort([kneejax.load_session(p) for p in paths], cals)
        worst = max(float(np.max(np.abs(np.asarray(getattr(r, k)) - w[f"{{i}}_{{k}}"]))) for i, r in enumerate(results) for k in ("fe", "ie", "aa"))
        print("worst", worst)
        assert worst < {TOL_DEG}, worst
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", PYTHONPATH=ROOT, JAX_PLATFORMS="cpu")
    run = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stdout + run.stderr


def _options(**extra):
    from kneejax.cli import build_parser
    from kneejax.outputs import EstimateOptions

    return EstimateOptions.from_mapping(vars(build_parser().parse_args(["estimate", "x", "--out-dir", "y", *extra.get("argv", [])])))


def test_batch_pipeline_equals_single_file_path_and_resumes(cohort, tmp_path):
    """estimate_files writes what estimate_file writes (same records, angles to 1e-4 deg), keeps
    going past a bad file, and a batch stopped after its first output loses nothing on a rerun."""
    cal = cohort[0][2]
    options = _options()
    files = [p for p, _, _ in cohort]
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    jobs = [(p, str(tmp_path / "batch" / (os.path.basename(p)[:-4] + ".csv"))) for p in files]
    jobs.insert(1, (str(bad), str(tmp_path / "batch" / "bad.csv")))
    inputs = [p for p, _ in jobs]

    # stopped right after its first output: that output is complete, nothing else half-written
    for first in estimate_files(jobs, options, cal, inputs):
        if first.status == "ok":
            break
    written = sorted(os.listdir(tmp_path / "batch"))
    assert written == sorted([os.path.basename(first.out), os.path.basename(first.out) + ".json"]), written
    # the rerun does the rest: up_to_date skips what is there
    deps = []
    todo = [(p, o) for p, o in jobs if not up_to_date(p, o, deps, options)]
    assert [p for p, _ in todo] == [p for p, _ in jobs if p != first.path]
    outcomes = {o.path: o for o in estimate_files(todo, options, cal, inputs)}
    assert outcomes[str(bad)].status == "FAILED" and "bad.npz" in outcomes[str(bad)].detail
    assert not (tmp_path / "batch" / "bad.csv").exists()
    for path, out in jobs:
        if path == str(bad):
            continue
        assert up_to_date(path, out, deps, options)
        single = tmp_path / "single" / os.path.basename(out)
        estimate_file(path, str(single), options, cal, inputs)
        a = np.loadtxt(out, delimiter=",", skiprows=1)
        b = np.loadtxt(single, delimiter=",", skiprows=1)
        assert a.shape == b.shape
        np.testing.assert_array_equal(a[:, [0, 4, 5, 6]], b[:, [0, 4, 5, 6]])
        assert np.max(np.abs(a[:, 1:4] - b[:, 1:4])) <= TOL_DEG + 1e-9  # the CSV's last digit at most
        with open(record_path(out)) as f1, open(record_path(str(single))) as f2:
            assert json.load(f1) == json.load(f2)


def test_progress_bars_only_on_a_terminal_and_not_quiet(monkeypatch):
    import io

    from kneejax import progress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr(progress, "_settings", {"quiet": None})
    monkeypatch.delenv("KNEEJAX_QUIET", raising=False)
    assert not progress.shown(io.StringIO())
    assert progress.shown(Tty())
    monkeypatch.setenv("KNEEJAX_QUIET", "1")
    assert not progress.shown(Tty())
    monkeypatch.delenv("KNEEJAX_QUIET")
    progress.set_quiet(True)
    assert not progress.shown(Tty())
    assert list(progress.iterate(range(3))) == [0, 1, 2]  # no bar: the plain iterable
    tty = Tty()
    monkeypatch.setattr(progress.sys, "stderr", tty)
    progress.set_quiet(False)
    assert list(progress.iterate(range(3), desc="x")) == [0, 1, 2]
    assert "0/3" in tty.getvalue() and "?" in tty.getvalue()  # a tqdm bar was drawn, with a count and its ETA


def _batch_as_single_files(paths, tmp_path, argv=()):
    """Outcomes of one batch of ``paths`` (default options, or ``argv``'s), each ok and its angles
    those of the single-file path (time and the last columns equal, angles within TOL_DEG)."""
    jobs = [(p, str(tmp_path / "batch" / (os.path.basename(p)[:-4] + ".csv"))) for p in paths]
    options, inputs = _options(argv=list(argv)), list(paths)
    outcomes = {o.path: o for o in estimate_files(jobs, options, None, inputs)}
    assert [outcomes[p].status for p in inputs] == ["ok"] * len(inputs), [outcomes[p].detail for p in inputs]
    for path, out in jobs:
        single = tmp_path / "single" / os.path.basename(out)
        estimate_file(path, str(single), options, None, inputs)
        a, b = (np.loadtxt(f, delimiter=",", skiprows=1) for f in (out, single))
        np.testing.assert_array_equal(a[:, [0, 4, 5, 6]], b[:, [0, 4, 5, 6]])
        assert np.max(np.abs(a[:, 1:4] - b[:, 1:4])) <= TOL_DEG + 1e-9
    return outcomes


def test_batch_estimates_again_where_the_paper_s_updates_disagree(cohort, tmp_path, monkeypatch):
    """No --correction: a paper-calibrated recording whose updates do not agree as a hinge's (made
    so here; kneejax.hinge_agreement) is estimated again with ``standing``, in a batch as in a
    single file; the one whose updates agree keeps the paper's."""
    import equinox as eqx

    from kneejax import api, batch_mode, outputs
    from kneejax.hinge_agreement import UpdateAgreement
    from kneejax.uncertainty import PAPER_MODEL, prior_cov

    (p0, _, cal0), (p1, _, cal1) = cohort[0], cohort[2]
    paper_cov = jnp.asarray(prior_cov(PAPER_MODEL), jnp.float32)  # as kneejax.calibrate's paper calibration
    own = {p: eqx.tree_at(lambda c: c.axis_cov, c, paper_cov) for p, c in ((p0, cal0), (p1, cal1))}
    monkeypatch.setattr(outputs, "calibrate", lambda session, *a, **k: own[session.source])
    monkeypatch.setattr(batch_mode, "calibration_group", lambda: 1)

    def judged(session, result):
        return UpdateAgreement(5.0, 10) if session.source == p0 else UpdateAgreement(0.1, 10)

    monkeypatch.setattr(api, "recording_agreement", judged)  # kneejax.api.judge's, in batch mode and single files
    outcomes = _batch_as_single_files((p0, p1), tmp_path)
    assert "correction: standing (the paper's updates disagree by 5.0 deg RMS" in "\n".join(outcomes[p0].lines)
    assert "correction: paper;" in "\n".join(outcomes[p1].lines)
    # the knee shown to be no hinge reports a person's uncertainty (kneejax.uncertainty.NOT_A_HINGE_MODEL)
    assert "1 sigma: the axes against anatomical ones" in "\n".join(outcomes[p0].lines)
    assert "1 sigma: the flexion-only fit's axes" in "\n".join(outcomes[p1].lines)
    # a named correction is kept; its knee is tested for the uncertainty alone (kneejax.api.hinge_test),
    # from its own estimate (paper) or from a paper estimate made beside it (standing)
    for name in ("paper", "standing"):
        named = _batch_as_single_files((p0, p1), tmp_path / name, argv=["--correction", name])
        text0, text1 = ("\n".join(named[p].lines) for p in (p0, p1))
        assert f"correction: {name} (named; the paper's updates disagree by 5.0 deg RMS" in text0
        assert "1 sigma: the axes against anatomical ones" in text0
        assert f"correction: {name};" in text1 and "1 sigma: the flexion-only fit's axes" in text1


def test_batch_gives_each_recording_its_default_correction(cohort, tmp_path, monkeypatch):
    """No --correction: in one batch a recording calibrated the paper's way gets the paper's
    correction and one calibrated from its ordinary movement ``tracked``
    (kneejax.default_correction): one vmapped call per correction, each as the single-file path."""
    import equinox as eqx

    from kneejax import batch_mode, outputs

    (p0, _, cal0), (p1, _, cal1) = cohort[0], cohort[2]
    moved = eqx.tree_at(lambda c: c.movement, cal1, jnp.asarray(1.0))  # as from calibrate_movement
    own = {p0: cal0, p1: moved}
    monkeypatch.setattr(outputs, "calibrate", lambda session, *a, **k: own[session.source])
    monkeypatch.setattr(batch_mode, "calibration_group", lambda: 1)  # one by one on an accelerator too
    outcomes = _batch_as_single_files((p0, p1), tmp_path)
    assert "correction: paper;" in "\n".join(outcomes[p0].lines)
    assert "correction: tracked (the default" in "\n".join(outcomes[p1].lines)
