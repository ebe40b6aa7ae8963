"""The human-leg simulator (kneejax.sim_human): kinematics consistent, truth exact, seeds, mirror, strap,
the lab's landmark frames and the knee's coupling."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kneejax import metrics, sim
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


@pytest.fixture(scope="module")
def squats():
    """One person's right and left knee, scored against the lab's landmark frames."""
    return {side: sh.simulate_human("squats", 2, duration_s=6.0, truth="lab", side=side) for side in ("right", "left")}


def _bouts(d):
    m = np.zeros(len(d["truth_deg"]), bool)
    for a, b in d["trials"]:
        m[a:b] = True
    return m


def _deg_between(u, v):
    return np.degrees(np.arccos(np.clip(np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v)), -1.0, 1.0)))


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
    with pytest.raises(ValueError, match="truth"):
        sh.simulate_human("squats", 1, truth="vicon")
    with pytest.raises(ValueError, match="too short"):
        sh.simulate_human("stairs", 1, duration_s=10.0)
    # every movement, at its shortest, holds a bout
    for mv, dur in sh.MIN_DURATION_S.items():
        assert len(sh.simulate_human(mv, 1, duration_s=dur, still_s=0.0)["trials"]) >= 1, mv


def test_reproducible_by_seed_and_subjects_differ():
    a = sh.simulate_human("sit_to_stand", 5, duration_s=8.0)
    b = sh.simulate_human("sit_to_stand", 5, duration_s=8.0)
    c = sh.simulate_human("sit_to_stand", 6, duration_s=8.0)
    for k in ("thigh_gyr", "shank_acc", "thigh_quat", "truth_deg", "sim_truth_lab_deg", "sim_lab_frames", "true_lab_n_shank"):
        np.testing.assert_array_equal(a[k], b[k])
    assert a["sim_subject_thigh_len"] != c["sim_subject_thigh_len"]
    assert not np.allclose(a["true_n_thigh"], c["true_n_thigh"])
    assert not np.allclose(a["sim_lab_frames"], c["sim_lab_frames"], atol=1e-3)


def test_lab_frames_and_mocap_offset_mirrored_between_legs(squats):
    r, left = squats["right"], squats["left"]
    np.testing.assert_allclose(left["sim_mocap_rotvec"], r["sim_mocap_rotvec"] * [1, -1, -1])
    offset = np.degrees(np.linalg.norm(r["sim_mocap_rotvec"], axis=1))
    assert np.all((offset > 1.0) & (offset < 10.0))
    np.testing.assert_array_equal(r["truth_deg"], r["sim_truth_lab_deg"])
    # the lab's frames and angles mirror too (the same person's other knee)
    np.testing.assert_allclose(left["sim_lab_frames"], r["sim_lab_frames"] * np.outer([-1, 1, 1], [-1, 1, 1]))
    np.testing.assert_allclose(left["sim_truth_lab_deg"] * [1, -1, -1], r["sim_truth_lab_deg"], atol=1e-6)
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

    # the protocol's lengths are those of the ``walk`` fixture's: the calibration and the estimator
    # compiled for it serve here too
    d = sh.simulate_human("squats", 7, sensors="ideal", tissue=False, knee3d=False, calibration_movement=True,
                          duration_s=12.0)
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
    # what kneejax estimate runs: the paper's updates disagree as no hinge's do, so it updates at the stands
    from kneejax.corrections import name_of
    from kneejax.hinge_agreement import AGREEMENT_DEG

    done = kneejax.estimate_default(s, cal)
    assert name_of(done.params.correction) == "standing" and done.agreement.rms_deg > AGREEMENT_DEG, done.agreement
    ang = np.asarray(done.result.angles)
    assert float(np.sqrt(np.mean((ang[m, 1] - walk["truth_deg"][m, 1]) ** 2))) == pytest.approx(ie["standing"], abs=1e-6)


def test_lab_frames_are_in_the_drawn_ranges_and_differ_between_people(walk):
    """The landmark frames: X 6-17 deg from the flexion axis (thigh and shank within 5 deg of each
    other), 2.8-4.0 deg above the horizontal and Z 2.8-4.5 deg from gravity at the stand, one turn
    direction for both segments, a spread of people."""
    offsets, turns = [], []
    for seed in range(40):
        subj = sh.draw_subject(seed)
        stand = sh._ry(np.asarray(subj.hinge_tilt))  # the functional frames in the standing pose
        for o in subj.lab_frames:
            np.testing.assert_allclose(o.T @ o, np.eye(3), atol=1e-12)
            assert np.linalg.det(o) > 0
            world = stand @ o
            offsets.append(_deg_between(o[:, 0], [1.0, 0, 0]))
            assert sh.LAB_X_ELEVATION_DEG[0] - 1e-9 <= np.degrees(np.arcsin(world[2, 0])) <= sh.LAB_X_ELEVATION_DEG[1] + 1e-9
            assert sh.LAB_Z_TILT_DEG[0] - 1e-9 <= np.degrees(np.arccos(world[2, 2])) <= sh.LAB_Z_TILT_DEG[1] + 1e-9
        turns.append(np.sign(subj.lab_frames[:, 1, 0]))  # the X's posterior component: its turn about the vertical
    offsets = np.array(offsets)
    assert np.all((offsets >= sh.LAB_X_OFFSET_DEG[0] - 1e-9) & (offsets <= sh.LAB_X_OFFSET_DEG[1] + 1e-9))
    assert offsets.std() > 2.0 and offsets.max() - offsets.min() > 8.0  # people differ
    # thigh and shank within the spread of each other (plus up to 1 deg where an X cannot come closer
    # to the flexion axis than its elevation above the functional hinge's: 4 + 3 deg against 6)
    assert np.all(np.abs(offsets[0::2] - offsets[1::2]) <= sh.LAB_X_OFFSET_SPREAD_DEG + 1.0)
    turns = np.array(turns)
    assert np.all(turns[:, 0] == turns[:, 1]) and 0 < np.mean(turns[:, 0] > 0) < 1
    # and in the simulated recording: the lab's axes, in the sensor frames, at the stand
    a, b = walk["still"]
    for seg in ("thigh", "shank"):
        r_ws = _matrices(walk[f"sim_true_{seg}_quat"][a:b])
        x_w, z_w = r_ws @ walk[f"true_lab_n_{seg}"], r_ws @ walk[f"true_lab_z_{seg}"]
        elev, tilt = np.degrees(np.arcsin(np.abs(x_w[:, 2]))), np.degrees(np.arccos(z_w[:, 2]))
        assert np.all((elev > 2.8 - 0.3) & (elev < 4.0 + 0.3)) and np.all((tilt > 2.8 - 0.3) & (tilt < 4.5 + 0.3))
        assert 6.0 - 1e-6 <= _deg_between(walk[f"true_lab_n_{seg}"], walk[f"true_n_{seg}"]) <= 17.0 + 1e-6


@pytest.mark.parametrize("name", ["medial-posterior", "medial-anterior"])
def test_one_lab_s_turn_keeps_the_person(name):
    """``lab_turn=+-1``: every person's landmark X turned that way, the frames of the person's own
    turn where it is that way and their mirror image about the vertical where not; every other
    drawn value is the person's."""
    lab_turn = sh.LAB_TURNS[name]
    for seed in range(40):
        own, lab = sh.draw_subject(seed), sh.draw_subject(seed, lab_turn=lab_turn)
        for f in sh.Subject._fields:
            if f != "lab_frames":
                np.testing.assert_array_equal(getattr(own, f), getattr(lab, f), err_msg=f)
        assert np.all(np.sign(lab.lab_frames[:, 1, 0]) == lab_turn)  # X's posterior component: its turn
        same = np.sign(own.lab_frames[0, 1, 0]) == lab_turn
        flip = np.diag([1.0, 1.0 if same else -1.0, 1.0])  # y -> -y in the functional frame
        np.testing.assert_allclose(lab.lab_frames[:, :, 0], (flip @ own.lab_frames)[:, :, 0], atol=1e-12)
        if same:
            np.testing.assert_array_equal(lab.lab_frames, own.lab_frames)
    with pytest.raises(ValueError, match="lab_turn"):
        sh.draw_subject(1, lab_turn=0.5)


def test_screw_home_turns_the_tibia_externally_over_the_last_20_deg_of_extension(squats):
    """A few degrees (4.4-8.4 by the drawn ranges; about 5 in the literature) of external rotation
    from 20 deg of flexion to full extension, most of the coupling's rotation per degree there."""
    d20 = np.radians(20.0)
    for seed in range(40):
        subj = sh.draw_subject(seed)
        ie, _ = sh.knee_coupling(np.array([0.0, d20, np.radians(21.0), np.radians(60.0), np.radians(61.0)]),
                                 subj.screw_home, subj.ie_per_fe, subj.aa_per_fe)
        external = np.degrees(ie[1] - ie[0])  # IE internal positive: extending from 20 deg turns it back
        assert 3.0 < external < 10.0, (seed, external)
        rate_near_extension = ie[1] / d20
        assert rate_near_extension > 2 * (ie[4] - ie[3]) / np.radians(1.0)
    # in the simulated knee (squats: IE is the coupling alone): internal with flexion on the right
    # knee, the opposite sign on the left one in kneejax's computed convention
    for side, sign in (("right", 1.0), ("left", -1.0)):
        d = squats[side]
        fe, ie = d["sim_truth_functional_deg"][:, 0], d["sim_truth_functional_deg"][:, 1]
        near = (fe > 15) & (fe < 20)
        subj = sh.draw_subject(2)
        expected = np.degrees(sh.knee_coupling(np.radians(fe[near]), subj.screw_home, subj.ie_per_fe, 0.0)[0])
        assert near.sum() > 10 and np.all(sign * ie[near] > 3.0)
        np.testing.assert_allclose(sign * ie[near], expected, atol=1e-6)


def test_lab_truth_is_the_functional_knee_with_the_expected_cross_talk(walk):
    """The lab's angles are those of ``O_t^T R_AT/AS O_s``; to first order in the frames' rotation
    vectors ``a`` (thigh) and ``b`` (shank), flexion leaks into IE by ``sin(FE) a_y + (1 - cos FE) a_z``
    and into AA by ``(1 - cos FE) a_y - sin(FE) a_z`` on top of the standing offsets ``b - a``."""
    func, lab = walk["sim_truth_functional_deg"], walk["sim_truth_lab_deg"]
    o_t, o_s = walk["sim_lab_frames"]
    r_ts = Rotation.from_euler("XZY", func, degrees=True).as_matrix()  # Rx(FE) Rz(IE) Ry(AA), intrinsic
    np.testing.assert_allclose(np.degrees(sh.decompose(o_t.T @ r_ts @ o_s)), lab, atol=1e-6)
    a, b = Rotation.from_matrix(o_t).as_rotvec(), Rotation.from_matrix(o_s).as_rotvec()
    fe = np.radians(func[:, 0])
    c, s = np.cos(fe), np.sin(fe)
    predicted = np.degrees(np.stack([np.full_like(fe, b[0] - a[0]), b[2] + s * a[1] - c * a[2], b[1] - c * a[1] - s * a[2]], -1))
    m = _bouts(walk)
    diff, predicted = (lab - func)[m], predicted[m]
    dynamic = predicted[:, 1:] - np.degrees([b[2] - a[2], b[1] - a[1]])
    size = np.sqrt(np.mean(dynamic**2))
    assert 0.5 < size < 10.0  # degrees of IE/AA that a hinge would not have
    assert np.sqrt(np.mean((diff[:, 1:] - predicted[:, 1:]) ** 2)) < 0.25 * size


def test_simulate_command_writes_one_lab_s_people(tmp_path):
    """``kneejax simulate --human ... --truth lab --lab-turn NAME``: the lab's truth, its X turned
    that way on the recording's knee."""
    from kneejax import cli

    assert cli.main(["simulate", "--human", "squats", "--seed", "2", "--duration", "3", "--side", "left", "--truth", "lab",
                     "--lab-turn", "medial-anterior", "--out-dir", str(tmp_path)]) == 0
    with np.load(tmp_path / "human_squats_2.npz") as d:
        np.testing.assert_array_equal(d["truth_deg"], d["sim_truth_lab_deg"])
        frames = sh.mirror_matrix(d["sim_lab_frames"])  # stored as this (left) side's: back to the right-knee form
    assert np.all(np.sign(frames[:, 1, 0]) == sh.LAB_TURNS["medial-anterior"])


def _world_error(d, seg):
    """The vendor world's error, ``R_vendor R_true^T`` (N, 3, 3): a heading and a small tilt."""
    return _matrices(d[f"{seg}_quat"]) @ np.swapaxes(_matrices(d[f"sim_true_{seg}_quat"]), -1, -2)


def test_vendor_worlds_north_from_the_field_share_a_heading():
    """``vendor_heading="field"``: a 9D filter's world on the local magnetic north, so both IMUs'
    worlds are within the field's disturbance of the true one and of each other; ``"own"``: each
    its own heading. The tilt errors are the same draws either way."""
    own, field = (sh.simulate_human("cutting", 2, duration_s=14.0, vendor_heading=v) for v in ("own", "field"))
    assert str(field["sim_vendor_heading"]) == "field"
    heading = {}
    for seg in ("thigh", "shank"):
        e_own, e_field = _world_error(own, seg), _world_error(field, seg)
        np.testing.assert_allclose(e_field[:, :, 2], e_own[:, :, 2], atol=1e-9)  # where each puts the vertical
        heading[seg] = np.degrees(np.arctan2(e_field[:, 1, 0], e_field[:, 0, 0]))
        assert np.max(np.abs(heading[seg])) < 20.0, seg
    assert np.max(np.abs(heading["thigh"] - heading["shank"])) < 10.0
    rel = _world_error(own, "shank") @ np.swapaxes(_world_error(own, "thigh"), -1, -2)
    assert np.ptp(np.degrees(np.arctan2(rel[:, 1, 0], rel[:, 0, 0]))) > 5.0  # consumer filters drift apart by 0.3-0.8 deg/s
    with pytest.raises(ValueError, match="vendor_heading"):
        sh.simulate_human("cutting", 2, duration_s=14.0, vendor_heading="9d")


def test_simulate_command_writes_9d_vendor_worlds(tmp_path):
    """``kneejax simulate --human ... --vendor-heading field``: the recording's vendor worlds share
    north (and ``--frontal``, ``--beyond-fe``, ``--knee-turn`` and ``--lab-x-offset`` reach the simulator)."""
    from kneejax import cli

    assert cli.main(["simulate", "--human", "walking", "--seed", "1", "--duration", "4", "--vendor-heading", "field",
                     "--frontal", "gait_lab", "--beyond-fe", "gait_lab", "--knee-turn", "gait_lab", "--truth", "lab", "--lab-x-offset", "0", "7",
                     "--out-dir", str(tmp_path)]) == 0
    with np.load(tmp_path / "human_walking_1.npz") as d:
        assert str(d["sim_vendor_heading"]) == "field" and str(d["sim_frontal"]) == "gait_lab"
        assert str(d["sim_beyond_fe"]) == "gait_lab" and str(d["sim_knee_turn"]) == "gait_lab"
        np.testing.assert_array_equal(d["sim_lab_x_offset_deg"], [0.0, 7.0])
        e = [_world_error(d, seg) for seg in ("thigh", "shank")]
    assert np.max(np.abs(np.degrees(np.arctan2(e[0][:, 1, 0], e[0][:, 0, 0])))) < 20.0


def _hinge_elevation_sd_deg(d, seg):
    """SD over the bouts of the true hinge's elevation in the world, deg."""
    z = (_matrices(d[f"sim_true_{seg}_quat"]) @ np.asarray(d[f"true_n_{seg}"], float))[:, 2]
    m = np.zeros(len(z), bool)
    for a, b in d["trials"]:
        m[a:b] = True
    return float(np.degrees(np.std(np.arcsin(z[m]))))


def test_the_gait_lab_frontal_plane_tilts_the_thigh_s_hinge():
    """``frontal="gait_lab"``: each person's hip adduction, abduction and pelvic obliquity at gait-lab
    amplitudes, which tilt the thigh's hinge in the world as "small" (one set for all, nearly
    cancelling) does not; the rest of the person and the run are the same draws."""
    small, lab = (sh.simulate_human("walking", 1, duration_s=20.0, frontal=f) for f in ("small", "gait_lab"))
    assert str(lab["sim_frontal"]) == "gait_lab"
    np.testing.assert_allclose(small["sim_subject_frontal_deg"], sh.FRONTAL_SMALL_DEG)
    assert 7 <= lab["sim_subject_frontal_deg"][0] <= 11 and 3 <= lab["sim_subject_frontal_deg"][2] <= 5
    assert _hinge_elevation_sd_deg(small, "thigh") < 0.8 < 1.2 < _hinge_elevation_sd_deg(lab, "thigh")
    np.testing.assert_array_equal(small["truth_deg"], lab["truth_deg"])  # the knee's own angles are the same draws
    assert sh.draw_subject(2).frontal_deg != sh.draw_subject(3).frontal_deg
    with pytest.raises(ValueError, match="frontal"):
        sh.simulate_human("walking", 1, duration_s=20.0, frontal="perry")


def _beyond_cubic_in_fe_deg(d):
    """SD over the bouts of the functional truth's IE and AA less their cubic fit on its FE, deg."""
    t, m = np.asarray(d["sim_truth_functional_deg"]), _bouts(d)
    return metrics.beyond_fe_share(t[:, 1:], t[:, 0], m) * t[m, 1:].std(axis=0)


def test_ie_and_aa_beyond_fe_at_gait_lab_amplitudes():
    """``beyond_fe="gait_lab"``: each person's IE and AA waves through the gait cycle, which no function
    of FE explains, of the drawn SD (IE more: the turns, below); a bump of 1-2 times it 30-300 ms
    after each landing; the knee's FE and the rest of the run the same draws as ``"small"``, which
    adds nothing."""
    for seed in (1, 2):
        small, lab = (sh.simulate_human("walking", seed, duration_s=20.0, beyond_fe=b) for b in ("small", "gait_lab"))
        assert str(lab["sim_beyond_fe"]) == "gait_lab"
        np.testing.assert_array_equal(small["sim_subject_beyond_fe_sd_deg"], 0.0)
        sd = lab["sim_subject_beyond_fe_sd_deg"]
        assert all(lo <= s <= hi for s, (lo, hi) in zip(sd, sh.BEYOND_FE_SD_DEG))
        np.testing.assert_allclose(small["sim_truth_functional_deg"][:, 0], lab["sim_truth_functional_deg"][:, 0], atol=1e-9)
        added = np.sqrt(_beyond_cubic_in_fe_deg(lab) ** 2 - _beyond_cubic_in_fe_deg(small) ** 2)
        assert np.all(0.6 * sd < added) and added[1] < 1.5 * sd[1], (seed, added, sd)  # IE: the walk's turns add more
    small, lab = (sh.simulate_human("drop_landing", 2, duration_s=18.0, beyond_fe=b) for b in ("small", "gait_lab"))
    diff = np.abs(lab["sim_truth_functional_deg"] - small["sim_truth_functional_deg"])[:, 1:]
    sd, fs = lab["sim_subject_beyond_fe_sd_deg"], 100
    for k in lab["sim_landing_contact"]:
        peak = diff[k:k + int(0.6 * fs)].max(axis=0)
        assert np.all((0.95 * sd < peak) & (peak < 2.05 * sd)), (k, peak, sd)
        assert np.all(diff[k - fs] < 0.01 * sd)
    assert sh.draw_subject(2).beyond_fe_sd != sh.draw_subject(3).beyond_fe_sd
    with pytest.raises(ValueError, match="beyond_fe"):
        sh.simulate_human("walking", 1, duration_s=20.0, beyond_fe="large")


def test_a_turn_over_the_planted_foot_turns_the_knee():
    """:func:`sim_human._turn_ie`: over each stance the knee takes the person's share of the
    heading's change since the heel strike, opposite in sign (the tibia stays with the foot), and
    lets it go over the swing's first quarter cycle, smoothly, up to a soft limit; nothing for
    ``"small"``'s people."""
    subj = sh.draw_subject(1)
    fs, rate = 400.0, np.radians(90.0)  # a 90 deg/s turn, counter-clockwise seen from above
    t = np.arange(0.0, 4.0, 1 / fs)
    ph = t / 1.0  # 1 s strides
    ie = sh._turn_ie(subj, t, ph, rate * t, sh.TOE_OFF_PHASE)  # a left turn: a right knee, outside it, turns externally
    toe_off = np.searchsorted(ph, 2 + sh.TOE_OFF_PHASE)
    lim = sh.TURN_IE_LIMIT
    np.testing.assert_allclose(ie[toe_off], lim * np.tanh(-subj.beyond_fe_turn * rate * sh.TOE_OFF_PHASE / lim), rtol=1e-3)
    assert np.max(np.abs(sh._turn_ie(subj, t, ph, 10 * rate * t, sh.TOE_OFF_PHASE))) < lim  # the foot pivots beyond it
    assert np.all(np.abs(ie[(ph % 1 > sh.TOE_OFF_PHASE + 0.25) | (ph % 1 == 0)]) < 1e-12)
    # C1: a jump of the rate by f * rate would show as f * rate * fs in the second difference (times fs^2)
    assert np.max(np.abs(np.diff(ie, 2))) * fs**2 < 0.25 * subj.beyond_fe_turn * rate * fs
    np.testing.assert_array_equal(sh._turn_ie(subj._replace(beyond_fe_turn=0.0), t, ph, rate * t, sh.TOE_OFF_PHASE), 0.0)
    assert sh.BEYOND_FE_TURN[0] <= subj.beyond_fe_turn <= sh.BEYOND_FE_TURN[1]


def _thigh_swing_turn_deg(d):
    """The turn about the thigh's superior axis from its true hinge to the principal axis of its
    gyro over the bouts (the plane the thigh swings in), deg, counter-clockwise about ``Z``."""
    g = np.asarray(d["thigh_gyr"])[_bouts(d)]
    axis = np.linalg.svd(g, full_matrices=False)[2][0]
    n, z = (np.asarray(d[k], float) for k in ("true_n_thigh", "true_z_thigh"))
    axis = axis * np.sign(axis @ n)
    return float(np.degrees(np.arctan2(np.cross(n, axis) @ z, axis @ n)))


def test_a_femur_turned_from_the_hip_s_axis_turns_the_thigh_s_swing_plane():
    """``knee_turn="gait_lab"``: the thigh swings about the hip's flexion axis, so the plane it
    swings in turns from the knee's axis by the person's drawn turn (internal positive, mirrored on
    a left leg); the knee's own angles are the same draws as with ``"none"``."""
    turn = np.degrees(sh.draw_subject(1).knee_turn)
    assert sh.KNEE_TURN_DEG[0] <= turn <= sh.KNEE_TURN_DEG[1] and abs(turn) > 3.0  # seed 1: a turn to see
    for side, sign in (("right", 1.0), ("left", -1.0)):
        none, lab = (sh.simulate_human("walking", 1, duration_s=20.0, sensors="ideal", side=side, knee_turn=k)
                     for k in ("none", "gait_lab"))
        assert str(lab["sim_knee_turn"]) == "gait_lab" and none["sim_subject_knee_turn"] == 0.0
        np.testing.assert_allclose(_thigh_swing_turn_deg(lab) - _thigh_swing_turn_deg(none), -sign * turn, atol=0.5)
        np.testing.assert_allclose(lab["sim_truth_functional_deg"], none["sim_truth_functional_deg"], atol=1e-9)
    with pytest.raises(ValueError, match="knee_turn"):
        sh.simulate_human("walking", 1, duration_s=20.0, knee_turn="out")


def test_a_lab_s_landmark_offset_range_keeps_the_person():
    """``lab_x_offset_deg``: the landmark ``X`` drawn in another range from the flexion axis (here a
    lab whose ``X`` lies near the knee's axis), every other drawn value the person's; a range that
    is not one is an error."""
    offsets = []
    for seed in range(20):
        own, near = sh.draw_subject(seed), sh.draw_subject(seed, lab_x_offset_deg=(0.0, 7.0))
        for f in sh.Subject._fields:
            if f != "lab_frames":
                np.testing.assert_array_equal(getattr(own, f), getattr(near, f), err_msg=f)
        offsets += [_deg_between(o[:, 0], [1.0, 0, 0]) for o in near.lab_frames]
    # at least as far as the X's elevation above the functional hinge's tilt allows (at most 4 + 3)
    assert max(offsets) <= 7.0 + 1e-9 and min(offsets) < 3.0
    d = sh.simulate_human("walking", 1, duration_s=4.0, truth="lab", lab_x_offset_deg=(0.0, 7.0))
    np.testing.assert_array_equal(d["sim_lab_x_offset_deg"], [0.0, 7.0])
    for seg in ("thigh", "shank"):
        assert _deg_between(d[f"true_lab_n_{seg}"], d[f"true_n_{seg}"]) <= 7.0 + 1e-6
    for bad in ((7.0, 0.0), (-1.0, 5.0), (10.0, 60.0)):
        with pytest.raises(ValueError, match="lab_x_offset_deg"):
            sh.draw_subject(1, lab_x_offset_deg=bad)


def test_a_squat_flexes_the_thigh_in_the_knee_s_plane_whatever_its_turn():
    """In :data:`~kneejax.sim_human.KNEE_PLANE_MOVEMENTS` the knee's turn is the whole leg's plane
    (a hip rotation): the thigh's swing plane stays across the knee's axis as with ``"none"`` (up to
    what the pelvis's tilt, now across the leg's plane, adds), not turned by the person's 11.6 deg as
    in gait; the standing pose is turned by it and the knee's angles are the same."""
    assert "squats" in sh.KNEE_PLANE_MOVEMENTS and "walking" not in sh.KNEE_PLANE_MOVEMENTS
    turn = sh.draw_subject(1).knee_turn
    none, lab = (sh.simulate_human("squats", 1, duration_s=10.0, sensors="ideal", knee_turn=k) for k in ("none", "gait_lab"))
    assert abs(_thigh_swing_turn_deg(lab) - _thigh_swing_turn_deg(none)) < 0.25 * np.degrees(abs(turn))
    np.testing.assert_allclose(lab["sim_truth_functional_deg"], none["sim_truth_functional_deg"], atol=1e-9)
    a, b = none["still"]
    # the standing pose: the thigh turned by the knee's turn about the vertical
    for q_none, q_lab in zip(none["thigh_quat"][a:b:50], lab["thigh_quat"][a:b:50]):
        R = Rotation.from_quat(q_none, scalar_first=True).inv() * Rotation.from_quat(q_lab, scalar_first=True)
        assert abs(np.degrees(R.magnitude()) - np.degrees(abs(turn))) < 1.0
