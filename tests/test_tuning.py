"""Tests of the tuning package: soft -> hard convergence, gradients against finite
differences, a few optimiser steps, the search baseline, PARAMS.json round trips, the human-like
simulator profile. Tiny sessions, module-scoped, so that each function compiles once."""

from __future__ import annotations

import dataclasses
import json
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import kneejax
import tuning
from kneejax import sim
from kneejax.corrections.smoother import MIN_TIME_CONSTANT_S
from tuning.loss import N_SETTINGS, evaluate, value_and_grad

#: a small fit (a 2-point screen, 3 steps): :func:`fitted`'s, and the cross-validation's folds
_SMALL_FIT = dict(temperatures=(0.2,), steps=3, patience=3, screen=2)
#: the labs' convention of :func:`conventions`: thigh / shank hinge axes turned about ``Y`` then ``Z``, deg
_CONVENTION = np.array([[0.0, 8.0], [0.0, -6.0]])


@pytest.fixture(scope="module")
def human():
    """One short human-like session (consumer sensors, screw-home, soft tissue, slow gait)."""
    d = sim.simulate_session("gait", n_trials=2, seed=3, profile=sim.SensorProfile.consumer(), body=sim.BodyProfile(),
                             trial_s=(8.0, 9.0), rest_s=(2.0, 2.5), cal_s=20.0, still_s=5.0)
    s = kneejax.validate_session(d, source="sim:gait:3")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = kneejax.calibrate(s)
    return d, s, cal


@pytest.fixture(scope="module")
def data(human):
    _, s, cal = human
    return tuning.prepare([s, s], [cal, cal], knees=["right", "right"])


@pytest.fixture(scope="module")
def fitted(data):
    """A 3-step fit (a 2-point screen) on :func:`data`: hinge offsets only, no superior ones."""
    return tuning.fit(data, **_SMALL_FIT, verbose=False)


def test_human_profile_is_a_valid_labelled_session(human):
    d, s, _ = human
    assert s.truth_deg is not None and len(s.trials) == 2
    fe, ie, aa = np.asarray(d["truth_deg"]).T
    flexed = fe > 20
    assert flexed.any()
    # screw-home coupling: IE follows FE (a few degrees), as drawn
    assert 1.0 < np.max(np.abs(ie[flexed])) < 10.0
    assert float(d["sim_screw_home"]) > 0
    # gait-like: the thigh mostly turns slower than the paper's 30 deg/s
    rate = np.degrees(np.linalg.norm(d["thigh_gyr"][s.trials[0, 0]:s.trials[0, 1]], axis=1))
    assert np.mean(rate < 30) > 0.6


def test_defaults_of_the_simulator_unchanged():
    a = sim.simulate_session("pure_aa", n_trials=1, seed=5, profile=sim.SensorProfile.ideal())
    b = sim.simulate_session("pure_aa", n_trials=1, seed=5, profile=sim.SensorProfile.ideal(), body=None)
    assert "sim_screw_home" not in a
    for k in ("thigh_gyr", "shank_acc", "truth_deg", "thigh_quat"):
        np.testing.assert_array_equal(a[k], b[k])


def test_soft_path_tends_to_hard_path(human):
    """On a short realistic session the soft path at a small temperature is within 0.1 deg."""
    _, s, cal = human
    hard = kneejax.estimate(s, cal, kneejax.Params())
    soft = kneejax.estimate(s, cal, kneejax.Params(temperature=1e-5))
    diff = np.max(np.abs(np.asarray(soft.angles) - np.asarray(hard.angles)))
    assert diff < 0.1, diff


def test_adjust_calibration_keeps_unit_axes(human):
    _, _, cal = human
    same = tuning.adjust_calibration(cal, jnp.zeros((2, 2)), jnp.zeros(2))
    np.testing.assert_allclose(same.n_thigh, cal.n_thigh, atol=1e-7)
    moved = tuning.adjust_calibration(cal, jnp.array([[3.0, -2.0], [1.0, 4.0]]) * np.pi / 180, jnp.array([2.0, -1.0]) * np.pi / 180)
    for n0, n1 in ((cal.n_thigh, moved.n_thigh), (cal.n_shank, moved.n_shank)):
        assert abs(float(jnp.linalg.norm(n1)) - 1) < 1e-6
        ang = np.degrees(np.arccos(np.clip(float(jnp.dot(n0, n1)), -1, 1)))
        assert 1.0 < ang < 5.0
    np.testing.assert_allclose(jnp.linalg.norm(moved.a0_thigh), jnp.linalg.norm(cal.a0_thigh), rtol=1e-6)


def test_shared_y_offsets_stay_tied(human, tmp_path):
    """``Tunable.shared_y``: the hinge offset about ``Y`` is the segments' mean, so a fit keeps the
    two rows' ``Y`` tied (equal gradients through :meth:`Tunable.adjust`, which the loss applies)
    and PARAMS.json holds one value for both; about ``Z`` each segment keeps its own."""
    from tuning.loss import shared_y

    _, _, cal = human
    h = jnp.array([[4.0, 9.0], [-2.0, 3.0]])
    t = dataclasses.replace(eqx.tree_at(lambda t: t.hinge_offsets, tuning.Tunable.paper(0.2), h), shared_y=True)
    np.testing.assert_allclose(t.hinge_offsets_deg(), [[1.0, 9.0], [1.0, 3.0]])
    w = jnp.arange(1.0, 7.0)  # any smooth function of both adjusted axes
    g = jax.grad(lambda t: (lambda a: jnp.dot(w, jnp.concatenate([a.n_thigh, a.n_shank])))(t.adjust(cal)))(t)
    g = np.asarray(g.hinge_offsets)
    assert np.max(np.abs(g[:, 0])) > 1e-4 and np.allclose(g[0, 0], g[1, 0], rtol=1e-5, atol=1e-9)
    assert not np.allclose(g[0, 1], g[1, 1], rtol=1e-3, atol=0)
    tuning.save_tuned(tmp_path / "P.json", t)
    off = json.loads((tmp_path / "P.json").read_text())["calibration"]["hinge_offsets_deg"]
    assert off["thigh"] == [1.0, 9.0] and off["shank"] == [1.0, 3.0]
    assert shared_y("auto", ["a.npz"]) and not shared_y("auto", ["a.npz", "b.npz"])
    assert shared_y("shared-y", ["a.npz", "b.npz"]) and not shared_y("each", ["a.npz"])


def test_a_point_that_breaks_a_training_session_is_never_the_best(data):
    """The fit's hard-path scorer takes its first point as the baseline; a point that makes a
    training session worse than that by more than ``WORSE_SHARE`` and ``WORSE_MIN_DEG`` is not
    admissible, and :class:`tuning.BestSoFar` does not take it, however low its value."""
    from tuning.fit import WORSE_MIN_DEG, _HardPath, made_worse

    hard = _HardPath(data)
    start = tuning.Tunable.paper()
    value, ok = hard(start)
    assert ok and hard.calls == 1 and hard.baseline.shape == (2, 3)
    bent = eqx.tree_at(lambda t: t.hinge_offsets, start, jnp.array([[0.0, 40.0], [0.0, -40.0]]))
    worse, ok = hard(bent)
    assert not ok and worse > value + WORSE_MIN_DEG
    best = tuning.BestSoFar(value, start, 0)
    assert best.offer(bent, value - 1.0, 1, admissible=False) is best
    assert best.offer(bent, value - 1.0, 1).params is bent
    before = np.array([[2.0] * 3, [2.0] * 3, [4.0] * 3])
    after = np.array([[2.4] * 3, [4.0, 3.0, 2.0], [4.9] * 3])  # +0.4 deg (20%); +1.0 (50%); +0.9 (22%)
    np.testing.assert_array_equal(made_worse(before, after), [False, True, False])


def test_hard_loss_matches_estimate(human, data):
    """The batched loss of tuning is the RMS kneejax.estimate gives on the same trial windows."""
    from kneejax.evaluation import trial_windows

    _, s, cal = human
    val, per = tuning.hard_rms(tuning.Tunable.paper(), data)
    w = trial_windows(s)
    assert len(data.groups) == 1 and data.n_windows == 4  # windows of similar length share a batch
    batch, lengths = kneejax.batch_windows(s, w, length=data.groups[0].truth.shape[1])
    res = kneejax.estimate(batch, cal)
    idx = w[:, :1] + np.minimum(np.arange(batch.valid.shape[1])[None, :], lengths[:, None] - 1)
    in_trial = np.zeros(s.n, bool)
    for a, b in s.trials:
        in_trial[a:b] = True
    mask = in_trial[idx] & np.asarray(batch.valid)
    ref = np.asarray(kneejax.metrics.rms_error(res.angles, s.truth_deg[idx], mask))
    np.testing.assert_allclose(per[0], ref, rtol=2e-3, atol=2e-3)
    assert abs(val - ref.mean()) < 5e-3


def test_gradients_finite_and_match_finite_differences(data):
    t = tuning.Tunable.paper(temperature=0.2)
    t = jax.tree.map(lambda x: x, t)
    T = jnp.float32(0.2)
    # a point off the default, with non-zero axis offsets and the rate condition on
    t = tuning.Tunable.from_values(0.03, np.radians(4.0), np.radians(15.0), 0.97, temperature=0.2, hinge_offsets=[[1.0, -1.0], [0.5, 2.0]],
                                   still_rate_max=np.radians(6.0), window_s=0.4)
    val, g = value_and_grad(t, data, T)
    leaves = jax.tree.leaves(g)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in leaves)
    # directional derivative along a random direction in (thresholds, hinge offsets), central differences
    rng = np.random.default_rng(0)
    d_u = rng.standard_normal(4).astype(np.float32)
    d_h = rng.standard_normal((2, 2)).astype(np.float32)
    d_r, d_w = (float(x) for x in rng.standard_normal(2))
    assert float(g.still_rate) != 0.0 and float(g.window) != 0.0  # the rate condition is in play
    analytic = float(np.dot(np.asarray(g.thresholds), d_u) + np.sum(np.asarray(g.hinge_offsets) * d_h)
                     + float(g.still_rate) * d_r + float(g.window) * d_w)
    h = 0.02

    def at(s):
        moved = tuning.Tunable(thresholds=t.thresholds + s * d_u, log_temperature=t.log_temperature,
                               hinge_offsets=t.hinge_offsets + s * d_h, superior_offsets=t.superior_offsets,
                               still_rate=t.still_rate + s * d_r, window=t.window + s * d_w, still_rate_on=t.still_rate_on)
        return float(evaluate(moved, data, T)[0])

    fd = (at(h) - at(-h)) / (2 * h)
    assert abs(analytic - fd) <= 0.05 * abs(fd) + 2e-3, (analytic, fd)


def test_fit_steps_and_search(data, fitted):
    res = fitted
    assert res.hard_loss <= res.initial_hard_loss + 1e-6
    # + 4 hard evaluations: the paper's point, the rate condition switched on, 2 screened points;
    # and one for each step whose offsets were scored alone
    alone = sum(h["offsets_hard"] is not None for h in res.history)
    assert 1 <= res.n_gradient_evaluations <= 3 and res.n_hard_evaluations == res.n_gradient_evaluations + 4 + alone
    assert all(np.isfinite(h["soft"]) for h in res.history)
    s = tuning.random_search(data, n=3, axes_deg=2.0, still_rate=True, verbose=False)
    assert s.n_evaluations == 3 and s.hard_loss <= s.history[0] + 1e-9
    # the best point's record names the step it came from (0: the start or the screen)
    if res.best_step:
        h = res.history[res.best_step - 1]
        assert res.hard_loss in (h["hard"], h["offsets_hard"])
    assert len(res.stages) == 1 and res.stages[0].steps == len(res.history)
    assert res.stages[0].stopped in ("steps", "converged", "patience")


def test_fit_stops_a_stage_where_the_solver_fails(data):
    """A non-finite point ends the stage after its step, as optimistix's own loop stops on
    ``RESULTS.nonfinite``; the best point stays one scored before the stage (NaN thresholds
    switch every update off: a finite, poor hard-path loss)."""
    import optimistix as optx

    bad = eqx.tree_at(lambda t: t.thresholds, tuning.Tunable.paper(), jnp.full(4, jnp.nan, jnp.float32))
    res = tuning.fit(data, bad, temperatures=(0.2,), steps=3, patience=3, verbose=False)
    assert res.stages == [tuning.Stage(0.2, 1, optx.RESULTS[optx.RESULTS.nonfinite])]
    assert len(res.history) == 1 and res.best_step == 0 and res.hard_loss <= res.initial_hard_loss


def test_params_json_round_trip(tmp_path):
    t = tuning.Tunable.from_values(0.035, np.radians(5.0), np.radians(12.0), 0.95, hinge_offsets=[[1.5, -0.5], [0.0, 2.5]], superior_offsets=[0.3, -0.2],
                                   still_rate_max=np.radians(11.0), window_s=0.3)
    path = tmp_path / "PARAMS.json"
    tuning.save_tuned(path, t, meta={"note": "test"})
    d = json.loads(path.read_text())
    assert d["params"]["temperature"] == 0.0
    p = kneejax.load_params(path)  # the estimator's reader accepts the file
    assert abs(float(p.acc_tol) - 0.035) < 1e-6 and abs(float(p.align_min) - 0.95) < 1e-6
    assert abs(float(np.degrees(p.rate_min)) - 12.0) < 1e-4 and float(p.temperature) == 0.0
    assert abs(float(np.degrees(p.still_rate_max)) - 11.0) < 1e-3 and abs(float(p.window_s) - 0.3) < 1e-5
    back = tuning.tunable_from_json(d)
    np.testing.assert_allclose(back.threshold_values(), t.threshold_values(), rtol=1e-5)
    np.testing.assert_allclose(back.hinge_offsets, t.hinge_offsets, atol=1e-6)
    np.testing.assert_allclose(back.superior_offsets, t.superior_offsets, atol=1e-6)
    assert back.rate_condition_on and abs(float(back.still_rate_value()) - float(t.still_rate_value())) < 1e-6
    assert not tuning.tunable_from_json(json.loads(json.dumps(tuning.tunable_to_json(tuning.Tunable.paper())))).rate_condition_on
    params, adjust = tuning.load_tuned(path)
    assert float(params.temperature) == 0.0 and callable(adjust)


@pytest.mark.parametrize("correction", ["paper", "tracked", "smoother"])
def test_params_trace_for_every_correction(correction):
    """The loss builds its Params inside jit: a variant's own settings must trace (shapes only, no compilation)."""
    t = tuning.Tunable.from_values(0.02, np.radians(3.0), np.radians(30.0), 0.99, correction=correction)
    shapes = jax.eval_shape(lambda t: t.params(temperature=0.0), t)
    assert shapes.acc_tol.shape == ()


@pytest.mark.parametrize("correction", ["tracked", "smoother"])
def test_fitted_settings_keep_the_smoother_s_time_constants(correction, tmp_path):
    """Any point of the fitted box (the walks at their top, ``hinge_sd`` at its bottom) runs, and
    writes, a smoother whose time constants are at least ``min_time_constant_s`` (by default
    :data:`~kneejax.corrections.smoother.MIN_TIME_CONSTANT_S`; 0: the box's corner, 0.035 s); the
    defaults stay as they are; PARAMS.json keeps what the fit ran with."""
    u = np.zeros(N_SETTINGS, np.float32)
    u[[0, 1, 3]] = 5.0, 5.0, -5.0  # heading_rw, tilt_rw up; hinge_sd down (kneejax.corrections.smoother.SETTINGS)
    start = tuning.Tunable.from_values(0.02, np.radians(3.0), np.radians(30.0), 0.99, correction=correction)
    fast = dataclasses.replace(start, smoother=jnp.asarray(u))

    def taus(t):
        return [float(x) for x in t.params(temperature=0.0).correction.time_constants()]

    np.testing.assert_allclose(taus(fast), MIN_TIME_CONSTANT_S, rtol=1e-4)
    assert min(taus(start)) > 3.0
    free = dataclasses.replace(fast, min_time_constant_s=0.0)
    assert taus(free)[0] == pytest.approx(0.035, rel=1e-3)
    path = tmp_path / "P.json"
    tuning.save_tuned(path, free, {"min_time_constant_s": 0.0})
    back = tuning.tunable_from_json(json.loads(path.read_text()))
    assert back.min_time_constant_s == 0.0 and taus(back)[0] == pytest.approx(taus(free)[0], rel=0.01)  # the box clipped at 0.999


def test_paper_point_and_rate_condition():
    # the paper's point: the rate condition off, the window the default
    p = tuning.Tunable.paper().params(temperature=0.0)
    assert np.isinf(float(p.still_rate_max)) and float(p.window_s) == float(kneejax.Params().window_s)
    on = tuning.Tunable.paper().with_still_rate(np.radians(20.0))
    assert abs(float(np.degrees(on.params().still_rate_max)) - 20.0) < 1e-3


def test_population_mixes_movements(tmp_path):
    from kneejax.cli.tune import tuning_main

    assert tuning_main(["population", "--out-dir", str(tmp_path), "--train", "1", "--holdout", "1", "0", "--trial-s", "7", "8", "--trials", "1"]) == 0
    assert sorted(p.name for p in (tmp_path / "train").iterdir()) == ["gait_5000.npz", "vertical_ie_5100.npz"]
    assert sorted(p.name for p in (tmp_path / "holdout").iterdir()) == ["gait_6000.npz"]


@pytest.mark.parametrize(
    "text, match",
    [('{"tilt_max_deg": "3"}', "tilt_max_deg must be a number"), ('{"rate_min_dps": null}', "rate_min_dps must be a number"),
     ('{"acc_tol_g": [0.02]}', "acc_tol_g must be a number"), ('{"align_min": true}', "align_min must be a number"),
     ('{"window_s": Infinity}', "window_s must be a finite number"), ('{"temperature": NaN}', "temperature must be a finite"),
     ('{"tilt_max_deg": -1}', "tilt_max_deg must be at least 0"), ('{"correction": "magic"}', "correction must be one of"),
     ('{"params": [1]}', "parameters must be a JSON object")],
)
def test_params_json_bad_values_name_file_and_key(tmp_path, text, match):
    path = tmp_path / "P.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=r"P\.json: (parameter )?" + match):
        kneejax.load_params(path)


@pytest.mark.parametrize(
    "cal, match",
    [('"oops"', "calibration must be a JSON object"), ('{"hinge_offsets_deg": [1, 2]}', "calibration.hinge_offsets_deg must be"),
     ('{"hinge_offsets_deg": {"thigh": [1]}}', r"calibration.hinge_offsets_deg.thigh must be \[Y, Z\]"),
     ('{"hinge_offsets_deg": {"shank": ["a", 1]}}', "calibration.hinge_offsets_deg.shank must be a number"),
     ('{"superior_offsets_deg": {"thigh": Infinity}}', "calibration.superior_offsets_deg.thigh must be a finite")],
)
def test_params_json_bad_calibration_block(tmp_path, cal, match):
    path = tmp_path / "P.json"
    path.write_text('{"params": {"still_rate_max_dps": Infinity}, "calibration": ' + cal + "}")
    assert float(kneejax.load_params(path).still_rate_max) == float("inf")  # Infinity is allowed there
    with pytest.raises(ValueError, match=r"P\.json: (parameter )?" + match):
        tuning.load_tuned(path)


def test_training_correction_follows_the_calibrations(human):
    """tune without --correction tunes what estimate runs without one: paper for the paper's
    calibrations, tracked for calibrations from ordinary movement; a mix of both is an error."""
    _, s, cal = human
    moved = eqx.tree_at(lambda c: c.movement, cal, jnp.asarray(1.0))
    assert tuning.training_correction([cal, cal]) == "paper" and not tuning.windows_whole("paper")
    assert tuning.training_correction([moved]) == "tracked" and tuning.windows_whole("tracked") and tuning.windows_whole("standing")
    with pytest.raises(ValueError, match=r"1 of 2 calibrated from their movement \(b.npz: .*name one with --correction"):
        tuning.training_correction([cal, moved], names=["a.npz", "b.npz"])
    # the stand-anchored corrections are tuned on whole recordings, scored over the trials alone
    whole = tuning.prepare([s], [cal], knees=["right"], whole=True)
    (g,) = whole.groups
    assert g.mask.shape[0] == 1 and g.mask.shape[1] >= s.n
    assert float(jnp.sum(g.mask)) == float(np.sum(kneejax.evaluation.trial_mask(s)))


# --------------------------------------------------------------------------- which knee
def _npz(path, **keys):
    np.savez(path, fs=np.float64(100.0), **{k: np.asarray(v) for k, v in keys.items()})
    return str(path)


def test_training_correction_judges_the_paper_s_updates(human, monkeypatch, capsys):
    """With the paper's calibrations, tune tunes what estimate's default runs on them: ``paper``
    where the updates agree on every training session, ``standing`` where they disagree on any;
    a calibration from movement is not judged. The simulated gait's updates agree (its coupled IE
    is small); the command line says which sessions turned it."""
    from kneejax.cli import tune as tune_cli
    from kneejax.hinge_agreement import MIN_PAIRS, UpdateAgreement

    _, s, cal = human
    moved = eqx.tree_at(lambda c: c.movement, cal, jnp.asarray(1.0))
    agree, disagree = UpdateAgreement(0.3, 10), UpdateAgreement(4.0, 10)
    assert tuning.training_correction([cal, cal], [agree, agree]) == "paper"
    assert tuning.training_correction([cal, cal], [agree, disagree]) == "standing"
    assert tuning.training_correction([cal], [UpdateAgreement(4.0, MIN_PAIRS - 1)]) == "paper"  # too few pairs
    assert tuning.training_correction([moved], [disagree]) == "tracked"
    (got,) = tuning.update_agreements([s], [cal])
    assert got.pairs >= MIN_PAIRS and got.agrees
    assert tune_cli.auto_correction([s], [cal]) == "paper" and "disagree" not in capsys.readouterr().out
    monkeypatch.setattr(tune_cli, "update_agreements", lambda sessions, cals: [agree, disagree][:len(sessions)])
    assert tune_cli.auto_correction([s, s], [cal, cal]) == "standing"
    assert "correction standing: the paper's updates disagree as no hinge's do on 1 of 2 training sessions (sim:gait:3 4.0 deg" \
        in capsys.readouterr().out
    calls = []
    monkeypatch.setattr(tune_cli, "update_agreements", lambda *a: calls.append(a) or [])
    assert tune_cli.auto_correction([s], [moved]) == "tracked" and not calls


def test_knee_from_the_file_and_its_truth_convention(tmp_path):
    """``knee``: a recording's own side, its truth signed for it (a lab's); ``sim_side``: the
    simulator's, its truth in kneejax's computed convention; ``truth_convention`` overrides."""
    from tuning.knees import knee_in_file

    k = knee_in_file(_npz(tmp_path / "lab.npz", knee="left"))
    assert (k.side, k.truth, k.offset_sign) == ("left", "knee", -1.0)
    np.testing.assert_array_equal(k.truth_signs(), [1.0, -1.0, -1.0])
    k = knee_in_file(_npz(tmp_path / "sim.npz", sim_side="left"))
    assert (k.side, k.truth) == ("left", "computed")
    np.testing.assert_array_equal(k.truth_signs(), [1.0, 1.0, 1.0])
    assert knee_in_file(_npz(tmp_path / "own.npz", knee="left", truth_convention="computed")).truth == "computed"
    np.testing.assert_array_equal(tuning.Knee("right").truth_signs(), [1.0, 1.0, 1.0])  # the same on a right knee
    assert knee_in_file(_npz(tmp_path / "none.npz")) is None
    assert knee_in_file("sim:gait:3") is None
    for keys, match in (({"knee": "L"}, "field 'knee': must be 'right' or 'left', got 'L'"),
                        ({"knee": "left", "sim_side": "right"}, "knee keys disagree"),
                        ({"knee": "left", "truth_convention": "clinical"}, "field 'truth_convention': must be 'knee' or 'computed'")):
        with pytest.raises(ValueError, match=match):
            knee_in_file(_npz(tmp_path / "bad.npz", **keys))


def test_a_session_without_a_side_is_an_error(human, tmp_path):
    _, s, cal = human
    with pytest.raises(ValueError, match=r"sim:gait:3: which knee\? .*--knee sim:gait:3=left"):
        tuning.prepare([s], [cal])
    assert tuning.session_knee(s, "left") == tuning.Knee("left", "knee", "given")
    own = _npz(tmp_path / "own.npz", knee="left")
    assert tuning.session_knee(own, "left").side == "left"
    with pytest.raises(ValueError, match=r"own\.npz: its 'knee' key says 'left', but the knee given for it is 'right'"):
        tuning.session_knee(own, "right")


def test_offsets_mirror_exactly_between_knees(human, data):
    """The same recording declared a left knee (its truth in the computed convention) scores the
    mirrored offsets as the right knee scores the offsets: ``L_left(h) = L_right(-h)``, and the
    gradients in the hinge offsets are mirrored (so a fit from zero moves them as far on either side)."""
    _, s, cal = human
    left = tuning.prepare([s, s], [cal, cal], knees=[tuning.Knee("left", "computed")] * 2)
    h = np.array([[1.5, -2.0], [0.7, 2.5]], np.float32)
    at = lambda hh: eqx.tree_at(lambda t: t.hinge_offsets, tuning.Tunable.paper(0.2), jnp.asarray(hh))  # noqa: E731
    np.testing.assert_allclose(tuning.hard_rms(at(h), left)[1], tuning.hard_rms(at(-h), data)[1], atol=1e-5)
    _, g_left = value_and_grad(at(np.zeros((2, 2))), left, jnp.float32(0.2))
    _, g_right = value_and_grad(at(np.zeros((2, 2))), data, jnp.float32(0.2))
    assert np.max(np.abs(np.asarray(g_right.hinge_offsets))) > 1e-3  # the offsets are in play
    np.testing.assert_allclose(np.asarray(g_left.hinge_offsets), -np.asarray(g_right.hinge_offsets), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(np.asarray(g_left.thresholds), np.asarray(g_right.thresholds), rtol=1e-4, atol=1e-6)


def test_a_left_knees_hinge_offsets_move_without_superior(human, data, fitted):
    """Trained on a left knee, hinge offsets only (no ``--superior``), a 3-step fit moves the hinge
    offsets, to the mirror image of the right knee's fit on the same recording.

    Two causes kept them at exactly zero: the offsets were accepted only with the thresholds of the
    same step, and in these first steps every step's thresholds are worse on the hard path than the
    screened start (its offsets zero); and a lab's left-knee truth (IE internal, AA abduction
    positive: the computed angles' IE and AA negated, as ``kneejax estimate --knee left`` writes) was
    compared with the computed angles, IE and AA with the wrong sign."""
    _, s, cal = human
    lab = dataclasses.replace(s, truth_deg=np.asarray(s.truth_deg) * np.array([1.0, -1.0, -1.0]))
    left = tuning.prepare([lab, lab], [cal, cal], knees=["left", "left"])
    np.testing.assert_allclose(tuning.hard_rms(tuning.Tunable.paper(), left)[1], tuning.hard_rms(tuning.Tunable.paper(), data)[1], atol=1e-5)
    res = tuning.fit(left, temperatures=(0.2,), steps=3, patience=3, screen=2, verbose=False)
    moved = np.asarray(res.tunable.hinge_offsets)
    assert np.max(np.abs(moved)) > 1e-3 and res.hard_loss < min(h["hard"] for h in res.history) - 1e-4
    np.testing.assert_allclose(moved, -np.asarray(fitted.tunable.hinge_offsets), atol=1e-5)
    assert abs(res.hard_loss - fitted.hard_loss) < 1e-5


def test_tune_refuses_a_session_without_a_side(human, tmp_path, capsys):
    """``kneejax tune`` on a file that names no knee: exit status 2, the file and the fix named,
    no PARAMS.json; a --knee that contradicts the file's key, or names no session, or a negative
    --min-time-constant, likewise."""
    from kneejax.cli import main

    d, _, _ = human
    bare = tmp_path / "walk.npz"
    sim.save_session(bare, {k: v for k, v in d.items() if k not in ("sim_side", "knee")})
    keyed = tmp_path / "keyed.npz"
    sim.save_session(keyed, {**d, "knee": "left"})
    out = tmp_path / "PARAMS.json"
    for argv, words in (([str(bare)], [f"{bare}: which knee?", f"--knee {bare}=left", "--knee right"]),
                        ([str(keyed), "--knee", f"{keyed}=right"], ["its 'knee' key says 'left'", "'right'"]),
                        ([str(bare), "--knee", "up"], ["--knee up: expected right, left, or FILE=right"]),
                        ([str(bare), "--knee", f"{tmp_path / 'other.npz'}=left"], ["other.npz=...: not a training or held-out session"]),
                        ([str(keyed), "--min-time-constant", "-1"], ["--min-time-constant must be a finite number of seconds"])):
        assert main(["tune", *argv, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert all(w in err for w in words) and "Traceback" not in err, err
        assert not out.exists()


def test_knee_option_per_file_folder_or_all(tmp_path):
    from kneejax.cli.common import CliError
    from kneejax.cli.tune import parse_knees, session_knees

    (tmp_path / "left").mkdir()
    a, b = _npz(tmp_path / "left" / "a.npz"), _npz(tmp_path / "b.npz")
    sim_left = _npz(tmp_path / "s.npz", sim_side="left")
    sides = lambda values, files=(a, b, sim_left): [k.side for k in session_knees(list(files), values)]  # noqa: E731
    assert sides(["right"]) == ["right", "right", "left"]  # the default is for the files that name none
    assert sides(["right", f"{tmp_path / 'left'}=left"]) == ["left", "right", "left"]
    assert sides([f"{b}=left", f"{a}=right", f"{tmp_path / 'left'}=left"]) == ["right", "left", "left"]  # a file's own entry first
    with pytest.raises(ValueError, match="b.npz: which knee"):
        session_knees([a, b], [f"{a}=left"])
    with pytest.raises(CliError, match="given as both right and left"):
        parse_knees(["right", "left"])
    with pytest.raises(CliError, match="expected right, left"):
        parse_knees(["=left"])


@pytest.fixture(scope="module")
def conventions(human):
    """The human session labelled by three labs: ``a``'s landmark axes are kneejax's turned by
    :data:`_CONVENTION` (hinge offsets, deg), ``same``'s likewise, ``opposite``'s by its negative;
    each truth is kneejax's angles with those offsets applied (a convention the offsets can learn)."""
    _, s, cal = human

    def lab(h, name):
        t = eqx.tree_at(lambda t: t.hinge_offsets, tuning.Tunable.paper(), jnp.asarray(h, jnp.float32))
        return dataclasses.replace(s, truth_deg=np.asarray(kneejax.estimate(s, t.adjust(cal)).angles), source=name)

    return {name: lab(sign * _CONVENTION, name) for name, sign in (("a", 1.0), ("same", 1.0), ("opposite", -1.0))}, cal


@pytest.fixture(scope="module")
def convention_pairs(conventions):
    """``a`` with ``same`` and ``a`` with ``opposite``: each pair's training set and its
    cross-validation (:data:`_SMALL_FIT` folds)."""
    labs, cal = conventions
    sets = {b: tuning.prepare([labs["a"], labs[b]], [cal, cal], knees=["right", "right"]) for b in ("same", "opposite")}
    return {b: (d, tuning.cross_validate(d, tuning.Tunable.paper(), **_SMALL_FIT)) for b, d in sets.items()}


def test_sets_of_one_shape_share_their_programs_whatever_their_names(data):
    """The compiled loss does not see the sessions' names (:meth:`tuning.TrainingSet.unnamed`): a
    set of the same shapes under other names runs the programs compiled for the first."""
    from tuning.loss import _evaluate

    paper = tuning.Tunable.paper()
    value = tuning.hard_rms(paper, data)[0]
    programs = _evaluate._cached._cache_size()
    renamed = dataclasses.replace(data, names=("lab_a.npz", "lab_b.npz"))
    assert tuning.hard_rms(paper, renamed)[0] == value and renamed.names == ("lab_a.npz", "lab_b.npz")
    assert _evaluate._cached._cache_size() == programs


def test_a_held_out_session_has_no_say_in_the_fit(convention_pairs):
    """:meth:`tuning.TrainingSet.without` holds a session out: the loss is the others' mean, a point
    that breaks only the held-out session stays admissible, and the fold's fit is the same whatever
    the held-out session's truth (the fold that holds ``b`` out fits ``a`` alone, with ``b``'s
    convention the same as ``a``'s or the opposite)."""
    from tuning.fit import _HardPath

    paper = tuning.Tunable.paper()
    opposite = convention_pairs["opposite"][0]
    held = opposite.without(1)
    np.testing.assert_array_equal(np.asarray(held.weights), [1.0, 0.0])
    value, per = tuning.hard_rms(paper, held)
    assert abs(value - per[0].mean()) < 1e-5 and abs(per[1].mean() - per[0].mean()) > 0.05  # the two truths differ
    # a's own convention: a better, b (the opposite lab's) worse than the fit admits, unless held out
    own = eqx.tree_at(lambda t: t.hinge_offsets, paper, jnp.asarray(_CONVENTION, jnp.float32))
    for d, admissible in ((opposite, False), (held, True)):
        hard = _HardPath(d)
        hard(paper)
        assert hard(own)[1] is admissible
    same, other = (convention_pairs[b][1].tunables[1] for b in ("same", "opposite"))
    for k in ("hinge_offsets", "thresholds", "still_rate"):
        np.testing.assert_array_equal(np.asarray(getattr(same, k)), np.asarray(getattr(other, k)))


def test_cross_validation_tells_a_shared_convention_from_none(conventions, convention_pairs):
    """The recording labelled twice in one lab's convention: each fold's fit carries to the other
    (every held-out recording better, :attr:`~tuning.cross_validation.CrossValidation.learns`);
    labelled by two labs of opposite conventions, each fold's fit makes the other worse. The
    figures are the held-out sessions' hard-path RMS with the defaults and with the fold's fit."""
    labs, cal = conventions
    paper = tuning.Tunable.paper()
    for b, learns in (("same", True), ("opposite", False)):
        data, cv = convention_pairs[b]
        np.testing.assert_allclose(cv.defaults, tuning.hard_rms(paper, data)[1], rtol=1e-6)
        for k, t in enumerate(cv.tunables):
            np.testing.assert_allclose(cv.held_out[k], tuning.hard_rms(t, data)[1][k], rtol=1e-6)
        assert cv.learns is learns and cv.n_better == (2 if learns else 0), (b, cv.change)
        assert abs(cv.gain - np.mean(cv.change)) < 1e-12 and cv.names == ("a", b)
    with pytest.raises(ValueError, match="at least 2 training recordings"):
        tuning.cross_validate(tuning.prepare([labs["a"]], [cal], knees=["right"]), paper)


def test_tune_cross_validate_guard_writes_the_defaults_where_nothing_carries(human, conventions, tmp_path, capsys):
    """``kneejax tune A B --cross-validate guard`` on two labs of opposite conventions: the held-out
    figures printed, PARAMS.json the defaults (zero offsets, the paper's thresholds) with the folds
    in its ``meta``; on one recording, a clear error and no PARAMS.json."""
    from kneejax.cli import main

    labs, _ = conventions
    files = [str(tmp_path / f"{name}.npz") for name in ("a", "opposite")]
    for path, name in zip(files, ("a", "opposite")):
        sim.save_session(path, {**human[0], "truth_deg": labs[name].truth_deg, "knee": "right"})
    out = tmp_path / "PARAMS.json"
    assert main(["tune", files[0], "--cross-validate", "guard", "--out", str(out)]) == 2
    assert "--cross-validate: at least 2 training recordings" in capsys.readouterr().err and not out.exists()
    assert main(["tune", *files, "--cross-validate", "guard", "--out", str(out), "--steps", "3", "--patience", "3", "--screen", "2",
                 "--temperatures", "0.2"]) == 0
    text = capsys.readouterr().out
    assert "held out a.npz" in text and "held out opposite.npz" in text and "nothing these recordings share to learn" in text
    p = json.loads(out.read_text())
    cv = p["meta"]["cross_validation"]
    assert cv["mode"] == "guard" and cv["written"] == "defaults" and not cv["learns"] and cv["n_better"] == 0 and cv["gain"] > 0
    assert set(cv["recordings"]) == set(files)
    assert all(r["change"] > 0 and len(r["defaults"]) == len(r["held_out"]) == 3 for r in cv["recordings"].values())
    assert np.all(np.asarray(p["calibration"]["hinge_offsets_deg"]["thigh"]) == 0)
    params = kneejax.load_params(out)
    assert float(params.acc_tol) == pytest.approx(float(kneejax.Params().acc_tol), rel=1e-5)
