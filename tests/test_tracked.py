"""The ``"tracked"`` correction: its two special cases (``"standing"``, the movement-only smoother),
a drift that Case 2 cannot bridge, gradients, and long recordings in pieces (gait IE kept:
tests/test_sim_human.py)."""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import trial_mask

import kneejax
from kneejax import sim_human
from kneejax.estimator import Signals, estimate_signals
from kneejax.long import estimate_long
from kneejax.rotations import quat_from_axis_angle, quat_mul


def _session(d):
    s = kneejax.validate_session(d)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = kneejax.calibrate(s)
    return s, cal, trial_mask(d)


@pytest.fixture(scope="module")
def hinge_walk():
    """Ideal sensors on a hinge knee (IE = AA = 0): a stand, then walking to the end of the
    recording (no stand after it), calibrated from the walking itself, with the shank's world frame
    turned by a heading drift of 1.5 deg/s from the walking's start: Case 2 can only hold the
    stand's correction through the bout (18 deg off at its end)."""
    d = sim_human.simulate_human("walking", 3, sensors="ideal", tissue=False, knee3d=False, duration_s=12.0)
    n = len(d["thigh_gyr"])
    start, stop = d["trials"][0]
    d = {k: (v[:stop] if isinstance(v, np.ndarray) and v.ndim and len(v) == n else v) for k, v in d.items()}
    t = np.arange(stop) / float(d["fs"])
    delta = np.radians(1.5) * np.maximum(t - t[start], 0.0)
    turn = quat_from_axis_angle(jnp.array([0.0, 0.0, 1.0]), jnp.asarray(delta, jnp.float32))
    d["shank_quat"] = np.asarray(quat_mul(turn, jnp.asarray(d["shank_quat"], jnp.float32)), np.float64)
    return (d, *_session(d))


def _rms(d, s, cal, m, params):
    ang = np.asarray(kneejax.estimate(s, cal, params).angles)
    return np.sqrt(np.mean((ang[m] - d["truth_deg"][m]) ** 2, axis=0))


def test_follows_a_drift_that_case2_cannot_bridge(hinge_walk):
    """Case 2 holds the stand's correction; the track follows the drift, within its time constant
    (``smoother_hinge_sd / smoother_heading_rw``: 3.5 s by default, 0.35 s at ``rw = 1``) of the
    recording's end, where no later information pulls it along."""
    d, s, cal, m = hinge_walk
    standing = _rms(d, s, cal, m, kneejax.Params(correction="standing"))
    tracked = _rms(d, s, cal, m, kneejax.Params(correction="tracked"))
    fast = _rms(d, s, cal, m, kneejax.Params(correction="tracked", smoother_heading_rw=1.0))
    assert standing[1] > 8.0 and tracked[1] < 0.7 * standing[1] and fast[1] < 0.7, (standing, tracked, fast)
    r = kneejax.estimate(s, cal, kneejax.Params(correction="tracked"))
    assert float(r.longest_gap_s) < 5.0  # the walking is informed throughout


def test_a_constant_track_is_standing(hinge_walk):
    """With the movement's information made negligible (``smoother_hinge_sd`` huge) ``H`` is one
    constant rotation, and ``R H`` with ``R`` Case 2 of ``C H^-1`` is Case 2 of ``C`` (the slerp is
    invariant under a common right factor): the ``"standing"`` correction."""
    _, s, cal, _ = hinge_walk
    a = kneejax.estimate(s, cal, kneejax.Params(correction="tracked", smoother_hinge_sd=1e4))
    b = kneejax.estimate(s, cal, kneejax.Params(correction="standing"))
    np.testing.assert_allclose(np.asarray(a.angles), np.asarray(b.angles), atol=5e-3)  # float32 products
    np.testing.assert_array_equal(np.asarray(a.case1a), np.asarray(b.case1a))


def test_without_stand_updates_it_is_the_movement_only_smoother(hinge_walk):
    """No quiet stand (``still_gyr_max`` 0): ``R`` is the identity, and the smoother without strict
    updates (the same limit, Case 1b out of reach) and without tilt information (the track is a
    heading) gives the same correction."""
    _, s, cal, _ = hinge_walk
    a = kneejax.estimate(s, cal, kneejax.Params(correction="tracked", still_gyr_max=0.0))
    b = kneejax.estimate(s, cal, kneejax.Params(correction="smoother", still_gyr_max=0.0, align_min=2.0, smoother_tilt_share=0.0))
    assert float(a.update_share) == 0.0 and float(b.update_share) == 0.0
    np.testing.assert_allclose(np.asarray(a.angles), np.asarray(b.angles), atol=1e-3)
    np.testing.assert_array_equal(np.asarray(a.since_update), np.asarray(b.since_update))


def test_a_gyro_bias_does_not_block_the_stand_updates(hinge_walk):
    """The thigh gyroscope reads 5 deg/s too much about the tilt-rate condition's axis
    ``m = n x z`` (over its 3 deg/s limit): the calibration's ``w0_thigh`` measures it at the stand,
    the stationary conditions subtract it, and the stand updates and angles are those without the
    bias; read raw (``w0`` zeroed) the bias blocks every update."""
    d, s, cal, _ = hinge_walk
    z = np.asarray(cal.a0_thigh) / np.linalg.norm(cal.a0_thigh)
    m_axis = np.cross(np.asarray(cal.n_thigh), z)
    bias = np.radians(5.0) * m_axis / np.linalg.norm(m_axis)
    biased, cal_b, _ = _session({**d, "thigh_gyr": d["thigh_gyr"] + bias})
    np.testing.assert_allclose(np.asarray(cal_b.w0_thigh) - np.asarray(cal.w0_thigh), bias, atol=1e-5)
    p = kneejax.Params(correction="tracked")
    want, got = kneejax.estimate(s, cal, p), kneejax.estimate(biased, cal_b, p)
    assert float(jnp.sum(want.case1a)) > 0.5 * float(s.fs)  # the stand updates
    np.testing.assert_array_equal(np.asarray(got.case1a), np.asarray(want.case1a))
    np.testing.assert_allclose(np.asarray(got.angles), np.asarray(want.angles), atol=0.05)
    raw = eqx.tree_at(lambda c: c.w0_thigh, cal_b, jnp.zeros(3))
    assert float(jnp.max(kneejax.estimate(biased, raw, p).case1a)) == 0.0


def test_long_recording_in_pieces_equals_one_call(hinge_walk):
    _, s, cal, _ = hinge_walk
    sig = Signals.from_session(s)
    p = kneejax.Params(correction="tracked")
    one = kneejax.estimate(sig, cal, p, piece=None)
    long = estimate_long(sig, cal, p, piece=512)
    assert sig.valid.shape[0] > 3 * 512
    np.testing.assert_allclose(np.asarray(long.angles), np.asarray(one.angles), atol=2e-3)
    np.testing.assert_array_equal(np.asarray(long.since_update), np.asarray(one.since_update))
    np.testing.assert_allclose(float(long.longest_gap_s), float(one.longest_gap_s), rtol=1e-6)


def test_gradients_are_finite(hinge_walk):
    """``kneejax tune --correction tracked``: soft-path gradients of the smoother's parameters and
    of the thresholds exist and are finite."""
    d, s, cal, _ = hinge_walk
    a = int(d["trials"][0][0]) - 256  # the stand's end and the walking's start (compile time grows with the length)
    sig = Signals.from_session(s, a, a + 512)
    truth = jnp.asarray(d["truth_deg"][a : a + 512], jnp.float32)

    def loss(p):
        r = estimate_signals(sig, cal, p)
        return jnp.mean((r.angles - truth) ** 2)

    g = eqx.filter_jit(jax.grad(loss))(kneejax.Params(correction="tracked", temperature=0.1))
    names = ("smoother_heading_rw", "smoother_hinge_sd", "smoother_residual", "tilt_max", "still_gyr_max")
    vals = {k: float(getattr(g, k)) for k in names}
    assert all(np.isfinite(v) for v in vals.values()), vals
    assert any(v != 0.0 for v in vals.values()), vals
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(g))


def test_params_json_round_trip():
    p = kneejax.Params(correction="tracked", smoother_heading_rw=0.2)
    d = p.to_json_dict()
    assert "smoother_heading_rw" in d
    q = kneejax.Params.from_json_dict(d)
    assert q.correction == "tracked" and float(q.smoother_heading_rw) == pytest.approx(0.2)
    assert float(q.still_tilt_rate_limit) == pytest.approx(np.radians(3.0))
    assert float(kneejax.Params(correction="standing").still_tilt_rate_limit) == pytest.approx(np.radians(3.0))
    assert float(kneejax.Params(correction="robust").still_tilt_rate_limit) == float("inf")
    assert not q.rotating_case
