"""Tests of the knee-analog simulator (kneejax.sim): exactness with ideal sensors, protocol, contract."""

from __future__ import annotations

import os

import jax
import numpy as np
import pytest

from kneejax import rotations as rot
from kneejax import sim, units

IDEAL = sim.SensorProfile.ideal()
SEGS = ("thigh", "shank")


@pytest.fixture(autouse=True)
def _float64():
    """Check in float64: the exactness tests are at 1e-9 and below."""
    with jax.enable_x64(True):
        yield


def _session(movement, profile=IDEAL, seed=7, n_trials=2):
    return sim.simulate_session(movement, n_trials=n_trials, seed=seed, profile=profile)


@pytest.fixture(scope="module")
def combined():
    return _session("combined")


@pytest.fixture(scope="module")
def pure_fe():
    return _session("pure_fe")


@pytest.fixture(scope="module")
def noisy():
    return _session("combined", profile=sim.SensorProfile())


def _np(x):
    return np.asarray(x)


def _link_quat(s, seg):
    """Link -> world from the sensor's true orientation and its mounting."""
    return _np(rot.quat_mul(s[f"sim_true_{seg}_quat"], rot.quat_conj(s[f"sim_mount_{seg}_quat"])))


def _moving(s):
    """Mask of the samples in hinge_cal or in a trial."""
    mask = np.zeros(len(s["thigh_gyr"]), bool)
    for a, b in [s["hinge_cal"], *s["trials"]]:
        mask[a:b] = True
    return mask


# --------------------------------------------------------------------------- exactness (ideal sensors)
@jax.jit
def _cumulative_product(q):
    """``q_0 ⊗ q_1 ⊗ ... ⊗ q_k`` for every ``k``."""
    return jax.lax.associative_scan(rot.quat_mul, q)


@pytest.mark.parametrize("seg", SEGS)
def test_gyro_integrates_back_to_orientation(combined, seg):
    s = combined
    q = s[f"sim_true_{seg}_quat"]
    steps = rot.quat_from_rotvec(s[f"{seg}_gyr"] / s["fs"])  # q_k+1 = q_k ⊗ exp(w_k / fs)
    q_int = _np(rot.quat_mul(q[0], _cumulative_product(steps)))
    err = _np(rot.quat_mul(rot.quat_conj(q_int[:-1]), q[1:]))
    assert 2 * np.linalg.norm(err[:, 1:], axis=-1).max() < 1e-6  # rad


@pytest.mark.parametrize("seg", SEGS)
def test_accelerometer_reads_gravity_along_superior_axis_when_still(combined, seg):
    s = combined
    acc = s[f"{seg}_acc"][slice(*s["still"])]
    np.testing.assert_allclose(np.linalg.norm(acc, axis=-1), units.G, atol=1e-9)
    np.testing.assert_allclose(acc / units.G, np.broadcast_to(s[f"sim_superior_{seg}"], acc.shape), atol=1e-9)


def test_truth_angles_decompose_back_from_link_orientations(combined):
    s = combined
    r_t, r_s = (_np(rot.quat_to_matrix(_link_quat(s, seg))) for seg in SEGS)
    rel = np.swapaxes(r_t, -1, -2) @ r_s  # R_thigh/shank = R_W/thigh^T R_W/shank
    fe, ie, aa = units.deg2rad(s["truth_deg"]).T
    expect = _np(rot.rot_x(fe)) @ _np(rot.rot_z(ie)) @ _np(rot.rot_y(aa))
    np.testing.assert_allclose(rel, expect, atol=1e-5)  # 0.0003 deg quantisation


@pytest.mark.parametrize("movement", ["combined", "pure_fe"])
@pytest.mark.parametrize("seg", SEGS)
def test_accelerometer_is_specific_force_of_the_sensor_position(combined, pure_fe, movement, seg):
    s = {"combined": combined, "pure_fe": pure_fe}[movement]
    knee = _np(rot.quat_rotate(_link_quat(s, "thigh"), np.asarray(sim.KNEE_OFFSET_M)))
    p = knee + _np(rot.quat_rotate(_link_quat(s, seg), s[f"sim_lever_{seg}"]))
    acc_fd = (p[2:] - 2 * p[1:-1] + p[:-2]) * s["fs"] ** 2
    f_world = _np(rot.quat_rotate(s[f"sim_true_{seg}_quat"], s[f"{seg}_acc"]))
    assert np.abs(f_world - [0, 0, units.G]).max() > 0.2  # the lever arms do matter
    np.testing.assert_allclose(f_world[1:-1] - [0, 0, units.G], acc_fd, atol=5e-3)


def test_magnetometer_sees_earth_plus_dipole_field(combined):
    s = _session("combined", profile=IDEAL._replace(dipole_moment=10.0))
    dip = IDEAL.earth_dip
    b_earth = IDEAL.earth_field * np.array([np.cos(dip), 0.0, -np.sin(dip)])
    knee = _np(rot.quat_rotate(_link_quat(s, "thigh"), np.asarray(sim.KNEE_OFFSET_M)))
    disturbance = []
    for seg in SEGS:
        p = knee + _np(rot.quat_rotate(_link_quat(s, seg), s[f"sim_lever_{seg}"]))
        b_world = _np(rot.quat_rotate(s[f"sim_true_{seg}_quat"], s[f"{seg}_mag"]))
        expect = sim.dipole_field(p, s["sim_dipole_position"], s["sim_dipole_moment"])
        np.testing.assert_allclose(b_world - b_earth, expect, atol=1e-9)
        disturbance.append(b_world - b_earth)
    assert np.abs(disturbance[0] - disturbance[1]).max() > 0.5  # uT: the IMUs see different fields
    undisturbed = _np(rot.quat_rotate(rot.quat_conj(combined["sim_true_thigh_quat"]), b_earth))
    np.testing.assert_allclose(combined["thigh_mag"], undisturbed, atol=1e-9)


def test_ideal_vendor_orientation_is_the_truth(combined):
    for seg in SEGS:
        np.testing.assert_allclose(combined[f"{seg}_quat"], combined[f"sim_true_{seg}_quat"], atol=1e-12)


# --------------------------------------------------------------------------- the protocol
def test_rests_are_at_the_zero_pose_and_still(combined):
    s = combined
    rest = ~_moving(s)
    assert np.all(s["truth_deg"][rest] == 0)
    for seg in SEGS:
        assert np.abs(s[f"{seg}_gyr"][rest]).max() < 1e-10
        up = np.broadcast_to(s[f"sim_superior_{seg}"], (rest.sum(), 3))
        np.testing.assert_allclose(s[f"{seg}_acc"][rest] / units.G, up, atol=1e-9)


def test_hinge_axes_coincide_in_the_world_and_leave_the_horizontal_during_hinge_cal(pure_fe):
    s = pure_fe
    cal = slice(*s["hinge_cal"])
    h_t, h_s = (_np(rot.quat_rotate(s[f"sim_true_{seg}_quat"], s[f"sim_hinge_{seg}"]))[cal] for seg in SEGS)
    np.testing.assert_allclose(h_t, h_s, atol=1e-12)
    assert h_t[:, 2].max() > 0.15 and h_t[:, 2].min() < -0.15
    fe, ie, aa = s["truth_deg"][cal].T
    assert np.all(ie == 0) and np.all(aa == 0) and np.all(fe >= 0) and fe.max() > 70
    # the thigh does not turn only about the hinge (identifiability, Seel et al. 2014)
    w = s["thigh_gyr"][cal]
    off_hinge = np.linalg.norm(np.cross(w, s["sim_hinge_thigh"]), axis=-1)
    assert units.rad2deg(off_hinge).max() > 10


def test_pure_fe_trials_turn_fast_about_the_hinge(pure_fe):
    """Eqs. 12-13 (Case 1b) hold often during pure flexion trials (Fig. 3b)."""
    s = pure_fe
    in_trial = _moving(s)
    in_trial[slice(*s["hinge_cal"])] = False
    rate = {seg: np.linalg.norm(s[f"{seg}_gyr"], axis=-1) for seg in SEGS}
    align = np.mean([np.abs(s[f"{seg}_gyr"] @ s[f"sim_hinge_{seg}"]) / np.maximum(rate[seg], 1e-12) for seg in SEGS], axis=0)
    case1b = (np.minimum(*rate.values()) >= units.deg2rad(30)) & (align > 0.99)
    assert case1b[in_trial].mean() > 0.3
    fe, ie, aa = s["truth_deg"][in_trial].T
    assert np.all(ie == 0) and np.all(aa == 0) and np.all(fe >= 0) and fe.max() > 50


@pytest.mark.parametrize("movement, column, half_rom", [("pure_ie", 1, 36.5), ("pure_aa", 2, 8.5)])
def test_pure_ie_aa_rotate_with_the_knee_flexed(movement, column, half_rom):
    s = _session(movement, n_trials=2)
    truth = s["truth_deg"]
    rotating = np.abs(truth[:, column]) > 0.01
    assert rotating.any() and np.abs(truth[:, column]).max() <= half_rom + 1e-9
    assert np.all((truth[rotating, 0] >= 20) & (truth[rotating, 0] <= 60))  # locked flexed: no Eq. 11
    assert np.all(truth[:, 3 - column] == 0)


def test_combined_moves_all_three_axes(combined):
    fe, ie, aa = combined["truth_deg"][slice(*combined["trials"][0])].T
    assert fe.max() > 30 and np.ptp(ie) > 30 and np.ptp(aa) > 15
    assert fe.max() <= 117 and np.abs(ie).max() <= 49 and np.abs(aa).max() <= 29


def test_motion_of_the_first_trials_does_not_depend_on_n_trials(combined):
    short = _session("combined", n_trials=1)
    stop = short["trials"][0, 1]
    np.testing.assert_array_equal(short["trials"][0], combined["trials"][0])
    np.testing.assert_array_equal(short["truth_deg"][:stop], combined["truth_deg"][:stop])


def test_full_pure_fe_session_timing():
    """Section 2.1: 50 trials of ~10 s each with rests, about 15 min (timeline only, no sensors)."""
    rng = np.random.default_rng(0)
    _, n, still, hinge_cal, trials = sim._protocol(
        "pure_fe", 50, rng, 128.0, 10.0, 25.0, (10.5, 13.5), (3.0, 5.0)
    )
    assert 12 * 60 < n / 128.0 < 16 * 60
    assert still[1] - still[0] == 1280 and hinge_cal[0] == still[1]
    rests = np.diff(np.concatenate([[hinge_cal[1]], trials.ravel(), [n]]))[::2] / 128.0
    assert np.all((rests >= 3.0) & (rests <= 5.0))


# --------------------------------------------------------------------------- sensor errors
def test_noisy_session_shares_the_motion_but_not_the_readings(combined, noisy):
    np.testing.assert_array_equal(noisy["truth_deg"], combined["truth_deg"])
    np.testing.assert_array_equal(noisy["sim_true_thigh_quat"], combined["sim_true_thigh_quat"])
    for key in ("thigh_gyr", "shank_acc", "thigh_mag", "shank_quat"):
        assert not np.allclose(noisy[key], combined[key])
    # still-period gravity survives the errors (Eq. 10 holds when still)
    acc = noisy["shank_acc"][slice(*noisy["still"])]
    assert np.abs(np.linalg.norm(acc, axis=-1) - units.G).max() < 0.02 * units.G


def test_vendor_world_frames_drift_about_the_vertical_and_tilt_slightly(noisy):
    s = noisy
    t = np.arange(len(s["thigh_quat"])) / s["fs"]
    prof = sim.SensorProfile()
    for seg in SEGS:
        q_err = _np(rot.quat_mul(s[f"{seg}_quat"], rot.quat_conj(s[f"sim_true_{seg}_quat"])))
        up = _np(rot.quat_rotate(q_err, np.array([0.0, 0.0, 1.0])))
        assert np.arccos(np.clip(up[:, 2], -1, 1)).max() <= prof.vendor_tilt + 1e-9
        east = _np(rot.quat_rotate(q_err, np.array([1.0, 0.0, 0.0])))
        heading = np.unwrap(np.arctan2(east[:, 1], east[:, 0]))
        rate = abs(np.polyfit(t, heading, 1)[0])
        lo, hi = prof.vendor_heading_drift
        assert lo - units.deg2rad(0.03) < rate < hi + units.deg2rad(0.03)


# --------------------------------------------------------------------------- contract
def test_session_contract(noisy):
    s = noisy
    n = len(s["thigh_gyr"])
    assert s["fs"] == 128.0
    for seg in SEGS:
        for kind, width in (("gyr", 3), ("acc", 3), ("mag", 3), ("quat", 4)):
            assert s[f"{seg}_{kind}"].shape == (n, width)
            assert np.all(np.isfinite(s[f"{seg}_{kind}"]))
        np.testing.assert_allclose(np.linalg.norm(s[f"{seg}_quat"], axis=-1), 1.0, atol=1e-12)
        for key in ("sim_hinge", "sim_superior"):
            np.testing.assert_allclose(np.linalg.norm(s[f"{key}_{seg}"]), 1.0, atol=1e-12)
        assert 0.05 <= np.linalg.norm(s[f"sim_lever_{seg}"]) <= 0.20
        assert s[f"sim_true_{seg}_quat"].shape == (n, 4)
    assert s["truth_deg"].shape == (n, 3)
    assert s["trials"].shape == (2, 2) and s["trials"].dtype.kind == "i"
    windows = np.concatenate([s["still"], s["hinge_cal"], s["trials"].ravel()])
    assert windows[0] == 0 and np.all(np.diff(windows)[1::2] >= 0) and windows[-1] < n
    assert np.all(np.diff(s["trials"], axis=1) > 0)
    q = s["truth_deg"] / sim.ENCODER_RESOLUTION_DEG
    np.testing.assert_allclose(q, np.round(q), atol=1e-6)


def test_determinism_from_the_seed(noisy):
    again = _session("combined", profile=sim.SensorProfile())
    assert again.keys() == noisy.keys()
    for key in noisy:
        np.testing.assert_array_equal(again[key], noisy[key], err_msg=key)
    other = _session("combined", profile=sim.SensorProfile(), seed=8)
    assert not np.array_equal(other["sim_mount_thigh_quat"], noisy["sim_mount_thigh_quat"])


def test_unknown_movement_is_rejected():
    with pytest.raises(ValueError, match="movement"):
        sim.simulate_session("squat")


def test_save_session_writes_float32_npz_atomically(noisy, tmp_path):
    path = tmp_path / "session.npz"
    sim.save_session(path, noisy)
    assert os.listdir(tmp_path) == ["session.npz"]
    with np.load(path, allow_pickle=False) as z:
        assert set(z.files) == set(noisy)
        assert z["fs"].dtype == np.float64 and z["trials"].dtype == np.int64
        assert z["thigh_gyr"].dtype == np.float32 and z["truth_deg"].dtype == np.float32
        np.testing.assert_allclose(z["shank_quat"], noisy["shank_quat"], atol=1e-6)
        np.testing.assert_array_equal(z["trials"], noisy["trials"])
        assert str(z["sim_movement"]) == "combined"
