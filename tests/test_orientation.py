"""Tests of kneejax.orientation (the VQF port): synthetic signals with exact truth, bad input, BROAD."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import compilations
from jaxtyping import TypeCheckError

from kneejax.orientation import OrientationParams, estimate_orientation, orientation_errors, validate_imu
from kneejax.rotations import quat_conj, quat_from_rotvec, quat_mul, quat_rotate, quat_to_matrix

FS = 100.0
N = 3000  # 30 s: every synthetic signal has this shape, so each mode compiles once
G_UP = np.array([0.0, 0.0, 9.81])
DIP = math.radians(60.0)
M_W = 48.0 * np.array([0.0, math.cos(DIP), -math.sin(DIP)])  # east-north-up: world y = magnetic north
BROAD = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "broad"


# --------------------------------------------------------------------------- synthetic signals
def _np(x):
    return np.asarray(x, dtype=float)


def signals_from_truth(q, w_body, noise=0.0, bias=(0.0, 0.0, 0.0), seed=0):
    """gyr/acc/mag of a sensor with orientation q (N,4, sensor -> world) and body rate w_body (N,3)."""
    rng = np.random.default_rng(seed)
    R = _np(quat_to_matrix(jnp.asarray(q)))
    acc = np.einsum("nji,j->ni", R, G_UP)
    mag = np.einsum("nji,j->ni", R, M_W)
    gyr = w_body + np.asarray(bias) + noise * rng.normal(size=w_body.shape)
    acc = acc + 10 * noise * rng.normal(size=acc.shape)
    mag = mag + 50 * noise * rng.normal(size=mag.shape)
    return gyr.astype(np.float32), acc.astype(np.float32), mag.astype(np.float32)


def static_truth(rotvec):
    q = np.broadcast_to(_np(quat_from_rotvec(jnp.asarray(rotvec, jnp.float32))), (N, 4))
    return q, np.zeros((N, 3))


def constant_rate_truth(axis, rate, rotvec0):
    """q(t) = q0 ⊗ exp(t w): a constant body rate w = rate * axis."""
    w = rate * np.asarray(axis, float) / np.linalg.norm(axis)
    t = np.arange(N) / FS
    q0 = _np(quat_from_rotvec(jnp.asarray(rotvec0, jnp.float32)))
    # the filter integrates the rate of sample k over [t_k - Ts, t_k]: truth at sample k is q0 ⊗ exp((k+1) Ts w)
    dq = _np(quat_from_rotvec(jnp.asarray((t + 1 / FS)[:, None] * w[None, :], jnp.float32)))
    q = _np(quat_mul(jnp.asarray(q0), jnp.asarray(dq)))
    return q, np.broadcast_to(w, (N, 3)).copy()


def heading_change(q, i, j):
    """Heading (rad) of q[j] ⊗ q[i]* about world z."""
    d = _np(quat_mul(jnp.asarray(q[j]), quat_conj(jnp.asarray(q[i]))))
    return abs((2 * math.atan2(d[3], d[0]) + math.pi) % (2 * math.pi) - math.pi)


# --------------------------------------------------------------------------- compiled once per module
# (float params are traced: other values share the compilation; only the static flags recompile)
@pytest.fixture(scope="module")
def run6():
    return lambda gyr, acc, params=None: estimate_orientation(gyr, acc, fs=FS, params=params, full_output=True)


@pytest.fixture(scope="module")
def run9():
    return lambda gyr, acc, mag, params=None: estimate_orientation(gyr, acc, mag, fs=FS, params=params,
                                                                   full_output=True)


@pytest.fixture(scope="module")
def three_imus():
    cases = [
        (static_truth([0.4, -0.3, 0.2]), 0.002, (0.004, -0.006, 0.005)),
        (constant_rate_truth([0.3, -0.5, 0.8], 1.0, [0.2, 0.1, 0.0]), 0.0, (0.0, 0.0, 0.0)),
        (constant_rate_truth([1.0, 0.0, 0.0], 0.5, [0.0, 0.0, 1.0]), 0.001, (0.0, 0.0, 0.0)),
    ]
    out = []
    for k, ((q, w), noise, bias) in enumerate(cases):
        out.append((q,) + signals_from_truth(q, w, noise=noise, bias=bias, seed=k))
    return out


# --------------------------------------------------------------------------- behaviour
def test_static_sensor_inclination(run6):
    for rotvec in ([0.4, -0.3, 0.2], [math.pi, 0.0, 0.0], [0.0, 0.0, 0.0]):  # tilted, upside down, level
        q_true, w = static_truth(rotvec)
        gyr, acc, _ = signals_from_truth(q_true, w)  # exactly zero rates, exact gravity
        r = run6(gyr, acc)
        q = _np(r.quat)
        assert np.isfinite(q).all()
        np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-5)
        _, incl, _ = orientation_errors(q, q_true)
        assert np.degrees(incl).max() < 0.1, rotvec
        # the estimate maps the measured specific force onto world +z
        up = _np(quat_rotate(r.quat, acc))
        np.testing.assert_allclose(up / np.linalg.norm(up, axis=-1, keepdims=True), np.tile([0, 0, 1.0], (N, 1)),
                                   atol=2e-3)


def test_constant_rate_rotation_is_tracked(run6, run9):
    q_true, w = constant_rate_truth([0.3, -0.5, 0.8], 1.0, [0.2, 0.1, 0.0])
    gyr, acc, mag = signals_from_truth(q_true, w)
    q6 = _np(run6(gyr, acc).quat)
    head, incl, _ = orientation_errors(q6, q_true)
    assert np.degrees(incl).max() < 0.5
    assert np.degrees(head).max() < 0.5
    # 9D: world y toward magnetic north (ENU, the truth's frame), so no heading offset (after tau_mag)
    q9 = _np(run9(gyr, acc, mag).quat)
    head, incl, _ = orientation_errors(q9, q_true, remove_heading_offset=False)
    assert np.degrees(incl).max() < 0.5
    assert np.degrees(head[int(5 * FS):]).max() < 1.0
    # the world-frame field points north (+y) and down
    m_w = _np(quat_rotate(jnp.asarray(q9[-1]), mag[-1]))
    assert abs(m_w[0]) < 0.02 * np.linalg.norm(m_w) and m_w[1] > 0 and m_w[2] < 0


def test_6d_heading_fixed_at_rest_with_biased_gyro(run6):
    bias = np.radians([0.3, -0.4, 0.5])  # 0.5 deg/s about z: 10 deg of heading drift in 20 s
    q_true, w = static_truth([0.3, 0.2, 1.0])
    gyr, acc, _ = signals_from_truth(q_true, w, noise=0.002, bias=bias, seed=3)
    r = run6(gyr, acc)
    assert bool(r.rest[-1])
    np.testing.assert_allclose(_np(r.bias[-1]), bias, atol=math.radians(0.03))
    assert float(r.bias_sigma[-1]) < math.radians(0.1)
    q = _np(r.quat)
    assert math.degrees(heading_change(q, int(10 * FS), N - 1)) < 0.3
    # without bias estimation (bias clipped to zero) the same data drifts
    q_nb = _np(run6(gyr, acc, OrientationParams(bias_clip=0.0)).quat)
    assert math.degrees(heading_change(q_nb, int(10 * FS), N - 1)) > 5.0


def test_magnetic_disturbance_is_rejected(run9):
    """A 20 s disturbance of the field (norm and dip change) must not pull the 9D heading."""
    q_true, w = constant_rate_truth([0.0, 0.0, 1.0], 0.6, [0.3, -0.2, 0.0])
    gyr, acc, mag = signals_from_truth(q_true, w)
    t = np.arange(N) / FS
    dist = (t >= 12) & (t < 24)
    R = _np(quat_to_matrix(jnp.asarray(q_true)))
    mag = mag + (dist[:, None] * np.einsum("nji,j->ni", R, [30.0, 30.0, 10.0])).astype(np.float32)
    r = run9(gyr, acc, mag)
    flags = np.asarray(r.mag_dist)
    assert flags[dist].mean() > 0.9 and not flags[(t > 8) & (t < 12)].any()
    head, _, _ = orientation_errors(_np(r.quat), q_true, remove_heading_offset=False)
    assert np.degrees(head[dist]).max() < 1.0
    # without rejection (a detected disturbance keeps the full gain) the disturbance turns the heading
    p = OrientationParams(mag_max_rejection_time=-1.0, mag_rejection_factor=1.0)
    head_nr, _, _ = orientation_errors(_np(run9(gyr, acc, mag, p).quat), q_true, remove_heading_offset=False)
    assert np.degrees(head_nr[dist]).max() > 5.0


def test_vmap_over_imus_equals_single(run9, three_imus):
    gyr = np.stack([c[1] for c in three_imus])
    acc = np.stack([c[2] for c in three_imus])
    mag = np.stack([c[3] for c in three_imus])
    batched = estimate_orientation(gyr, acc, mag, fs=FS, full_output=True)  # one compiled call
    assert batched.quat.shape == (3, N, 4)
    for k in range(3):
        single = run9(gyr[k], acc[k], mag[k])
        np.testing.assert_allclose(_np(batched.quat[k]), _np(single.quat), atol=2e-5)
        np.testing.assert_allclose(_np(batched.bias[k]), _np(single.bias), atol=1e-7)
    # and usable inside a user's jit + vmap (validation skips traced values)
    f = jax.jit(jax.vmap(lambda g, a, m: estimate_orientation(g, a, m, fs=FS)))
    np.testing.assert_allclose(_np(f(gyr, acc, mag)), _np(batched.quat), atol=2e-5)


def _angle_deg(a, b):
    """Rotation angle (deg) between unit quaternions a and b (either sign), per sample, in float64."""
    a = np.asarray(a, float) / np.linalg.norm(a, axis=-1, keepdims=True)
    b = np.asarray(b, float) / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(a * b, -1)), 0, 1)))


def test_matches_vqf_reference(run9, three_imus):
    """The 9D output is VQF's, in VQF's own east-north-up world frame: compared as it is."""
    vqf = pytest.importorskip("vqf", reason="optional benchmark dependency vqf not installed")
    for _, gyr, acc, mag in three_imus:
        ref = vqf.VQF(1 / FS).updateBatch(*(np.ascontiguousarray(x, float) for x in (gyr, acc, mag)))
        r = run9(gyr, acc, mag)
        for a, b in ((r.quat6d, ref["quat6D"]), (r.quat, ref["quat9D"])):
            assert _angle_deg(a, b).max() < 0.1
        d = np.abs(np.asarray(r.delta, float) - ref["delta"])
        assert np.minimum(d, 2 * np.pi - d).max() < 1e-3  # the heading offset itself, rad
        # rest onsets may differ by a sample in float32 (thresholds); the bias settles to the same value
        np.testing.assert_allclose(_np(r.bias[-1]), ref["bias"][-1], atol=1e-5)
        assert (np.asarray(r.rest) == ref["restDetected"]).mean() > 0.99


# --------------------------------------------------------------------------- bad input
GOOD = signals_from_truth(*static_truth([0.1, 0.2, 0.0]), noise=0.001)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(fs=None), "missing sample rate"),
        (dict(fs=0.0), "invalid sample rate"),
        (dict(fs=float("nan")), "invalid sample rate"),
        (dict(acc=GOOD[1][:-5]), "mismatched lengths"),
        (dict(mag=GOOD[2][:-1]), "mismatched lengths"),
        (dict(gyr=np.where(np.arange(N)[:, None] == 7, np.nan, GOOD[0])), "gyr contains NaN"),
        (dict(acc=np.where(np.arange(N)[:, None] == 7, np.inf, GOOD[1])), "acc contains inf"),
        (dict(gyr=np.degrees(GOOD[0]) + 100.0), "deg/s"),
        (dict(acc=GOOD[1] / 9.81), "looks like units of g"),
        (dict(acc=GOOD[1] * 100.0), "not plausible for m/s"),
        (dict(gyr=GOOD[0][:, :2]), r"shape \(\.\.\., N, 3\)"),
    ],
)
def test_bad_input_names_the_problem(kwargs, match):
    args = dict(gyr=GOOD[0], acc=GOOD[1], mag=GOOD[2], fs=FS)
    args.update(kwargs)
    # shapes that break the annotated contract ("... N 3" for all three) meet jaxtyping's check first
    # where the runtime checks are on (the test run); without them validate_imu names the problem
    allowed = (ValueError, TypeCheckError) if "mismatched" in match or "shape" in match else ValueError
    with pytest.raises(allowed) as e:
        estimate_orientation(args.pop("gyr"), args.pop("acc"), args.pop("mag"), **args)
    if not isinstance(e.value, TypeCheckError):
        assert re.search(match, str(e.value)), str(e.value)
    with pytest.raises(ValueError, match=match):
        validate_imu(kwargs.get("gyr", GOOD[0]), kwargs.get("acc", GOOD[1]), kwargs.get("mag", GOOD[2]),
                     kwargs.get("fs", FS), name="thigh")


def test_fs_is_keyword_only():
    with pytest.raises(TypeError):
        estimate_orientation(GOOD[0], GOOD[1], GOOD[2], FS)  # noqa


# --------------------------------------------------------------------------- real data
def test_broad_trial():
    path = BROAD / "01_undisturbed_slow_rotation_A.mat"
    if not path.exists():
        pytest.skip(f"BROAD data not found at {path} (../shared/data is optional)")
    sio = pytest.importorskip("scipy.io")
    d = sio.loadmat(path)
    gyr, acc, mag = (np.asarray(d[k], np.float32) for k in ("imu_gyr", "imu_acc", "imu_mag"))
    fs = float(np.squeeze(d["sampling_rate"]))
    mov = np.squeeze(d["movement"]).astype(bool)
    q9 = _np(estimate_orientation(gyr, acc, mag, fs=fs))
    head, incl, _ = orientation_errors(q9, d["opt_quat"], mov)
    rms = lambda x: math.degrees(math.sqrt(np.nanmean(x[mov] ** 2)))  # noqa: E731
    assert rms(incl) < 1.0  # vqf: 0.60 deg
    assert rms(head) < 1.5  # vqf: 1.00 deg
    # BROAD's optical world is east-north-up like the 9D output's: no heading offset to remove
    head_abs, _, _ = orientation_errors(q9, d["opt_quat"], mov, remove_heading_offset=False)
    assert rms(head_abs) < 2.5  # vqf: 1.89 deg


# --------------------------------------------------------------------------- world frame, both IMUs
def test_nwu_world_is_enu_turned_by_minus_90_deg(three_imus):
    """``OrientationParams(world="nwu")``: world x toward magnetic north, ``q_nwu = Rz(-90) ⊗ q_enu``."""
    q_true, gyr, acc, mag = three_imus[1]
    q_enu = _np(estimate_orientation(gyr, acc, mag, fs=FS))
    q_nwu = _np(estimate_orientation(gyr, acc, mag, fs=FS, params=OrientationParams(world="nwu")))
    rz = np.array([math.cos(-math.pi / 4), 0.0, 0.0, math.sin(-math.pi / 4)])
    assert _angle_deg(q_nwu, _np(quat_mul(jnp.asarray(rz, jnp.float32), jnp.asarray(q_enu, jnp.float32)))).max() < 0.05
    m_w = _np(quat_rotate(jnp.asarray(q_nwu[-1], jnp.float32), mag[-1]))
    assert abs(m_w[1]) < 0.02 * np.linalg.norm(m_w) and m_w[0] > 0 and m_w[2] < 0
    with pytest.raises(ValueError, match="world must be one of"):
        OrientationParams(world="ned")


def _pair_recording(three_imus, mags=(True, True)):
    (_, g0, a0, m0), (_, g1, a1, m1) = three_imus[2], three_imus[1]  # the thigh starts 1 rad off north
    d = {"fs": np.float64(FS), "thigh_gyr": g0, "shank_gyr": g1, "thigh_acc": a0, "shank_acc": a1}
    if mags[0]:
        d["thigh_mag"] = m0
    if mags[1]:
        d["shank_mag"] = m1
    return d


def test_pair_is_9d_whenever_both_magnetometers_are_present(three_imus):
    from kneejax.orientation import estimate_pair
    from kneejax.readers import with_estimated_orientation

    d = _pair_recording(three_imus)
    q_t, q_s = estimate_pair(d)
    assert q_t.shape == (N, 4) and q_t.dtype == np.float64
    nine = [_np(estimate_orientation(d[f"{k}_gyr"], d[f"{k}_acc"], d[f"{k}_mag"], fs=FS)) for k in ("thigh", "shank")]
    six = [_np(estimate_orientation(d[f"{k}_gyr"], d[f"{k}_acc"], fs=FS)) for k in ("thigh", "shank")]
    assert _angle_deg(q_t, nine[0]).max() < 1e-3 and _angle_deg(q_s, nine[1]).max() < 1e-3
    assert _angle_deg(q_t, six[0])[-1] > 1.0  # the 6D heading differs: the magnetometers were used
    # the readers' path (recordings without quaternions, --orientation recompute) is the same function
    r = with_estimated_orientation(d)
    np.testing.assert_array_equal(r["thigh_quat"], q_t)
    np.testing.assert_array_equal(r["shank_quat"], q_s)
    # one magnetometer missing: 6D for both (a 9D and a 6D frame would not share the vertical heading)
    q_t6, q_s6 = estimate_pair(_pair_recording(three_imus, mags=(True, False)))
    assert _angle_deg(q_t6, six[0]).max() < 1e-3 and _angle_deg(q_s6, six[1]).max() < 1e-3
    # padded to its bucket's length (the filter is causal): a recording of another length in the
    # bucket gets the same orientations for its samples, from the compiled filter already there
    short = {k: v[:N - 37] if np.ndim(v) else v for k, v in d.items()}
    with compilations() as seen:
        q_short, _ = estimate_pair(short)
    assert "/jax/core/compile/backend_compile_duration" not in seen, seen
    np.testing.assert_array_equal(q_short, q_t[:N - 37])


def test_orientation_runs_once_per_session(three_imus, monkeypatch):
    """calibrate(session) and estimate(session, calibration) share one run of the filter."""
    import kneejax
    from kneejax import api

    calls, seen = [], []
    z3 = jnp.zeros(3)
    dummy = kneejax.Calibration(a0_thigh=z3, a0_shank=z3, n_thigh=z3, n_shank=z3)

    def fake_estimate(signals, calibration, params, most=None):  # the estimator itself is not what is counted here
        seen.append((signals, calibration))
        z = jnp.zeros(signals.valid.shape)
        return kneejax.Result(fe=z, ie=z, aa=z, case1a=z, case1b=z, correction_wxyz=(z, z, z, z), since_update=z,
                              update_share=z[0], longest_gap_s=z[0], calibration_residual=z[0], result=kneejax.RESULTS.successful)

    monkeypatch.setattr(api, "estimate_pair", lambda rec: calls.append(rec) or (np.tile([1.0, 0, 0, 0], (rec.n, 1)),) * 2)
    monkeypatch.setattr(api, "calibrate_windows", lambda *a, **k: dummy)
    monkeypatch.setattr(api, "estimate_bucketed", fake_estimate)
    d = _pair_recording(three_imus)
    s = kneejax.Session(fs=FS, thigh_quat=None, shank_quat=None, still=np.array([0, 100]), hinge_cal=np.array([100, 400]),
                        **{k: v for k, v in d.items() if k != "fs"})
    kneejax.estimate(s, kneejax.calibrate(s))
    signals, cal = seen[0]
    assert len(calls) == 1 and cal is dummy and signals.thigh_quat.shape == (N, 4)
    kneejax.estimate(dataclasses.replace(s))  # another session object: its own run, once for both steps
    assert len(calls) == 2


def test_signals_are_converted_once_per_session(three_imus):
    """``Signals.from_session`` of a whole session gives the same object again (converted once, kept
    on the session); a part of it, or another session object with the same arrays, converts anew."""
    import kneejax

    d = _pair_recording(three_imus)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (N, 1))
    s = kneejax.Session(fs=FS, thigh_quat=q, shank_quat=q, still=np.array([0, 100]), hinge_cal=None,
                        **{k: v for k, v in d.items() if k != "fs"})
    whole = kneejax.Signals.from_session(s)
    assert kneejax.Signals.from_session(s) is whole and kneejax.Signals.from_session(s, 0, N + 5) is whole
    part = kneejax.Signals.from_session(s, 10, 20)
    assert part is not whole and part.thigh_gyr.shape == (10, 3)
    np.testing.assert_array_equal(np.asarray(part.thigh_gyr), np.asarray(whole.thigh_gyr)[10:20])
    other = kneejax.Signals.from_session(dataclasses.replace(s))
    assert other is not whole
    np.testing.assert_array_equal(np.asarray(other.shank_quat), np.asarray(whole.shank_quat))
