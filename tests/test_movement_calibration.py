"""Calibration from ordinary movement (kneejax.movement_calibration) and mirrored population offsets."""

import json
import re

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import kneejax
from kneejax import sim
from kneejax.calibration import Calibration, adjust_calibration
from kneejax.movement_calibration import _displaced, angle_uncertainty, calibrate_movement
from kneejax.params import adjust_from_json, offsets_to_json
from kneejax.uncertainty import UncertaintyModel


def _angle_deg(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(min(1.0, abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b)))))


@pytest.fixture(scope="module")
def gait():
    """A rigid hinge (ideal sensors) in gait-like movement: the flexion-only window is not used."""
    d = sim.simulate_session("gait", n_trials=1, seed=3, fs=64.0, profile=sim.SensorProfile.ideal(), trial_s=(30.0, 30.0))
    s = kneejax.validate_session(d)
    cal, fit = calibrate_movement(s, with_fit=True)
    return d, s, cal, fit


def test_movement_axes_exact_for_a_hinge(gait):
    d, _, cal, fit = gait
    # a hinge whose axis is horizontal in the still pose: the fit is close to exact
    assert _angle_deg(cal.n_thigh, d["sim_hinge_thigh"]) < 1.0
    assert _angle_deg(cal.n_shank, d["sim_hinge_shank"]) < 1.0
    assert float(cal.movement) == 1.0
    assert float(fit.sagittal) == 0.0  # "auto": a rigid hinge keeps the fitted axes
    sig = np.asarray(fit.sigma_deg)
    assert np.all(np.isfinite(sig)) and np.all(sig > 0)
    # the fit's own conditioning, not the Calibration's default of 1
    assert 0.02 < float(cal.identifiability) < 1.0 and float(cal.identifiability) == float(fit.identifiability)


def test_identifiability_over_the_free_coordinates():
    from kneejax.movement_calibration import _identifiability

    q, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))
    h = np.zeros((4, 4))
    free = np.array([1.0, 0.0, 1.0, 1.0])  # the second coordinate fixed: its row and column are zero
    idx = np.flatnonzero(free)
    h[np.ix_(idx, idx)] = q @ np.diag([9.0, 4.0, 0.25]) @ q.T
    assert float(_identifiability(jnp.asarray(h), jnp.asarray(free))) == pytest.approx(np.sqrt(0.25 / 9.0), rel=1e-5)
    all_free = np.diag([4.0, 1.0, 1.0, 0.0])  # a direction the movement does not determine
    assert float(_identifiability(jnp.asarray(all_free), jnp.ones(4))) == 0.0


@pytest.mark.parametrize("knee3d", [True, False])
def test_sagittal_axes_undo_the_coupling_of_a_3d_knee(knee3d):
    """Ideal sensors, a person walking (no calibration movement used): with IE and AA coupled to
    FE the fitted axes are several degrees off, the sagittal thigh axis and the stand-referenced
    shank axis (``kneejax.calibrate``) within a few; for a hinge knee the fit is exact and the
    sagittal axes cost the thigh's motion out of its swing plane. ``"auto"`` takes the sagittal
    axes for the 3D knee (its fit residual is large)."""
    from kneejax import sim_human

    d = sim_human.simulate_human("walking", 3, sensors="ideal", tissue=False, knee3d=knee3d, duration_s=12.0)
    s = kneejax.validate_session(d)
    err = {}
    for axes in ("fit", "sagittal"):
        cal = kneejax.calibrate(s, axes=axes)
        err[axes] = (_angle_deg(cal.n_thigh, d["true_n_thigh"]), _angle_deg(cal.n_shank, d["true_n_shank"]))
    if knee3d:
        # measured: fit 10.1 / 11.7 deg, sagittal 1.8 / 6.3
        assert min(err["fit"]) > 8.0 and err["sagittal"][0] < 3.0 and err["sagittal"][1] < 0.7 * err["fit"][1], err
        assert float(calibrate_movement(s, with_fit=True)[1].sagittal) == 1.0
    else:
        assert max(err["fit"]) < 1.0 and max(err["sagittal"]) < 3.0, err  # measured 0.4 / 0.4, 1.8 / 0.4
    with pytest.raises(ValueError, match="axes must be one of"):
        calibrate_movement(s, axes="pca")


def _swing_normal_np(gyr, up, fs, min_rate=0.2):
    """The plain-NumPy reading of ``axes="swing"``: the principal axis of a segment's low-passed
    rates with their superior component removed, over the samples that turn."""
    from kneejax.hinge_constraint import lowpass

    g = lowpass(np.asarray(gyr, np.float64), fs, 5.0)
    g = g[np.linalg.norm(g, axis=1) > min_rate]
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    g = g - (g @ up)[:, None] * up
    return np.linalg.eigh(g.T @ g)[1][:, -1]


def test_swing_axes_are_each_segments_plane_normal(gait):
    """``axes="swing"``: both hinges across the planes the segments swing in (the thigh's as
    ``"sagittal"`` takes it), signs decided on them (here, where the fit is determined, the fit's),
    and ``kneejax.calibrate`` leaves the shank's unturned."""
    _, s, fitted, _ = gait
    cal, fit = calibrate_movement(s, axes="swing", with_fit=True)
    assert float(fit.sagittal) == 2.0
    for seg in ("thigh", "shank"):
        n = np.asarray(getattr(cal, f"n_{seg}"))
        want = _swing_normal_np(getattr(s, f"{seg}_gyr"), getattr(cal, f"a0_{seg}"), s.fs)
        assert _angle_deg(n, want) < 0.5, seg  # the fit's rates are subsampled and impact-masked
        assert float(n @ np.asarray(getattr(fitted, f"n_{seg}"))) > 0  # the fit's signs
    np.testing.assert_array_equal(np.asarray(kneejax.calibrate(s, "movement", axes="swing").n_shank), np.asarray(cal.n_shank))


@pytest.mark.parametrize("movement, both", [("squats", True), ("sit_to_stand", False)])
def test_an_undetermined_fit_takes_both_swing_planes(movement, both):
    """A person's squats: thigh and shank turn about parallel axes in step, the fit does not
    determine the axes (identifiability under ``AUTO_IDENTIFIABILITY``) and its shank lands tens of
    degrees off; the shank swings, so ``"auto"`` takes both hinges from the swing planes, signed
    for positive flexion. A sit-to-stand's fit is as ill-conditioned, but its shank hardly swings:
    the fitted shank stays (turned by the mean IE)."""
    from kneejax import sim_human
    from kneejax.movement_calibration import AUTO_IDENTIFIABILITY

    d = sim_human.simulate_human(movement, seed=1, duration_s=30)
    d = {k: v for k, v in d.items() if k != "hinge_cal"}
    s = kneejax.with_orientation(kneejax.validate_session(d, source="test"))
    cal, fit = calibrate_movement(s, with_fit=True)
    assert float(fit.identifiability) < AUTO_IDENTIFIABILITY
    assert float(fit.sagittal) == (2.0 if both else 1.0)
    if both:
        want = _swing_normal_np(s.shank_gyr, cal.a0_shank, s.fs)
        assert _angle_deg(cal.n_shank, want) < 0.5
        assert _angle_deg(cal.n_shank, d["true_n_shank"]) < 20
    for seg in ("thigh", "shank"):  # flexion positive: the truth's sense
        assert float(np.dot(getattr(cal, f"n_{seg}"), d[f"true_n_{seg}"])) > 0, seg


def test_movement_signs_give_positive_flexion(gait):
    d, s, cal, _ = gait
    r = kneejax.estimate(s, cal)
    fe_true = d["truth_deg"][:, 0]
    assert np.corrcoef(np.asarray(r.fe), fe_true)[0, 1] > 0.99
    assert float(np.sqrt(np.mean((np.asarray(r.fe) - fe_true) ** 2))) < 2.0


def test_flipped_axes_are_worse(gait):
    """The sign choice is not arbitrary: flipping the shank axis alone breaks FE."""
    d, s, cal, _ = gait
    bad = eqx.tree_at(lambda c: c.n_shank, cal, -cal.n_shank)
    err = lambda c: float(np.sqrt(np.mean((np.asarray(kneejax.estimate(s, c).fe) - d["truth_deg"][:, 0]) ** 2)))  # noqa: E731
    assert err(bad) > 5 * err(cal) + 1.0


def test_angle_uncertainty_zero_cov_and_scaling(gait):
    _, s, cal, _ = gait
    signals = kneejax.Signals.from_session(s)
    run = lambda c: kneejax.estimate(signals, c)  # noqa: E731
    axes_only = UncertaintyModel()  # the axes' covariance alone (no per-sample terms)
    zero = angle_uncertainty(run, eqx.tree_at(lambda c: c.axis_cov, cal, jnp.zeros((4, 4))), model=axes_only)
    assert zero == (0.0, 0.0, 0.0)
    one = angle_uncertainty(run, eqx.tree_at(lambda c: c.axis_cov, cal, jnp.eye(4) * np.radians(1.0) ** 2), model=axes_only)
    four = angle_uncertainty(run, eqx.tree_at(lambda c: c.axis_cov, cal, jnp.eye(4) * np.radians(2.0) ** 2), model=axes_only)
    assert one.ie > 0 and one.aa > 0
    # first order: twice the axis sigma, about twice the angle sigma
    assert four.ie == pytest.approx(2 * one.ie, rel=0.15)


def test_displaced_moves_by_the_angle(gait):
    _, _, cal, _ = gait
    moved = _displaced(cal, jnp.asarray(np.radians([1.0, 0.0, 0.0, 2.0]), jnp.float32))
    assert _angle_deg(moved.n_thigh, cal.n_thigh) == pytest.approx(1.0, abs=0.02)
    assert _angle_deg(moved.n_shank, cal.n_shank) == pytest.approx(2.0, abs=0.02)


def test_calibrate_method_keyword(gait):
    _, s, _, _ = gait
    assert float(kneejax.calibrate(s).movement) == 0.0  # the paper's calibration stays the default with hinge_cal
    with pytest.raises(ValueError, match="calibration method"):
        kneejax.calibrate(s, "bogus")


def test_too_little_movement_is_an_error():
    d = sim.simulate_session("pure_fe", n_trials=1, seed=1, fs=64.0, profile=sim.SensorProfile.ideal())
    n = int(d["still"][1])
    still = {k: (v[:n] if isinstance(v, np.ndarray) and v.ndim and len(v) == len(d["thigh_gyr"]) else v) for k, v in d.items()}
    still["hinge_cal"] = np.array([0, n])
    still.pop("trials")
    with pytest.raises(ValueError, match="too little movement"):
        calibrate_movement(kneejax.Session(**{k: still.get(k) for k in ("fs", "thigh_gyr", "shank_gyr", "thigh_acc", "shank_acc",
                                                                       "thigh_quat", "shank_quat", "still", "hinge_cal")}))


def test_mirrored_offsets():
    a0 = jnp.array([0.0, 0.0, 9.81])
    cal = Calibration(a0_thigh=a0, a0_shank=a0, n_thigh=jnp.array([1.0, 0, 0]), n_shank=jnp.array([1.0, 0, 0]))
    off = np.radians([[0.0, 3.0], [0.0, 3.0]])
    right = adjust_calibration(cal, off, np.zeros(2), 1.0)
    left = adjust_calibration(cal, off, np.zeros(2), -1.0)
    # a turn about the anatomical Z is mirrored: opposite sides of X
    assert float(right.n_thigh[1]) == pytest.approx(-float(left.n_thigh[1]), abs=1e-6)
    assert abs(float(right.n_thigh[1])) == pytest.approx(np.sin(np.radians(3.0)), abs=1e-4)
    batched = adjust_calibration(jax_stack([cal, cal]), off, np.zeros(2), jnp.array([1.0, -1.0]))
    np.testing.assert_allclose(np.asarray(batched.n_thigh[1]), np.asarray(left.n_thigh), atol=1e-6)


def jax_stack(cals):
    import jax

    return jax.tree.map(lambda *x: jnp.stack(x), *cals)


def test_params_json_mirroring_backward_compatible(tmp_path):
    a0 = jnp.array([0.0, 0.0, 9.81])
    cal = Calibration(a0_thigh=a0, a0_shank=a0, n_thigh=jnp.array([1.0, 0, 0]), n_shank=jnp.array([1.0, 0, 0]))
    block = offsets_to_json(np.array([[0.0, 3.0], [0.0, 3.0]]), np.zeros(2))
    new, old = tmp_path / "new.json", tmp_path / "old.json"
    new.write_text(json.dumps({"params": {}, "calibration": block}))
    legacy = dict(block)
    legacy.pop("mirrored")
    old.write_text(json.dumps({"params": {}, "calibration": legacy}))
    r, lft = adjust_from_json(new, cal, "right"), adjust_from_json(new, cal, "left")
    assert float(r.n_thigh[1]) == pytest.approx(-float(lft.n_thigh[1]), abs=1e-6)
    # a file without "mirrored" (written before) applies its offsets unchanged to either knee
    np.testing.assert_allclose(np.asarray(adjust_from_json(old, cal, "left").n_thigh), np.asarray(r.n_thigh), atol=1e-6)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"params": {}, "calibration": dict(block, mirrored="yes")}))
    with pytest.raises(ValueError, match="calibration.mirrored"):
        adjust_from_json(bad, cal, "left")


def test_cli_summary_and_strict_refuses_unsupported_ie_aa(gait, tmp_path, capsys):
    from kneejax.cli import main

    d, _, _, _ = gait
    path = tmp_path / "gait.npz"
    sim.save_session(path, d)
    out = tmp_path / "a.csv"
    assert main(["estimate", str(path), "--out", str(out), "--calibration-method", "movement"]) == 0
    text = first = capsys.readouterr().out
    assert "from ordinary movement" in text and "uncertainty" in text and "IE " in text
    # a calibration from ordinary movement gets the stand-anchored correction unless one is asked for
    assert "correction: tracked (the default for a calibration from ordinary movement" in text and "hint" not in text
    paper = tmp_path / "p.csv"
    assert main(["estimate", str(path), "--out", str(paper), "--calibration-method", "movement", "--correction", "paper"]) == 0
    text = capsys.readouterr().out
    assert "correction: paper;" in text and "--correction tracked or standing" in text  # the paper's updates in movement: a hint
    sag = tmp_path / "s.csv"
    assert main(["estimate", str(path), "--out", str(sag), "--calibration-method", "movement", "--movement-axes", "sagittal",
                 "--correction", "tracked"]) == 0
    text = capsys.readouterr().out
    assert sag.exists() and "correction: tracked" in text
    # one definition of the gap: the summary's longest gap is the longest run of used = 0 in the CSV
    rows = np.loadtxt(sag, delimiter=",", skiprows=1)
    used, update = rows[:, 7] > 0.5, rows[:, 6] > 0.5
    assert np.all(used[update]) and used.sum() > update.sum()  # the tracked variant's own measurements too
    runs = np.diff(np.flatnonzero(np.concatenate([[True], used, [True]]))) - 1
    gap = float(re.search(r"longest gap ([0-9.]+) s", text).group(1))
    assert abs(runs.max() / d["fs"] - gap) <= 0.05 + 1.0 / d["fs"]
    refused = tmp_path / "b.csv"
    code = main(["estimate", str(path), "--out", str(refused), "--calibration-method", "movement", "--strict",
                 "--max-ie-aa-sigma", "0.001"])
    assert code == 2 and not refused.exists()
    assert "IE and AA not supported by the calibration" in capsys.readouterr().err
    # a limit between the two: the warning names the one above it only
    sigma = {k: float(v) for k, v in re.findall(r"\b(IE|AA) ([0-9.]+)", first.split("uncertainty", 1)[1].splitlines()[0])}
    low, high = sorted(sigma, key=sigma.get)
    if sigma[high] > sigma[low] + 0.2:
        assert main(["estimate", str(path), "--out", str(refused), "--calibration-method", "movement", "--strict",
                     "--max-ie-aa-sigma", f"{(sigma[low] + sigma[high]) / 2:.2f}"]) == 2
        err = capsys.readouterr().err
        assert f"{high} not supported by the calibration" in err and f"{low} {sigma[low]:.1f}" not in err
    # the paper's calibration stays the default where the session has hinge_cal
    assert main(["estimate", str(path), "--out", str(tmp_path / "c.csv")]) == 0
    text = capsys.readouterr().out
    assert "the paper's, from the flexion-only hinge_cal window" in text and "hint" not in text
    assert "correction: paper;" in text  # and the paper's correction with it


def test_default_correction_follows_the_calibration(tmp_path):
    """No --correction: the paper's for the paper's calibration, tracked for one from movement;
    --correction, --no-correction and a PARAMS.json's own correction win."""
    from kneejax.outputs import EstimateOptions, method_for

    a0 = jnp.array([0.0, 0.0, 9.81])
    paper = Calibration(a0_thigh=a0, a0_shank=a0, n_thigh=jnp.array([1.0, 0, 0]), n_shank=jnp.array([1.0, 0, 0]))
    moved = eqx.tree_at(lambda c: c.movement, paper, jnp.asarray(1.0))
    assert kneejax.default_correction(paper) == "paper" and kneejax.default_correction(moved) == "tracked"
    assert method_for(EstimateOptions())(paper)[1] == "paper" and method_for(EstimateOptions())(moved)[1] == "tracked"
    assert method_for(EstimateOptions(correction="robust"))(moved)[1] == "robust"
    assert method_for(EstimateOptions(no_correction=True))(moved)[1] == "none"
    tuned = tmp_path / "params.json"
    tuned.write_text(json.dumps({"params": {"correction": "smoother"}}))
    assert method_for(EstimateOptions(params=str(tuned)))(moved)[1] == "smoother"
    assert method_for(EstimateOptions(params=str(tuned)))(paper)[1] == "smoother"
    thresholds = tmp_path / "thresholds.json"  # thresholds alone: the default by the calibration
    thresholds.write_text(json.dumps({"params": {"tilt_max_deg": 4.0}}))
    assert method_for(EstimateOptions(params=str(thresholds)))(moved)[1] == "tracked"
    assert method_for(EstimateOptions(params=str(thresholds)))(paper)[1] == "paper"
    assert kneejax.corrections.name_of(method_for(EstimateOptions())(moved)[0].correction) == "tracked"


def _knee_poses_np(s):
    """The knee's pose (shank sensor -> thigh sensor, scipy rotations) at every sample and its mean
    over the still stand."""
    rel = (Rotation.from_quat(np.asarray(s.thigh_quat, np.float64), scalar_first=True).inv()
           * Rotation.from_quat(np.asarray(s.shank_quat, np.float64), scalar_first=True))
    return rel, rel[int(s.still[0]):int(s.still[1])].mean()


def _helical_np(s):
    """The plain-NumPy reading of ``axes="helical"``: the principal axis of the rotation vectors of
    the knee's rotation since the stand (thigh sensor frame), the shank's the same line in the
    shank's frame at the stand, each made perpendicular to its superior axis."""
    rel, stand = _knee_poses_np(s)
    a, b = int(s.still[0]), int(s.still[1])
    rv = (rel * stand.inv()).as_rotvec()
    moving = (np.linalg.norm(s.thigh_gyr, axis=1) > 0.2) | (np.linalg.norm(s.shank_gyr, axis=1) > 0.2)
    j_t = np.linalg.eigh(rv[moving].T @ rv[moving])[1][:, -1]
    j_s = stand.inv().apply(j_t)
    out = []
    for j, acc in ((j_t, s.thigh_acc), (j_s, s.shank_acc)):
        up = np.mean(np.asarray(acc, np.float64)[a:b], axis=0)
        up /= np.linalg.norm(up)
        j = j - (j @ up) * up
        out.append(j / np.linalg.norm(j))
    return out


def test_helical_axes_are_the_relative_rotation_s_axis(gait):
    """``axes="helical"`` on a rigid hinge whose two orientations share one world (ideal sensors):
    the hinge itself, signed as the fit's, and the plain-NumPy reading of the finite helical axis;
    its rotation vectors lie on one line."""
    from kneejax.movement_calibration import HELICAL_MAX_SPREAD

    d, s, fitted, _ = gait
    cal, fit = calibrate_movement(s, axes="helical", with_fit=True)
    assert float(fit.helical_spread) < 0.01
    assert HELICAL_MAX_SPREAD > 0.1
    for seg, want in zip(("thigh", "shank"), _helical_np(s)):
        n = np.asarray(getattr(cal, f"n_{seg}"))
        assert _angle_deg(n, want) < 0.5, seg  # the fit's samples are a subsampled, impact-masked subset
        assert _angle_deg(n, d[f"sim_hinge_{seg}"]) < 1.0, seg
        assert float(n @ np.asarray(getattr(fitted, f"n_{seg}"))) > 0, seg


@pytest.mark.parametrize("vendor_heading", ["field", "own"])
def test_helical_axes_need_one_world(vendor_heading):
    """A person walking, consumer sensors: where the vendor's worlds take north from the same
    magnetic field the helical axis matches its NumPy reading (and turns with the knee's coupling,
    as a functional axis does); where each world has its own heading ``kneejax.calibrate`` refuses
    it, naming the recording and what it needs."""
    from kneejax import sim_human

    d = sim_human.simulate_human("walking", 2, duration_s=20.0, vendor_heading=vendor_heading)
    s = kneejax.validate_session(d, source="walk.npz")
    if vendor_heading == "own":
        with pytest.raises(ValueError, match=r"walk\.npz: .*rad per rad.*one world"):
            kneejax.calibrate(s, axes="helical")
        return
    cal = kneejax.calibrate(s, axes="helical")
    for seg, want in zip(("thigh", "shank"), _helical_np(s)):
        assert _angle_deg(getattr(cal, f"n_{seg}"), want) < 1.0, seg
        assert float(np.dot(getattr(cal, f"n_{seg}"), d[f"true_n_{seg}"])) > 0, seg  # flexion positive
        assert _angle_deg(getattr(cal, f"n_{seg}"), d[f"true_n_{seg}"]) < 15.0, seg


def test_cli_refuses_helical_axes_of_two_worlds(tmp_path, capsys):
    """``kneejax estimate --movement-axes helical`` on a recording whose orientations are in two
    worlds: exit 2, the file and the reason named, nothing written."""
    from kneejax import cli, sim_human

    path = tmp_path / "walk.npz"
    sim.save_session(str(path), sim_human.simulate_human("walking", 2, duration_s=20.0))
    out = tmp_path / "a.csv"
    assert cli.main(["estimate", str(path), "--movement-axes", "helical", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "walk.npz" in err and "one world" in err
    assert not out.exists()


def test_stand_axes_carry_the_thigh_s_hinge_to_the_shank(gait):
    """``axes="stand"``: the thigh's hinge across its swing plane (as ``"sagittal"``) and the
    shank's the same line through the knee's pose at the stand (plain NumPy, scipy's rotations),
    signed for positive flexion, and not turned by the mean IE afterwards."""
    d, s, _, _ = gait
    cal, fit = calibrate_movement(s, axes="stand", with_fit=True)
    assert float(fit.sagittal) == 3.0
    _, stand = _knee_poses_np(s)
    thigh = _swing_normal_np(s.thigh_gyr, cal.a0_thigh, s.fs)
    shank = stand.inv().apply(thigh)
    up = np.asarray(cal.a0_shank, np.float64) / np.linalg.norm(cal.a0_shank)
    shank -= (shank @ up) * up
    assert _angle_deg(cal.n_thigh, thigh) < 0.5 and _angle_deg(cal.n_shank, shank) < 0.5
    for seg in ("thigh", "shank"):  # the rigid hinge: the swing plane costs the thigh about 2 deg
        assert _angle_deg(getattr(cal, f"n_{seg}"), d[f"sim_hinge_{seg}"]) < 3.0, seg
        assert float(np.dot(getattr(cal, f"n_{seg}"), d[f"sim_hinge_{seg}"])) > 0, seg
    np.testing.assert_array_equal(np.asarray(kneejax.calibrate(s, "movement", axes="stand").n_shank), np.asarray(cal.n_shank))


def test_stand_axes_find_a_still_shank_s_hinge():
    """A person's sit-to-stand (ideal sensors, so one world): the shank hardly turns and the fit
    leaves its axis far off; carried through the stand it is within a few degrees."""
    from kneejax import sim_human

    d = sim_human.simulate_human("sit_to_stand", 2, sensors="ideal", tissue=False, duration_s=30.0)
    s = kneejax.validate_session({k: v for k, v in d.items() if k != "hinge_cal"}, source="sts")
    auto, stand = (kneejax.calibrate(s, axes=axes) for axes in ("auto", "stand"))
    # measured: 57.4 deg with "auto", 2.1 with "stand" (the thigh's own error, carried)
    assert _angle_deg(auto.n_shank, d["true_n_shank"]) > 20.0
    assert _angle_deg(stand.n_shank, d["true_n_shank"]) < 3.0
    assert _angle_deg(stand.n_thigh, d["true_n_thigh"]) < 3.0


def test_tilt_variation_about_the_means():
    from kneejax.movement_calibration import _tilt_variation

    t = np.linspace(0.0, 20.0, 400)
    tilt = np.sin(np.radians(3.0)) * np.sin(t)  # a common tilt of 3 deg amplitude
    w = np.ones_like(t)
    # a constant elevation (an axis error, the stand's) adds nothing; the opposite sign reads -1
    r, rms_t, rms_s = _tilt_variation(jnp.asarray(tilt + 0.2), jnp.asarray(2.0 * tilt - 0.1), jnp.asarray(w))
    assert float(r) == pytest.approx(1.0, abs=1e-5)
    assert float(rms_t) == pytest.approx(np.arcsin(np.std(tilt)), rel=1e-4)
    assert float(rms_s) == pytest.approx(np.arcsin(2.0 * np.std(tilt)), rel=1e-4)
    r, *_ = _tilt_variation(jnp.asarray(tilt), jnp.asarray(-tilt), jnp.asarray(w))
    assert float(r) == pytest.approx(-1.0, abs=1e-5)
    # zero weight where the samples do not count
    r, *_ = _tilt_variation(jnp.asarray(tilt), jnp.asarray(np.where(t < 10, -tilt, tilt)), jnp.asarray((t >= 10).astype(float)))
    assert float(r) == pytest.approx(1.0, abs=1e-5)


def test_relative_sign_where_both_segments_swing_one_way():
    """Slow knee cycles of a soft-tissue body whose thigh swings the way the shank does (the tuning
    population's gait): there the wrong relative sign gives the larger mean flexion, and the
    hinges' shared frontal sway (a few deg) has to tell the sign."""
    d = sim.simulate_session("gait", n_trials=1, seed=5003, fs=64.0, profile=sim.SensorProfile.consumer(),
                             body=sim.BodyProfile(), trial_s=(30.0, 30.0))
    s = kneejax.validate_session(d)
    fe = np.asarray(kneejax.estimate(s, calibrate_movement(s)).fe)
    m = kneejax.evaluation.trial_mask(s)
    assert float(np.sqrt(np.mean((fe[m] - d["truth_deg"][m, 0]) ** 2))) < 2.5


def test_sway_removes_the_segments_own_swing():
    """An axis error tilts the hinge as the segment swings about it; _sway takes that out and keeps
    a sway of the hinge itself."""
    from kneejax.movement_calibration import _sway

    t = np.linspace(0.0, 30.0, 3000)
    pitch = np.radians(40.0) * np.sin(1.3 * t) ** 2  # the segment's swing about its hinge (x)
    sway = np.radians(3.0) * np.sin(0.37 * t + 1.0)  # the hinge's own tilt about the anterior axis (y)
    up, j = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
    err = np.radians(6.0)
    j_hat = np.array([np.cos(err), np.sin(err), 0.0])  # 6 deg off about the vertical
    w = np.ones_like(t)

    def vertical(with_sway):
        # the world's vertical in the sensor frame: R_x(pitch)^T then the sway about y
        s = sway if with_sway else 0.0 * sway
        return np.stack([-np.sin(s), np.cos(s) * np.sin(pitch), np.cos(s) * np.cos(pitch)], axis=1)

    v = vertical(False)
    z = v @ j_hat
    assert np.degrees(np.std(z)) > 1.0  # the error alone tilts the hinge by more than a degree
    left = np.asarray(_sway(jnp.asarray(v), jnp.asarray(j_hat), jnp.asarray(up), jnp.asarray(w)))
    # the ridge keeps (e / prior)^2 / (1 + (e / prior)^2) of it: 14% for 6 deg against 15
    k = (6.0 / 15.0) ** 2
    assert np.std(left) == pytest.approx(k / (1 + k) * np.std(z), rel=0.15)
    v = vertical(True)
    left = np.asarray(_sway(jnp.asarray(v), jnp.asarray(j_hat), jnp.asarray(up), jnp.asarray(w)))
    truth = v @ j - np.mean(v @ j)
    assert abs(np.corrcoef(left, truth)[0, 1]) > 0.95 and np.std(left) == pytest.approx(np.std(truth), rel=0.1)
    # no swing at all, only the sway: the vertical's component across the hinge is then the sway
    # times sin(6 deg), collinear with z; the ridge keeps the sway as a sway, not a huge axis error
    v = np.stack([-np.sin(sway), 0.0 * t, np.cos(sway)], axis=1)
    flat = np.asarray(_sway(jnp.asarray(v), jnp.asarray(j_hat), jnp.asarray(up), jnp.asarray(w)))
    z = v @ j_hat
    assert np.std(flat) > 0.9 * np.std(z) and np.corrcoef(flat, z)[0, 1] > 0.999


@pytest.fixture(scope="module")
def walkers():
    """A simulated walker (seed 2, 20 s, no flexion-only movement) with each frontal plane of
    ``sim_human``: ``{frontal: (Session, Calibration)}``."""
    from kneejax import sim_human

    out = {}
    for frontal in ("small", "gait_lab"):
        d = sim_human.simulate_human("walking", 2, duration_s=20.0, frontal=frontal)
        d.pop("hinge_cal", None)
        s = kneejax.validate_session(d)
        out[frontal] = s, calibrate_movement(s)
    return out


def test_hinge_sway_reads_the_frontal_plane_of_the_gait(walkers):
    """kneejax.movement_calibration.hinge_sway on simulated walkers: the gait-lab frontal plane
    (hip adduction, pelvic obliquity) tilts the thigh's hinge beyond its swing as the default one
    does not, and with the axes' relative sign right the two hinges' elevations correlate."""
    from kneejax.movement_calibration import hinge_sway

    sway = {frontal: hinge_sway(s, cal) for frontal, (s, cal) in walkers.items()}
    s, cal = walkers["gait_lab"]
    assert sway["small"].thigh_deg < 0.8 < 1.2 < sway["gait_lab"].thigh_deg
    assert sway["gait_lab"].correlation > 0.2
    flipped = hinge_sway(s, eqx.tree_at(lambda c: c.n_shank, cal, -cal.n_shank))
    assert flipped.correlation == pytest.approx(-sway["gait_lab"].correlation, abs=1e-5)


def test_the_wrong_relative_sign_hyperextends_a_walker(walkers):
    """The premise of the sign rule's last word (_relative_sign): on a person's gait the right
    relative sign keeps the knee above -10 deg, the wrong one swings it far past straight."""
    from kneejax.movement_calibration import HYPEREXTENSION_SHARE, _session_inputs, _stretch_flexion

    s, cal = walkers["small"]
    data, _, _ = _session_inputs(s)
    j_t, j_s = (jnp.asarray(a, jnp.float32) for a in (cal.n_thigh, cal.n_shank))
    (fe, _, past), (_, _, wrong_past) = _stretch_flexion(j_t, j_s, data), _stretch_flexion(j_t, -j_s, data)
    assert np.degrees(float(fe)) > 10.0 and float(past) == 0.0
    assert float(wrong_past) > 2 * HYPEREXTENSION_SHARE  # measured 0.28 on this walker


def test_relative_sign_rule_by_hand():
    """_relative_sign on hand-made evidence: the spread alone, the spread confirmed by the
    hinges' sway, the larger mean flexion, and a sign that hyperextends the knee ruled out
    whatever decided for it (unless both do)."""
    from kneejax.movement_calibration import _relative_sign

    def rule(pos, neg, corr=0.0, rms_deg=0.0):
        return float(_relative_sign(tuple(map(jnp.float32, pos)), tuple(map(jnp.float32, neg)), jnp.float32(corr),
                                    jnp.radians(jnp.float32(rms_deg))))

    # (mean FE rad, spread, hyperextended share) of the signs as given (pos) and flipped (neg)
    assert rule((0.2, 1.0, 0.0), (0.4, 0.01, 0.0)) == -1.0  # the spread decisive on its own
    assert rule((0.2, 1.0, 0.0), (0.4, 0.01, 0.3)) == 1.0  # ... but its sign hyperextends the knee
    assert rule((0.2, 1.0, 0.2), (0.4, 0.01, 0.3)) == -1.0  # both do: the evidence stands
    not_decisive = (0.1, 0.5, 0.0), (0.4, 0.6, 0.0)
    assert rule(*not_decisive, corr=0.8, rms_deg=3.0) == 1.0  # the spread confirmed by the sway
    assert rule(*not_decisive, corr=0.8, rms_deg=1.0) == -1.0  # sway too small: the larger mean flexion
    assert rule(*not_decisive, corr=-0.8, rms_deg=3.0) == -1.0  # sway against the spread: the same
    assert rule((0.1, 0.5, 0.0), (0.4, 0.6, 0.2), corr=0.8, rms_deg=1.0) == 1.0  # the flexion's sign hyperextends
