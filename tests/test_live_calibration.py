"""A live session's own calibration (kneejax.live_calibration): a stand, then movement, then the
angles; the calibration taken is the movement calibration of what was kept, and the estimator's
state after it is that of a run from the first sample."""

from __future__ import annotations

import numpy as np
import pytest
from session_cut import SIGNALS, cut_signals

import kneejax
from kneejax import live as L
from kneejax.live_calibration import CalibratingEstimator, LiveCalibrationOptions, axis_angle_deg, axis_sigma_deg, calibrate_kept
from kneejax.stream_pairing import Block, estimator_for, layout_of

#: seconds of the fixture session fed: its stand, its flexion movement, its first trials
SECONDS = 45.0


@pytest.fixture(scope="module")
def fed(fe_session):
    """The fixture session's first SECONDS fed in blocks of 10 to a calibrating estimator:
    (session prefix, estimator, angles, flags, phases after each block)."""
    _, s, _ = fe_session
    n = int(SECONDS * s.fs)
    part = cut_signals(s, 0, n, hinge_cal=None)
    layout = layout_of("s", 13)  # as kneejax.lsl.replay streams it: the CLI test below reuses the programs
    rows = [np.concatenate([getattr(part, f"{side}_{q}") for q in ("acc", "gyr", "mag", "quat")], 1) for side in ("thigh", "shank")]
    params = kneejax.Params()
    est = CalibratingEstimator(part.fs, (layout, layout), lambda cal: estimator_for(cal, params, part.fs, (layout, layout)),
                               sizes=(10, 1), options=LiveCalibrationOptions(min_movement_s=10.0, attempt_every_s=5.0, settle_deg=1.0))
    angles, flags, phases = [], [], []
    for a in range(0, n, 10):
        b = min(a + 10, n)
        _, x, f = est.feed(Block(np.arange(a, b) / part.fs, (rows[0][a:b], rows[1][a:b]), np.zeros(b - a, np.int64)))
        angles.append(x)
        flags.append(f)
        phases.append(est.phase)
    return part, est, np.concatenate(angles), np.concatenate(flags), phases


def test_the_phases_go_stand_movement_running_and_the_angles_flow_after(fed):
    part, est, angles, flags, phases = fed
    order = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert order == ["stand", "movement", "running"]
    calibrating = (flags & L.FLAGS.calibrating) > 0
    start = int(np.argmin(calibrating))
    assert start > 0 and calibrating[:start].all() and not calibrating[start:].any()
    assert np.isnan(angles[:start]).all() and np.isfinite(angles[start:]).all()
    stand = est.stand
    # the whole stand, not its first 3 s: to the fixture's still window within the smoothing's 0.25 s
    assert abs(stand[0] - int(part.still[0])) <= 0.3 * part.fs and abs(stand[1] - int(part.still[1])) <= 0.3 * part.fs
    taken = [a for a in est.attempts if a.taken]
    assert len(taken) == 1 and est.attempts[-1].taken and not taken[0].warnings and taken[0].moved_deg <= 1.0
    assert start == taken[0].samples


def test_the_calibration_taken_is_the_movement_calibration_of_the_kept_samples(fed):
    part, est, *_ = fed
    n = est.attempts[-1].samples
    kept = cut_signals(part, 0, n, still=np.asarray(est.stand))
    plain = kneejax.calibrate(kept, "movement")
    for axis in ("n_thigh", "n_shank"):
        assert axis_angle_deg(getattr(plain, axis), getattr(est.calibration, axis)) < 0.5, axis  # the padded tail: ~nothing
    assert axis_sigma_deg(est.calibration, prior=False) < axis_sigma_deg(est.calibration)


def test_the_running_state_is_that_of_a_run_from_the_first_sample(fed):
    part, est, angles, flags, _ = fed
    start = int(np.argmin((flags & L.FLAGS.calibrating) > 0))
    ref, _ = L.replay(est.running.live, part, 10)
    np.testing.assert_allclose(angles[start:len(ref)], ref[start:], atol=1e-3)


def test_without_a_stand_nothing_is_calibrated_and_every_sample_says_so(fed):
    part, *_ = fed
    layout = layout_of("s", 10)
    est = CalibratingEstimator(part.fs, (layout, layout), lambda cal: None)
    a = int(part.still[1]) + 50
    rows = [np.concatenate([getattr(part, f"{side}_{q}")[a:a + 800] for q in ("acc", "gyr", "quat")], 1)
            for side in ("thigh", "shank")]
    rows[0][100:110] = np.nan
    _, x, f = est.feed(Block(np.arange(800) / part.fs, tuple(rows), np.zeros(800, np.int64)))
    assert est.phase == "stand" and np.isnan(x).all() and np.all(f & L.FLAGS.calibrating)
    np.testing.assert_array_equal((f & L.FLAGS.nonfinite) > 0, np.isin(np.arange(800), np.arange(100, 110)))


def test_calibrate_kept_leaves_bad_samples_out(fed):
    part, est, *_ = fed
    n = est.attempts[-1].samples
    d = {k: np.asarray(getattr(part, k)[:n], np.float64) for k in SIGNALS}
    finite = np.ones(n, bool)
    d["thigh_gyr"][n // 2:n // 2 + 5] = 1e3  # wild samples, marked bad: left out
    finite[n // 2:n // 2 + 5] = False
    a = calibrate_kept(d, part.fs, est.stand, finite, {})
    assert axis_angle_deg(a.n_thigh, est.calibration.n_thigh) < 0.5
