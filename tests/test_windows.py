"""Automatic calibration windows (kneejax.windows) on a simulated session with known truth."""

import warnings

import numpy as np
import pytest

import kneejax
from kneejax import sim, windows


@pytest.fixture(scope="module")
def sim_session():
    return sim.simulate_session("pure_fe", n_trials=2, seed=5)


def test_detected_windows_give_true_axes(sim_session):
    d = {k: v for k, v in sim_session.items() if k not in ("still", "hinge_cal")}
    out, rep = windows.fill_windows(d, source="sim")
    true_still = sim_session["still"]
    assert true_still[0] <= out["still"][0] < out["still"][1] <= true_still[1]
    assert out["still"][1] - out["still"][0] >= 0.8 * (true_still[1] - true_still[0])
    assert rep.still_source == rep.hinge_source == "detected"
    assert "still" in rep.describe() and "hinge_cal" in rep.describe()
    s = kneejax.validate_session(out, source="sim")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = kneejax.calibrate(s)
    for seg in ("thigh", "shank"):
        n = np.asarray(getattr(cal, f"n_{seg}"), np.float64)
        err = np.degrees(np.arccos(min(abs(float(n @ sim_session[f"sim_hinge_{seg}"])), 1.0)))
        assert err < 3.0, (seg, err)


def test_given_windows_are_kept(sim_session):
    d = dict(sim_session)
    out, rep = windows.fill_windows(d, hinge_cal=(1300, 4000))
    assert tuple(out["still"]) == tuple(d["still"]) and tuple(out["hinge_cal"]) == (1300, 4000)
    assert rep.still_source == rep.hinge_source == "given" and rep.hinge_score is None


def test_sitting_is_not_the_standing_pose():
    """Two still stretches: a short upright one and a long one with the thigh horizontal."""
    fs, rng = 100.0, np.random.default_rng(1)
    up, fwd = np.array([0, 0, 9.81]), np.array([9.81, 0, 0])
    n = 3000
    d = {"fs": fs}
    for seg in ("thigh", "shank"):
        acc = np.tile(up, (n, 1)) + 0.02 * rng.standard_normal((n, 3))
        gyr = 0.005 * rng.standard_normal((n, 3))
        # 2-4 s: upright rest; 5-10 s: flexing about x (the hinge); 12-28 s: thigh horizontal, at rest
        tt = np.arange(500, 1000) / fs
        gyr[500:1000, 0] = 3.0 * np.sin(2 * np.pi * 1.0 * tt)
        gyr[500:1000, 1:] += 0.2 * rng.standard_normal((500, 2))
        acc[:200] += 3.0 * rng.standard_normal((200, 3))  # moving at first
        acc[1000:1200] += 3.0 * rng.standard_normal((200, 3))
        if seg == "thigh":
            acc[1200:2800] = fwd + 0.02 * rng.standard_normal((1600, 3))
        acc[2800:] += 3.0 * rng.standard_normal((200, 3))
        d[f"{seg}_acc"], d[f"{seg}_gyr"] = acc, gyr
    out, rep = windows.fill_windows(d)
    assert 200 <= out["still"][0] < out["still"][1] <= 500
    assert 450 <= out["hinge_cal"][0] and out["hinge_cal"][1] <= 1050
    assert any("rejected" in n for n in rep.notes)


def test_no_movement_or_rest_is_a_clear_error():
    n, fs = 2000, 100.0
    rng = np.random.default_rng(0)
    still = {"fs": fs, "thigh_gyr": 0.001 * rng.standard_normal((n, 3)), "shank_gyr": 0.001 * rng.standard_normal((n, 3)),
             "thigh_acc": np.tile([0, 0, 9.81], (n, 1)), "shank_acc": np.tile([0, 0, 9.81], (n, 1))}
    with pytest.raises(kneejax.SessionError, match="hinge_cal.*give hinge_cal by hand"):
        windows.fill_windows(still, source="rec.csv")
    moving = dict(still, thigh_gyr=rng.standard_normal((n, 3)), shank_gyr=rng.standard_normal((n, 3)))
    with pytest.raises(kneejax.SessionError, match="rec.csv: field 'still': no stretch"):
        windows.fill_windows(moving, hinge_cal=(0, 500), source="rec.csv")


def _no_windows(d):
    return {k: v for k, v in d.items() if k not in ("still", "hinge_cal") and not k.startswith("sim_")}


@pytest.mark.parametrize(
    "change, field, words",
    [
        (lambda d: dict(d, shank_gyr=d["shank_gyr"][:-10]), "shank_gyr", ["samples, but thigh_gyr has"]),
        (lambda d: dict(d, fs=-128.0), "fs", ["positive"]),
        (lambda d: dict(d, thigh_gyr=np.where(np.arange(len(d["thigh_gyr"]))[:, None] == 10, np.nan, d["thigh_gyr"])), "thigh_gyr", ["NaN", "sample 10"]),
        (lambda d: dict(d, thigh_acc=d["thigh_acc"] / 9.81), "thigh_acc", ["units of g"]),
        (lambda d: dict(d, shank_gyr=np.degrees(d["shank_gyr"])), "shank_gyr", ["deg/s"]),
        (lambda d: dict(d, still=np.array([0.5, 300.2])), "still", ["not integer"]),
        (lambda d: dict(d, still=np.array([0, 300, 5, 6])), "still", ["shape (4,)"]),
        (lambda d: dict(d, hinge_cal=np.array([], np.int64)), "hinge_cal", ["shape (0,)"]),
    ],
)
def test_session_checks_run_before_detection(sim_session, change, field, words):
    d = change(_no_windows(sim_session))
    with pytest.raises(kneejax.SessionError) as e:
        windows.fill_windows(d, source="rec.npz")
    msg = str(e.value)
    assert msg.startswith(f"rec.npz: field '{field}'"), msg
    assert all(w in msg for w in words), msg
