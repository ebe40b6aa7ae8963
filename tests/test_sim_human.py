"""The human-leg simulator (kneejax.sim_human): kinematics consistent, truth exact, seeds, mirror, strap."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kneejax import sim
from kneejax import sim_human as sh

FS = 100.0


def _matrices(q):
    return Rotation.from_quat(np.asarray(q, np.float64)[:, [1, 2, 3, 0]]).as_matrix()


def _anatomical(n, z):
    """Eqs. 1-4's frame (columns X, Y, Z, sensor coordinates) from a hinge and a superior axis."""
    y = np.cross(z, n)
    y /= np.linalg.norm(y)
    return np.stack([n, y, np.cross(n, y)], axis=1)


@pytest.fixture(scope="module")
def walk():
    """Ideal sensors, no soft tissue: the readings are the kinematics themselves."""
    return sh.simulate_human("walking", 3, sensors="ideal", tissue=False, calibration_movement=True, duration_s=12.0)


def test_truth_decomposes_from_the_orientations(walk):
    d = walk
    r_t = _matrices(d["sim_true_thigh_quat"]) @ _anatomical(d["true_n_thigh"], d["true_z_thigh"])
    r_s = _matrices(d["sim_true_shank_quat"]) @ _anatomical(d["true_n_shank"], d["true_z_shank"])
    angles = np.degrees(sh.decompose(np.swapaxes(r_t, 1, 2) @ r_s))
    np.testing.assert_allclose(angles, d["truth_deg"], atol=1e-6)
    # and the movement is a 3D knee: IE and AA really move
    m = np.zeros(len(angles), bool)
    for a, b in d["trials"]:
        m[a:b] = True
    span = np.ptp(d["truth_deg"][m], axis=0)
    assert span[0] > 40 and span[1] > 5 and span[2] > 2


def test_gyro_integrates_to_the_orientation(walk):
    d = walk
    q = np.asarray(d["sim_true_shank_quat"], np.float64)
    step = Rotation.from_rotvec(d["shank_gyr"][:-1] / FS)
    pred = Rotation.from_quat(q[:-1, [1, 2, 3, 0]]) * step
    err = (pred.inv() * Rotation.from_quat(q[1:, [1, 2, 3, 0]])).magnitude()
    assert err.max() < 1e-9


def test_specific_force_matches_the_trajectory(walk):
    """World-frame specific force minus gravity is the second derivative of the IMU's position."""
    d = walk
    for seg in ("thigh", "shank"):
        f_w = np.einsum("nij,nj->ni", _matrices(d[f"sim_true_{seg}_quat"]), d[f"{seg}_acc"]) - [0, 0, sim.units.G]
        p = d[f"sim_pos_{seg}"]
        a = (p[2:] - 2 * p[1:-1] + p[:-2]) * FS**2
        assert np.sqrt(np.mean((f_w[1:-1] - a) ** 2)) < 0.05 * np.sqrt(np.mean(a**2))


def test_still_stand_is_still_and_upright(walk):
    d = walk
    a, b = d["still"]
    for seg in ("thigh", "shank"):
        assert np.median(np.linalg.norm(d[f"{seg}_gyr"][a:b], axis=1)) < 0.02
        up = d[f"{seg}_acc"][a:b].mean(0)
        # the still-pose vertical is the superior axis up to the hinge's frontal tilt (a few deg)
        assert np.degrees(np.arccos(up @ d[f"true_z_{seg}"] / np.linalg.norm(up))) < 4.0
    np.testing.assert_allclose(d["truth_deg"][a:b], 0.0, atol=1e-9)


def test_protocol_keys():
    d = sh.simulate_human("squats", 1, duration_s=8.0, still_s=3.0)
    assert "hinge_cal" not in d and tuple(d["still"]) == (0, 300)
    assert len(d["trials"]) >= 1 and d["trials"][0][0] >= 300
    d = sh.simulate_human("squats", 1, duration_s=8.0, still_s=3.0, calibration_movement=True, cal_s=10.0)
    assert tuple(d["still"]) == (0, 300) and tuple(d["hinge_cal"]) == (400, 1400) and d["trials"][0][0] >= 1400
    d = sh.simulate_human("squats", 1, duration_s=8.0, still_s=0.0, calibration_movement=True, cal_s=10.0)
    assert "still" not in d and tuple(d["hinge_cal"]) == (0, 1000)
    with pytest.raises(ValueError, match="movement"):
        sh.simulate_human("jogging", 1)
    with pytest.raises(ValueError, match="too short"):
        sh.simulate_human("stairs", 1, duration_s=10.0)
    # every movement, at its shortest, holds a bout
    for mv, dur in sh.MIN_DURATION_S.items():
        assert len(sh.simulate_human(mv, 1, duration_s=dur, still_s=0.0)["trials"]) >= 1, mv


def test_reproducible_by_seed_and_subjects_differ():
    a = sh.simulate_human("sit_to_stand", 5, duration_s=8.0)
    b = sh.simulate_human("sit_to_stand", 5, duration_s=8.0)
    c = sh.simulate_human("sit_to_stand", 6, duration_s=8.0)
    for k in ("thigh_gyr", "shank_acc", "thigh_quat", "truth_deg"):
        np.testing.assert_array_equal(a[k], b[k])
    assert a["sim_subject_thigh_len"] != c["sim_subject_thigh_len"]
    assert not np.allclose(a["true_n_thigh"], c["true_n_thigh"])


def test_mocap_offset_mirrored_between_legs():
    r = sh.simulate_human("squats", 2, duration_s=6.0, truth="mocap")
    left = sh.simulate_human("squats", 2, duration_s=6.0, truth="mocap", side="left")
    np.testing.assert_allclose(left["sim_mocap_rotvec"], r["sim_mocap_rotvec"] * [1, -1, -1])
    offset = np.degrees(np.linalg.norm(r["sim_mocap_rotvec"], axis=1))
    assert np.all((offset > 1.0) & (offset < 10.0))
    np.testing.assert_array_equal(r["truth_deg"], r["sim_truth_mocap_deg"])
    # the mirror image: the same FE, IE and AA of opposite sign in kneejax's computed convention
    np.testing.assert_allclose(left["sim_truth_functional_deg"] * [1, -1, -1], r["sim_truth_functional_deg"], atol=1e-6)
    # marker-model angles differ from the functional ones by a few deg of cross-talk, zero at rest
    diff = r["sim_truth_mocap_deg"] - r["sim_truth_functional_deg"]
    assert 0.2 < np.abs(diff).max() < 15.0
    np.testing.assert_allclose(diff[: r["still"][1]], 0.0, atol=1e-6)


def test_loose_strap_oscillates_at_its_frequency_about_its_axis():
    d = sh.simulate_human("walking", 4, duration_s=15.0, loose_strap=3.0, strap_hz=11.0)
    a, b = d["trials"][0]
    g = d["thigh_gyr"][a:b]
    f = np.fft.rfftfreq(b - a, 1 / FS)
    spec = np.abs(np.fft.rfft(g - g.mean(0), axis=0))
    band = (f > 3) & (f < 40)
    along = np.abs(np.fft.rfft((g - g.mean(0)) @ d["sim_strap_axis"]))
    assert abs(f[band][np.argmax(along[band])] - 11.0) < 0.2
    # the oscillation is about the strap axis: that component carries most of the 11 Hz power
    k = np.argmin(np.abs(f - 11.0))
    assert along[k] ** 2 > 0.8 * np.sum(spec[k] ** 2)
    # and not in the still stand, nor on the other IMU (the same session without the strap)
    off = sh.simulate_human("walking", 4, duration_s=15.0)
    s0, s1 = d["still"]
    np.testing.assert_allclose(d["thigh_gyr"][s0:s1], off["thigh_gyr"][s0:s1], atol=1e-4)
    np.testing.assert_array_equal(off["shank_gyr"], d["shank_gyr"])
    assert not np.allclose(off["thigh_gyr"][a:b], g, atol=0.1)


def test_ideal_sensors_and_a_flexion_only_movement_give_the_truth():
    """kneejax's pipeline (paper correction) on ideal sensors with a hinge knee: exact axes and angles.

    (The 3D knee with Eq. 5 is exact as well; benchmarks/human.py ``--sensors ideal`` shows it.)
    """
    import warnings

    import kneejax

    d = sh.simulate_human("squats", 7, sensors="ideal", tissue=False, knee3d=False, calibration_movement=True,
                          duration_s=10.0, still_s=3.0, cal_s=14.0)
    s = kneejax.validate_session(d)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = kneejax.calibrate(s)
    for seg in ("thigh", "shank"):
        assert np.degrees(np.arccos(min(1.0, float(np.asarray(getattr(cal, f"n_{seg}")) @ d[f"true_n_{seg}"])))) < 0.05
    ang = np.asarray(kneejax.estimate(s, cal).angles)
    m = np.zeros(s.n, bool)
    for a, b in d["trials"]:
        m[a:b] = True
    rms = np.sqrt(np.mean((ang[m] - d["truth_deg"][m]) ** 2, axis=0))
    assert np.all(rms < 0.05), rms


def test_vertical_aa_scenario_keeps_the_tilt_within_eq_11():
    """The analog scenario moves AA (ROM several deg) while Eq. 11's tilt stays under 3 deg."""
    from kneejax import scenarios

    d = scenarios.build("vertical_aa", 1, seed=1)
    a, b = d["trials"][0]
    aa = d["truth_deg"][a:b, 2]
    assert np.ptp(aa) > 5.0
    moving = np.abs(aa) > 1.0
    still = slice(*d["still"])
    tilts = []
    for seg in ("thigh", "shank"):
        acc, a0 = d[f"{seg}_acc"][a:b], d[f"{seg}_acc"][still].mean(0)
        cos = acc @ a0 / (np.linalg.norm(acc, axis=1) * np.linalg.norm(a0))
        tilts.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    mean_tilt = 0.5 * (tilts[0] + tilts[1])
    assert np.mean(mean_tilt[moving] < 3.0) > 0.9


def test_standing_corrections_keep_gait_ie_that_the_paper_swallows(walk):
    """Ideal sensors (the world frames agree), the 3D knee: the paper's updates in stance and swing
    take walking IE for frame misalignment, and so does the smoother's hinge information between
    them; updating only while standing keeps it, and so does ``tracked`` (the hinge information
    there only follows changes between stands)."""
    import warnings

    import kneejax

    s = kneejax.validate_session(walk)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = kneejax.calibrate(s)
    m = np.zeros(s.n, bool)
    for a, b in walk["trials"]:
        m[a:b] = True

    def ie_rms(correction):
        ang = np.asarray(kneejax.estimate(s, cal, kneejax.Params(correction=correction)).angles)
        return float(np.sqrt(np.mean((ang[m, 1] - walk["truth_deg"][m, 1]) ** 2)))

    ie = {c: ie_rms(c) for c in ("paper", "smoother", "standing", "tracked")}
    assert ie["standing"] < 0.3 and ie["tracked"] < 1.0 and ie["paper"] > 2.0 and ie["smoother"] > 2.0, ie
