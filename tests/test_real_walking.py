"""benchmarks/real_walking.py: the lab truth's conventions, the constant-frames floor, the sync check,
and one thigh-shank pair of the gaittoolbox recording end to end (skipped without ../shared)."""

from __future__ import annotations

import importlib.util
import json
import os
import sys
import types

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SHARED_DATA
from scipy.spatial.transform import Rotation

from kneejax.angles import decompose_xzy

_PATH = os.path.join(os.path.dirname(__file__), "..", "benchmarks", "real_walking.py")
_spec = importlib.util.spec_from_file_location("real_walking", _PATH)
rw = sys.modules.setdefault("real_walking", importlib.util.module_from_spec(_spec))  # dataclasses look their module up there
_spec.loader.exec_module(rw)

GAITTOOLBOX = os.path.join(SHARED_DATA, "gaittoolbox")


def _quats(rotations: Rotation) -> np.ndarray:
    return rotations.as_quat(scalar_first=True)


def _lab_pair(shank: Rotation):
    """A thigh frame equal to the lab world's and the given shank frames (segment -> world), as quaternions."""
    return _quats(Rotation.identity(len(shank))), _quats(shank)


@pytest.mark.parametrize("knee", ["right", "left"])
def test_rotation_about_lab_y_is_pure_flexion(knee):
    # lab y is the subject's left on both legs: a positive turn about it moves the ankle back
    deg = np.array([5.0, 30.0, 70.0])
    angles = rw.truth_angles(*_lab_pair(Rotation.from_euler("y", deg[:, None], degrees=True)), knee)
    np.testing.assert_allclose(angles, np.stack([deg, 0 * deg, 0 * deg], axis=1), atol=1e-9)


@pytest.mark.parametrize("knee, sign", [("right", 1.0), ("left", -1.0)])
def test_ie_and_aa_signs_follow_the_knee(knee, sign):
    # about the long axis z: the tibia's front (lab +x) turns to the left, medially on a right knee:
    # internal rotation there; about the posterior axis (-x): the ankle moves to the right
    # (laterally on a right knee): abduction. --knee left negates both, as estimate does.
    ie = rw.truth_angles(*_lab_pair(Rotation.from_euler("z", [[12.0]], degrees=True)), knee)
    aa = rw.truth_angles(*_lab_pair(Rotation.from_euler("x", [[-7.0]], degrees=True)), knee)
    np.testing.assert_allclose(ie, [[0.0, sign * 12.0, 0.0]], atol=1e-9)
    np.testing.assert_allclose(aa, [[0.0, 0.0, sign * 7.0]], atol=1e-9)


def test_truth_is_the_chain_in_kneejax_s_axes_whatever_the_leg_s_pose():
    # Ry(FE) Rz(IE) Rx(-AA) in the lab's axes (y left, z up, x anterior) is kneejax's
    # Rx(FE) Rz(IE) Ry(AA) (X left, Z up, Y posterior); the whole leg turned in the world changes nothing
    leg = Rotation.from_euler("zyx", [70.0, -20.0, 10.0], degrees=True)
    knee = Rotation.from_euler("YZX", [[40.0, 5.0, -3.0]], degrees=True)
    a = rw.truth_angles(_quats(leg * Rotation.identity(1)), _quats(leg * knee), "right")
    np.testing.assert_allclose(a, [[40.0, 5.0, 3.0]], atol=1e-9)


def test_decomposition_is_kneejax_s():
    k = Rotation.random(64, random_state=3)
    k = Rotation.from_rotvec(0.6 * k.as_rotvec() / np.linalg.norm(k.as_rotvec(), axis=1, keepdims=True))  # away from gimbal lock
    ours = rw.decompose_xzy(k.as_matrix())
    theirs = np.degrees(np.stack(decompose_xzy(jnp.asarray(_quats(k), jnp.float32)), axis=1))
    np.testing.assert_allclose(ours, theirs, atol=2e-3)


@pytest.mark.parametrize("knee", ["right", "left"])
def test_raw_segment_frames_of_a_standing_leg(knee):
    # hip above knee above ankle, the lateral markers to the side the leg is on: the lab's frames
    # are the world's (x anterior, y left, z up), on either leg
    side, out = ("L", 1.0) if knee == "left" else ("R", -1.0)
    at = {"HJC": [0.0, 0.0, 0.9], "KJC": [0.0, 0.0, 0.5], "AJC": [0.0, 0.0, 0.1], "KNE": [0.0, out * 0.05, 0.5], "ANK": [0.0, out * 0.04, 0.1]}
    mat = {side + k: np.tile(v, (2, 1)) for k, v in at.items()}
    for frames in rw.raw_segments(mat, knee):
        np.testing.assert_allclose(frames, np.tile(np.eye(3), (2, 1, 1)), atol=1e-12)


def _synthetic_pair(n=300, seed=0, change_deg=0.0):
    """IMU orientations (sensor -> own z-up world), and the lab's frames they imply through known
    constant frames and world headings; the thigh's frame turns by ``change_deg`` in the second half."""
    rng = np.random.default_rng(seed)
    r_t = Rotation.random(n, random_state=rng)
    r_s = Rotation.random(n, random_state=rng) * Rotation.from_rotvec([0.0, 0.0, 0.3])
    a_t = Rotation.from_rotvec([0.2, -0.4, 1.1])
    a_s = Rotation.from_rotvec([-0.7, 0.3, 0.2])
    # about the lab's superior axis, which moves the flexion axis in the sensor frame
    turn = Rotation.from_rotvec(np.where(np.arange(n)[:, None] >= n // 2, [0.0, 0.0, np.radians(change_deg)], 0.0))
    lab_t = (Rotation.from_euler("z", 20.0, degrees=True) * r_t * (turn * a_t).inv()).as_matrix()
    lab_s = (Rotation.from_euler("z", -35.0, degrees=True) * r_s * a_s.inv()).as_matrix()
    return r_t.as_matrix(), r_s.as_matrix(), lab_t, lab_s, a_t.as_matrix(), a_s.as_matrix()


def test_floor_fit_recovers_known_constant_frames():
    r_t, r_s, lab_t, lab_s, a_t, a_s = _synthetic_pair()
    f = rw.fit_constant_frames(r_t, r_s, lab_t, lab_s)
    np.testing.assert_allclose(f.thigh, a_t, atol=1e-6)
    np.testing.assert_allclose(f.shank, a_s, atol=1e-6)
    assert abs(np.degrees(f.heading) - (-55.0)) < 1e-4
    assert f.cost < 1e-4
    fl = rw.floor(r_t, r_s, lab_t, lab_s, "right")
    assert max(fl["rms"].values()) < 1e-4


def test_floor_is_scored_on_the_other_half():
    # each half alone is explained exactly by constant frames, but not the same ones: only a
    # score on the held-out half sees the change
    r_t, r_s, lab_t, lab_s, *_ = _synthetic_pair(change_deg=10.0)
    half = slice(0, len(r_t) // 2)
    assert rw.fit_constant_frames(r_t[half], r_s[half], lab_t[half], lab_s[half]).cost < 1e-4
    fl = rw.floor(r_t, r_s, lab_t, lab_s, "right")
    assert np.sqrt(sum(v * v for v in fl["rms"].values())) > 5.0
    assert fl["axis_split_deg"]["thigh"] > 5.0 and fl["axis_split_deg"]["shank"] < 1e-3


@pytest.mark.parametrize("lag", [3, -2])
def test_sync_lag_finds_a_known_shift(lag):
    t = np.arange(600) / 100.0
    signal = 30 * np.sin(2 * np.pi * 0.9 * t) + 10 * np.sin(2 * np.pi * 2.3 * t + 1.0)
    late = np.roll(signal, lag)  # the estimate at i is the truth at i - lag
    assert abs(rw.sync_lag(signal[100:400], late, 100) - lag) < 0.2


def test_rate_norm_of_a_steady_turn():
    # 2 rad/s about a tilted axis, at 100 Hz: the magnitude, whatever the axis
    t = np.arange(50) / 100.0
    frames = (Rotation.from_euler("x", 0.4) * Rotation.from_rotvec(np.outer(2.0 * t, [0.6, 0.0, 0.8]))).as_matrix()
    np.testing.assert_allclose(rw.rate_norm(frames, 100.0), 2.0, rtol=1e-9)


def test_agreement_of_a_scaled_offset_copy():
    rng = np.random.default_rng(1)
    truth = rng.normal(size=(200, 3))
    a = rw.agreement(2.0 * truth + 5.0, truth, stand=np.array([1.0, 0.0, 0.0]))
    for j, name in enumerate(rw.ANGLES):
        m = a[name]
        assert abs(m["slope"] - 2.0) < 1e-9 and abs(m["r"] - 1.0) < 1e-9
        assert abs(m["rms_demeaned"] - np.std(truth[:, j])) < 1e-9
        assert abs(m["mean_diff"] - (5.0 + np.mean(truth[:, j]))) < 1e-9
    # against the truth minus its stand value: 2 t + 5 - (t - 1)
    assert abs(a["fe"]["rms_stand"] - np.sqrt(np.mean((truth[:, 0] + 6.0) ** 2))) < 1e-9


def _walk_and_stand(turn_deg, n_walk=400, n_stand=200, seed=2, stand_turn_deg=0.0):
    """One segment: IMU orientations over a stand (still, the segment's long
    axis 8 deg from the vertical, turned by ``stand_turn_deg`` about it), and lab frames that
    follow a constant relation on the walk and are turned by ``turn_deg`` about the segment's own
    long axis at the stand."""
    rng = np.random.default_rng(seed)
    walk = Rotation.from_euler("zyx", rng.uniform(-40, 40, size=(n_walk, 3)), degrees=True)
    a = Rotation.from_rotvec([0.4, -0.2, 1.3])  # sensor -> segment
    seg_stand = Rotation.from_euler("xz", [8.0, stand_turn_deg], degrees=True)  # segment -> world at the stand
    stand = seg_stand * a * Rotation.identity(n_stand)  # sensor -> world
    heading = Rotation.from_euler("z", 30.0, degrees=True)  # IMU world -> lab world
    lab_walk = heading * walk * a.inv()
    lab_stand = heading * stand * a.inv() * Rotation.from_euler("z", turn_deg, degrees=True)
    r_imu = np.concatenate([stand.as_matrix(), walk.as_matrix()])
    lab = np.concatenate([lab_stand.as_matrix(), lab_walk.as_matrix()])
    fit_on = np.arange(n_walk + n_stand) >= n_stand
    return r_imu, lab, fit_on, slice(0, n_stand), a


def test_relation_turn_finds_the_lab_frame_turned_at_the_stand():
    r_imu, lab, fit_on, stand, a = _walk_and_stand(12.0)
    turn, x_walk, x_stand = rw.relation_turn(r_imu, lab, fit_on, stand)
    np.testing.assert_allclose(turn[fit_on], 0.0, atol=1e-6)
    # a turn about a long axis 8 deg off the vertical is nearly a turn of heading
    assert abs(np.median(turn[stand]) - 12.0) < 0.2
    np.testing.assert_allclose(x_walk, a.as_matrix()[0], atol=1e-6)
    assert abs(rw.axis_angle_deg(x_walk, x_stand) - 12.0) < 1e-6


def test_strapdown_heading_drift_sees_only_the_vendor_s_own_turn():
    # body rates that integrate exactly to the orientations: no drift; a world heading added to
    # the vendor's orientation over the second half comes back with its sign
    fs, n = 100.0, 400
    t = np.arange(n) / fs
    rates = np.stack([2.0 * np.sin(3 * t), 1.0 + 0 * t, -1.5 * np.cos(2 * t)], axis=1)
    r = [Rotation.from_euler("x", 10.0, degrees=True)]
    for w in rates[:-1]:
        r.append(r[-1] * Rotation.from_rotvec(w / fs))
    r = Rotation.concatenate(r)
    gyr = np.concatenate([np.zeros((50, 3)), rates])  # a still first: the bias is zero
    quat = np.concatenate([np.repeat(r[:1].as_quat(scalar_first=True), 50, axis=0), r.as_quat(scalar_first=True)])
    still = slice(0, 50)
    assert np.abs(rw.strapdown_heading_drift(quat, gyr, fs, 50, 50 + n, still)).max() < 1e-6
    world = Rotation.from_euler("z", np.where(t >= t[n // 2], 7.0, 0.0)[:, None], degrees=True)
    turned = np.concatenate([quat[:50], (world * r).as_quat(scalar_first=True)])
    drift = rw.strapdown_heading_drift(turned, gyr, fs, 50, 50 + n, still)
    assert abs(np.median(drift[n // 2 + 10:]) - 7.0) < 1e-6 and np.abs(drift[: n // 2]).max() < 1e-6


def test_axis_direction_of_a_known_turn_and_elevation():
    # kneejax's thigh frame with X = sensor x, Z = sensor z: a direction turned 10 deg from X towards
    # Y (posterior) and 4 deg up reads +10 / +4 on a right knee, the mirror's -10 / -4 on a left one
    cal = types.SimpleNamespace(a0_thigh=np.array([0.0, 0.0, 9.81]), n_thigh=np.array([1.0, 0.0, 0.0]))
    t, e = np.radians(10.0), np.radians(4.0)
    axis = np.array([np.cos(e) * np.cos(t), np.cos(e) * np.sin(t), np.sin(e)])
    for knee, sign in (("right", 1.0), ("left", -1.0)):
        d = rw.axis_direction_deg(cal, "thigh", 3.0 * axis, knee)
        assert d["turn"] == pytest.approx(sign * 10.0, abs=1e-4) and d["elevation"] == pytest.approx(sign * 4.0, abs=1e-4)  # float32


@pytest.mark.parametrize("side", ["right", "left"])
def test_axis_direction_reads_the_simulated_lab_s_turn_on_either_knee(side):
    # the simulator's landmark X turned its medial end posterior (lab_turn=+1) from the functional
    # axis reads a positive turn in the benchmark's right-knee sense on both legs: one sign convention
    from kneejax import sim_human

    d = sim_human.simulate_human("squats", 2, duration_s=3.0, truth="lab", side=side, sensors="ideal", tissue=False,
                                 lab_turn=sim_human.LAB_TURNS["medial-posterior"])
    for seg in ("thigh", "shank"):
        cal = types.SimpleNamespace(**{f"a0_{seg}": d[f"true_z_{seg}"], f"n_{seg}": d[f"true_n_{seg}"]})
        got = rw.axis_direction_deg(cal, seg, d[f"true_lab_n_{seg}"], side)
        lo, hi = sim_human.LAB_X_OFFSET_DEG
        assert lo - 4.5 < got["turn"] < hi + 0.5, got


@pytest.mark.parametrize("knee", ["right", "left"])
def test_stand_against_walk_predicts_a_stand_referenced_estimate_s_offset(knee):
    # the shank's lab frame turned by 9 deg at the stand, where the IMUs see a knee of 5 deg IE: a
    # stand-referenced estimate (zero at the stand, the IMUs' view otherwise) is off over the walk
    # by the predicted offset
    r_t, lab_t, walk, stand, _ = _walk_and_stand(0.0, seed=3)
    r_s, lab_s, *_ = _walk_and_stand(9.0, seed=4, stand_turn_deg=5.0)
    lab_s_implied = _walk_and_stand(0.0, seed=4, stand_turn_deg=5.0)[1]
    session = types.SimpleNamespace(still=(stand.start, stand.stop), fs=100.0,
                                    thigh_quat=Rotation.from_matrix(r_t).as_quat(scalar_first=True), thigh_gyr=np.zeros((len(r_t), 3)),
                                    shank_quat=Rotation.from_matrix(r_s).as_quat(scalar_first=True), shank_gyr=np.zeros((len(r_s), 3)))
    m = rw.LAB_TO_KNEEJAX  # kneejax's axes -> the lab's: its segment frames' columns x anterior, y left, z up
    truth = rw.truth_angles(lab_t @ m, lab_s @ m, knee)
    implied = rw.truth_angles(lab_t @ m, lab_s_implied @ m, knee)
    estimate = implied - implied[stand].mean(axis=0)
    w = rw.stand_against_walk(session, (lab_t @ m, lab_s @ m), (stand.stop, len(walk)), knee, float(truth[stand, 1].mean()))
    measured = np.mean(estimate[walk, 1] - truth[walk, 1])
    assert abs(measured) > 4.0  # the IMUs' standing IE, 5 deg
    assert abs(w["ie_offset_deg"] - measured) < 0.3
    assert abs(w["shank"]["stand_deg"] - 9.0) < 0.2 and abs(w["thigh"]["stand_deg"]) < 1e-6


@pytest.fixture(scope="module")
def one_pair(tmp_path_factory):
    """The first pair, kneejax's default, with the floor, written by the script's command line."""
    if not os.path.isdir(GAITTOOLBOX):
        pytest.skip(f"{GAITTOOLBOX} not found (the gaittoolbox recording of ../shared/data)")
    out = tmp_path_factory.mktemp("real_walking") / "one.json"
    assert rw.main(["--data", GAITTOOLBOX, "--pairs", "1", "--variants", "default", "--no-qmt", "--json", str(out)]) == 0
    with open(out) as f:
        return json.load(f)[0]


def test_one_pair_is_in_sync_and_follows_flexion(one_pair):
    row = one_pair["variants"]["default"]
    assert abs(row["lag_samples"]) <= 2.0
    assert max(abs(v) for v in one_pair["imu_lag_samples"].values()) <= 3.0
    assert row["angles"]["fe"]["r"] > 0.9
    assert 0.8 < row["angles"]["fe"]["slope"] < 1.4
    assert row["angles"]["fe"]["rms_demeaned"] < 10.0


def test_one_pair_truth_and_floor(one_pair):
    # the raw .mat's frames reproduce the CSV's knee angles; the floor is finite and below the
    # default's errors' scale; kneejax's hinge axes point the lab's way (signs too)
    assert one_pair["raw_vs_csv"]["knee_angles_max_deg"] < 1e-6
    assert max(one_pair["raw_vs_csv"]["spread_deg"]) < 1e-6
    assert one_pair["raw_vs_csv"]["skeleton_hinge_max_deg"] < 0.01  # the helical decoding gives the skeleton's own knee angle
    assert 0.0 < one_pair["floor"]["rms"]["fe"] < 10.0
    axes = one_pair["variants"]["default"]["axes_to_lab_deg"]
    assert max(axes.values()) < 30.0


def test_one_pair_stand_against_walk(one_pair):
    # the IMU's world keeps its heading from the stand to the walk; the lab's frames turned
    # against the IMUs at the stand predict the level of the default's IE error over the walk
    w = one_pair["stand_vs_walk"]
    assert max(abs(w[seg]["vendor_heading_walk_deg"]) for seg in ("thigh", "shank")) < 2.0
    assert abs(w["ie_offset_deg"] - one_pair["variants"]["default"]["angles"]["ie"]["mean_diff"]) < 3.0


def test_frame_sway_leaves_a_pure_swing_and_keeps_a_sway():
    """frame_sway_deg: a segment frame swinging about its medio-lateral axis reads no sway; one whose
    medio-lateral axis also tilts by a sway of known RMS reads that RMS."""
    t = np.linspace(0.0, 20.0, 2000)
    swing = Rotation.from_euler("y", (40.0 * np.sin(1.3 * t) ** 2)[:, None], degrees=True)  # about the toolbox's y (left)
    assert rw.frame_sway_deg(swing.as_matrix()) < 1e-6
    sway = 3.0 * np.sin(0.37 * t + 1.0)
    frames = (Rotation.from_euler("x", sway[:, None], degrees=True) * swing).as_matrix()  # the world tilts the y axis
    assert rw.frame_sway_deg(frames) == pytest.approx(np.std(sway), rel=0.1)


def test_one_pair_hinges_sway_beyond_their_swing(one_pair):
    # the lab's frames and kneejax's axes both see the real thigh's hinge leave the horizontal by
    # several degrees in walking, and with the relative sign right their elevations correlate
    h = one_pair["hinge_sway_deg"]
    assert h["lab"]["thigh"] > 2.0 and h["kneejax"]["thigh"] > 2.0
    assert h["correlation"] > 0.5
