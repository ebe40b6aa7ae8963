"""Automatic calibration windows (kneejax.windows) on a simulated session with known truth."""

import re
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
    n = 4000
    d = {"fs": fs}
    for seg in ("thigh", "shank"):
        acc = np.tile(up, (n, 1)) + 0.02 * rng.standard_normal((n, 3))
        gyr = 0.005 * rng.standard_normal((n, 3))
        # 2-4 s: upright rest; 5-17 s: flexing about x (the hinge); 20-38 s: thigh horizontal, at rest
        tt = np.arange(500, 1700) / fs
        gyr[500:1700, 0] = 3.0 * np.sin(2 * np.pi * 1.0 * tt)
        gyr[500:1700, 1:] += 0.2 * rng.standard_normal((1200, 2))
        acc[:200] += 3.0 * rng.standard_normal((200, 3))  # moving at first
        acc[1700:2000] += 3.0 * rng.standard_normal((300, 3))
        if seg == "thigh":
            acc[2000:3800] = fwd + 0.02 * rng.standard_normal((1800, 3))
        acc[3800:] += 3.0 * rng.standard_normal((200, 3))
        d[f"{seg}_acc"], d[f"{seg}_gyr"] = acc, gyr
    out, rep = windows.fill_windows(d)
    assert 200 <= out["still"][0] < out["still"][1] <= 500
    assert 450 <= out["hinge_cal"][0] and out["hinge_cal"][1] <= 1750
    assert any("rejected" in n for n in rep.notes)
    # without the hinge window, the movement's mean pose (upright) rejects the sitting too
    out, rep = windows.fill_windows(d, hinge_options={"min_s": 30.0})
    assert rep.hinge_cal is None and rep.still_reference == "movement"
    assert 200 <= out["still"][0] < out["still"][1] <= 500


def test_no_movement_or_rest_is_a_clear_error():
    n, fs = 2000, 100.0
    rng = np.random.default_rng(0)
    still = {"fs": fs, "thigh_gyr": 0.001 * rng.standard_normal((n, 3)), "shank_gyr": 0.001 * rng.standard_normal((n, 3)),
             "thigh_acc": np.tile([0, 0, 9.81], (n, 1)), "shank_acc": np.tile([0, 0, 9.81], (n, 1))}
    with pytest.raises(kneejax.SessionError, match="rec.csv: field 'hinge_cal': no 8 s stretch.*no movement to calibrate"):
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


# --------------------------------------------------------------------------- recordings shaped like real ones
# a stand at the start, then movement; with or without a flexion-only movement (tests/leg_recordings.py)
from leg_recordings import leg_recording  # noqa: E402

FS = 100.0


@pytest.fixture(scope="module")
def stand_walk():
    """5 s stand, then 40 s of walking: no flexion-only movement anywhere."""
    return leg_recording([("stand", 5), ("walk", 40)], seed=3)


@pytest.fixture(scope="module")
def stand_flex_walk():
    """5 s stand, 20 s of flexion-only movement, then 30 s of walking."""
    return leg_recording([("stand", 5), ("flexion", 20), ("walk", 30)], seed=4)


def _bare(d, *keep):
    return {k: v for k, v in d.items() if k not in ("still", "hinge_cal") or k in keep}


def _inside(w, span, tol=0):
    return span[0] - tol <= w[0] < w[1] <= span[1] + tol


def test_still_without_hinge_cal_is_detected_not_a_crash(stand_flex_walk):
    """A session with ``still`` but without ``hinge_cal`` (the old code reused the sample count for
    the detector's notes and stopped with "The truth value of an empty array is ambiguous")."""
    d = dict(_bare(stand_flex_walk), still=np.array([20, 480]))
    out, rep = windows.fill_windows(d, source="rec")
    assert tuple(out["still"]) == (20, 480) and rep.still_source == "given"
    assert rep.hinge_source == "detected"
    assert _inside(rep.hinge_cal, stand_flex_walk["sim_parts"][1], tol=int(0.5 * FS))
    assert rep.hinge_cal[1] - rep.hinge_cal[0] >= 15 * FS


@pytest.mark.parametrize("given", ["none", "still", "hinge_cal", "both"])
def test_every_combination_with_a_flexion_movement(stand_flex_walk, given):
    d = _bare(stand_flex_walk)
    parts = stand_flex_walk["sim_parts"]
    still, hinge = (20, 480), (int(parts[1][0]) + 100, int(parts[1][1]) - 100)
    kw = {"still": still if given in ("still", "both") else None, "hinge_cal": hinge if given in ("hinge_cal", "both") else None}
    out, rep = windows.fill_windows(d, source="rec", **kw)
    assert rep.calibration_movement == windows.FLEXION and str(out[windows.CALIBRATION_MOVEMENT]) == windows.FLEXION
    assert _inside(out["still"], parts[0], tol=int(0.25 * FS)) and out["still"][1] - out["still"][0] >= 4 * FS
    assert _inside(out["hinge_cal"], parts[1], tol=int(0.5 * FS))
    assert rep.still_source == ("given" if kw["still"] else "detected")
    assert rep.hinge_source == ("given" if kw["hinge_cal"] else "detected")
    kneejax.validate_session(out, source="rec")


@pytest.mark.parametrize("given", ["none", "still"])
def test_walking_only_goes_on_without_hinge_cal(stand_walk, given):
    """No flexion-only movement: no hinge_cal, the session marked for a calibration from ordinary
    movement, the still window found in the stand (compared with the movement's mean pose)."""
    d = _bare(stand_walk)
    out, rep = windows.fill_windows(d, still=(20, 480) if given == "still" else None, source="rec")
    assert "hinge_cal" not in out and rep.hinge_cal is None and rep.hinge_source == "none"
    assert rep.calibration_movement == windows.ORDINARY and str(out[windows.CALIBRATION_MOVEMENT]) == windows.ORDINARY
    assert _inside(out["still"], stand_walk["sim_parts"][0], tol=int(0.25 * FS))
    assert rep.hinge_residual > 0.05  # walking's IE and AA do not follow FE: far from a hinge
    assert any("no flexion-only movement" in n for n in rep.notes)
    assert "hinge_cal  none" in rep.describe()
    if given == "none":
        assert rep.still_reference == "movement"


def test_walking_only_given_hinge_cal_is_kept(stand_walk):
    out, rep = windows.fill_windows(_bare(stand_walk), hinge_cal=(600, 2600), source="rec")
    assert tuple(out["hinge_cal"]) == (600, 2600) and rep.hinge_source == "given"
    assert _inside(out["still"], stand_walk["sim_parts"][0], tol=int(0.25 * FS))


def test_no_flexion_movement_is_a_clear_error_where_the_calibration_needs_one(stand_walk):
    """Through the readers (load_recording_dict): the session loads without hinge_cal; the paper's
    calibration then says what was not found and what to do."""
    from kneejax.readers import load_recording_dict

    session, report = load_recording_dict(_bare(stand_walk), "walk.npz")
    assert session.hinge_cal is None and report.calibration_movement == windows.ORDINARY
    with pytest.raises(kneejax.SessionError) as e:
        kneejax.calibrate(session, "paper")
    msg = str(e.value)
    assert msg.startswith("walk.npz: field 'hinge_cal': no flexion-only movement found"), msg
    assert "--hinge START:STOP" in msg and "--calibration" in msg


def test_landings_are_not_flexion_only():
    d = leg_recording([("stand", 5), ("land", 40)], seed=5)
    out, rep = windows.fill_windows(_bare(d), source="rec")
    assert rep.hinge_cal is None and _inside(out["still"], d["sim_parts"][0], tol=int(0.25 * FS))


def test_hinge_residual_tells_a_hinge_from_a_knee_with_its_own_ie_aa(stand_flex_walk):
    (a, b), (c, e) = stand_flex_walk["sim_parts"][1], stand_flex_walk["sim_parts"][2]
    g_t, g_s = stand_flex_walk["thigh_gyr"], stand_flex_walk["shank_gyr"]
    assert windows.hinge_residual(g_t[a:b], g_s[a:b], FS) < 0.02
    assert windows.hinge_residual(g_t[c:e], g_s[c:e], FS) > 0.06
    # a pure hinge with noise-free rates: the constraint holds exactly, whatever the mounting
    clean = leg_recording([("flexion", 12)], seed=8, gyr_noise=0.0)
    assert windows.hinge_residual(clean["thigh_gyr"], clean["shank_gyr"], FS) < 2e-3


@pytest.mark.parametrize("rate", [0.0, 0.03])
def test_no_usable_movement_names_hinge_cal(rate):
    """All still, or movement too small to calibrate (a sway of 0.03 rad/s): no output, a clear error."""
    n = int(30 * FS)
    rng = np.random.default_rng(2)
    t = np.arange(n) / FS
    sway = rate * np.sin(2 * np.pi * 0.5 * t)[:, None] * np.array([1.0, 0.3, 0.0])
    d = {"fs": FS, "thigh_acc": np.tile([0, 0, 9.81], (n, 1)) + 0.01 * rng.standard_normal((n, 3)),
         "shank_acc": np.tile([0, 0, 9.81], (n, 1)) + 0.01 * rng.standard_normal((n, 3)),
         "thigh_gyr": sway + 0.005 * rng.standard_normal((n, 3)), "shank_gyr": sway + 0.005 * rng.standard_normal((n, 3))}
    for kw in ({}, {"still": (0, 500)}):
        with pytest.raises(kneejax.SessionError) as e:
            windows.fill_windows(d, source="rest.npz", **kw)
        msg = str(e.value)
        assert msg.startswith("rest.npz: field 'hinge_cal': no 8 s stretch where both segments turn"), msg
        assert "no movement to calibrate the hinge axes from" in msg


def test_one_still_segment_is_named():
    """The thigh flexes, the shank hardly turns (a sit-to-stand's shank): the error names the shank
    and each segment's largest rate, and says what the recording needs instead."""
    n = int(30 * FS)
    rng = np.random.default_rng(3)
    t = np.arange(n) / FS
    flex = 1.2 * np.sin(2 * np.pi * 0.25 * t)[:, None] * np.array([1.0, 0.0, 0.0])
    d = {"fs": FS, "thigh_acc": np.tile([0, 0, 9.81], (n, 1)) + 0.01 * rng.standard_normal((n, 3)),
         "shank_acc": np.tile([0, 0, 9.81], (n, 1)) + 0.01 * rng.standard_normal((n, 3)),
         "thigh_gyr": flex + 0.005 * rng.standard_normal((n, 3)), "shank_gyr": 0.05 * flex + 0.005 * rng.standard_normal((n, 3))}
    with pytest.raises(kneejax.SessionError) as e:
        windows.fill_windows(d, source="sts.npz", still=(0, 500))
    msg = str(e.value)
    assert msg.startswith("sts.npz: field 'hinge_cal': no 8 s stretch where both segments turn at 0.1 rad/s"), msg
    most = re.search(r"the most over any 8 s: thigh ([0-9.]+), shank ([0-9.]+) rad/s", msg)
    assert most, msg
    # RMS of 1.2 sin(.) over whole periods: 1.2 / sqrt(2) = 0.85 rad/s, the shank's 5% of it
    assert abs(float(most[1]) - 0.85) < 0.03 and abs(float(most[2]) - 0.0425) < 0.005, msg
    assert "only the thigh moves, the shank stays nearly still" in msg and "hinge_cal" in msg, msg


def test_moving_throughout_names_still(stand_walk):
    d = {k: (v[600:] if np.ndim(v) and len(v) == len(stand_walk["thigh_gyr"]) else v) for k, v in _bare(stand_walk).items()}
    for kw in ({}, {"hinge_cal": (0, 1000)}):
        with pytest.raises(kneejax.SessionError, match="rec: field 'still': no stretch of 1.5 s where both IMUs are at rest"):
            windows.fill_windows(d, source="rec", **kw)


def test_gyro_bias_comes_from_rest(stand_walk):
    d = _bare(stand_walk)
    biased = dict(d, thigh_gyr=d["thigh_gyr"] + np.radians([1.5, -1.0, 0.5]))
    _, arr = windows._arrays(biased, "rec")
    b = windows.gyro_bias(arr, FS)
    assert np.allclose(np.degrees(b["thigh"]), [1.5, -1.0, 0.5], atol=0.1) and np.allclose(b["shank"], 0, atol=np.radians(0.1))


@pytest.mark.parametrize("movement", ["walking", "drop_landing", "cutting"])
def test_simulated_human_recordings(movement):
    """kneejax.sim_human's recordings of the kind real ones are: a stand, then sports or walking."""
    sh = pytest.importorskip("kneejax.sim_human", reason="kneejax.sim_human (the human-leg simulator) is not in this tree")
    for seed in (1, 2):
        d = sh.simulate_human(movement, seed=seed, duration_s=30)
        stand = d["still"]
        for still in (None, tuple(int(x) for x in stand)):
            out, rep = windows.fill_windows(_bare(d), still=still, source=movement)
            assert rep.hinge_cal is None and "hinge_cal" not in out, rep.describe()
            assert rep.still[1] - rep.still[0] >= 1.5 * FS
        # with a flexion-only movement after the stand, that is the hinge window
        d = sh.simulate_human(movement, seed=seed, duration_s=30, calibration_movement=True)
        out, rep = windows.fill_windows(_bare(d), still=tuple(int(x) for x in d["still"]), source=movement)
        (a, b), (c, e) = rep.hinge_cal, d["hinge_cal"]
        assert rep.hinge_source == "detected" and min(b, e) - max(a, c) >= 0.8 * (e - c), (rep.describe(), d["hinge_cal"])
