"""The agreement of the paper's updates (kneejax.hinge_agreement) and the default estimate built on it."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import kneejax
from kneejax.corrections import name_of
from kneejax.hinge_agreement import AGREEMENT_DEG, MIN_PAIRS, UpdateAgreement, update_agreement

FS = 100.0


def _turn_z(deg):
    """Unit quaternion (w, x, y, z) of a turn by ``deg`` about z."""
    h = np.radians(deg) / 2
    return np.array([np.cos(h), 0.0, 0.0, np.sin(h)])


def _runs(n, starts, length):
    update = np.zeros(n)
    for s in starts:
        update[s:s + length] = 1.0
    return update


def test_updates_that_alternate_between_two_corrections_disagree_by_their_angle():
    """Runs of 10 update samples every 0.3 s whose corrections alternate between the identity and a
    4 deg turn: every consecutive pair differs by 4 deg, so the RMS is 4 deg, over one pair fewer
    than runs; a run's inside does not count (only the middles of runs are compared)."""
    n, starts = 3000, list(range(100, 2900, 30))
    corr = np.tile(_turn_z(0.0), (n, 1))
    for k, s in enumerate(starts):
        if k % 2:
            corr[s:s + 10] = _turn_z(4.0)
    got = update_agreement(corr, _runs(n, starts, 10), FS)
    assert got.pairs == len(starts) - 1
    assert got.rms_deg == pytest.approx(4.0, abs=1e-5)
    assert not got.agrees
    # the same corrections, constant inside each run and between: no disagreement at all
    same = update_agreement(np.tile(_turn_z(4.0), (n, 1)), _runs(n, starts, 10), FS)
    assert same.rms_deg == pytest.approx(0.0, abs=1e-6) and same.agrees


def test_pairs_farther_apart_than_the_window_and_excluded_windows_are_left_out():
    n = 3000
    corr = np.tile(_turn_z(0.0), (n, 1))
    starts = list(range(100, 2900, 150))  # 1.5 s apart: beyond WINDOW_S
    for k, s in enumerate(starts):
        if k % 2:
            corr[s:s + 10] = _turn_z(10.0)
    far = update_agreement(corr, _runs(n, starts, 10), FS)
    assert far.pairs == 0 and np.isnan(far.rms_deg) and far.agrees  # no evidence: taken to agree
    assert update_agreement(corr, _runs(n, starts, 10), FS, window_s=2.0).rms_deg == pytest.approx(10.0, abs=1e-5)
    close = list(range(100, 400, 30))  # 10 runs 0.3 s apart, then the still window and hinge_cal over them
    corr[close[1::2][0]:close[-1] + 10] = _turn_z(3.0)
    excluded = update_agreement(corr, _runs(n, close, 10), FS, exclude=((0, 400), None))
    assert excluded.pairs == 0
    assert update_agreement(np.tile(_turn_z(0.0), (n, 1)), np.zeros(n), FS).pairs == 0


def test_a_few_pairs_are_no_evidence_and_the_limit_is_inclusive():
    assert UpdateAgreement(AGREEMENT_DEG, MIN_PAIRS).agrees
    assert not UpdateAgreement(AGREEMENT_DEG + 0.01, MIN_PAIRS).agrees
    assert UpdateAgreement(10.0, MIN_PAIRS - 1).agrees
    assert UpdateAgreement(float("nan"), 0).agrees


@pytest.mark.parametrize("path", ["data/combined.npz", "data/pure_aa.npz"])
def test_the_knee_analog_keeps_the_paper_s_correction(path):
    """The analog is a hinge: its updates agree (0.2-0.3 deg), and the default estimate is the
    paper's, unchanged."""
    s = kneejax.load_session(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = kneejax.calibrate(s)
    done = kneejax.estimate_default(s, cal)
    assert name_of(done.params.correction) == "paper"
    assert done.agreement.pairs >= MIN_PAIRS and done.agreement.rms_deg < 0.5 * AGREEMENT_DEG
    np.testing.assert_array_equal(np.asarray(done.result.angles), np.asarray(kneejax.estimate(s, cal).angles))


def test_a_calibration_from_movement_is_not_judged():
    """Its default is ``tracked`` (kneejax.default_correction): nothing to judge."""
    import equinox as eqx
    import jax.numpy as jnp

    s = kneejax.load_session("data/pure_fe.npz")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = kneejax.calibrate(s)
    moved = eqx.tree_at(lambda c: c.movement, cal, jnp.asarray(1.0))
    calls = []
    done = kneejax.estimate_default(s, moved, run=lambda *a: calls.append(a[2]) or "result")
    assert done.agreement is None and done.result == "result" and name_of(done.params.correction) == "tracked"
    assert len(calls) == 1


@pytest.mark.parametrize("named, runs", [("paper", 0), ("standing", 1), ("tracked", 1)])
def test_a_named_correction_s_knee_is_tested_from_a_paper_estimate(named, runs, monkeypatch):
    """kneejax.api.hinge_test: the estimate with a named correction is kept; the paper's updates
    that test its knee come from it where it is the paper's, else from one more estimate with the
    paper's correction and the same thresholds; a calibration from movement is not tested."""
    import dataclasses

    import equinox as eqx
    import jax.numpy as jnp

    from kneejax import api

    s = kneejax.load_session("data/pure_fe.npz")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = kneejax.calibrate(s)
    tested = {"named's": UpdateAgreement(1.0, 5), "paper's": UpdateAgreement(2.0, 5)}  # which estimate was judged
    monkeypatch.setattr(api, "recording_agreement", lambda session, result: tested[result])
    params = dataclasses.replace(kneejax.Params.default(), correction=kneejax.corrections.from_name(named), acc_tol=0.05)
    calls = []

    def run(session, calibration, p):
        calls.append(p)
        return "paper's"

    got = api.hinge_test(s, cal, "named's", params, run=run)
    assert got == tested["named's" if runs == 0 else "paper's"] and len(calls) == runs
    assert all(name_of(p.correction) == "paper" and p.acc_tol == 0.05 for p in calls)
    moved = eqx.tree_at(lambda c: c.movement, cal, jnp.asarray(1.0))
    assert api.hinge_test(s, moved, "named's", params, run=run) is None and len(calls) == runs
