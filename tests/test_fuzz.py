"""Fuzz: random malformed sessions give a clean error naming the field, or a finite result;
never a crash, a hang or silent NaN angles."""

import dataclasses
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import kneejax
from kneejax import SessionError

FIELDS = ["thigh_gyr", "shank_gyr", "thigh_acc", "shank_acc", "thigh_quat", "shank_quat"]
N = 6000


@pytest.fixture(scope="module")
def base(fe_session):
    d, _, _ = fe_session
    out = {k: (v[:N] if isinstance(v, np.ndarray) and v.ndim >= 1 and len(v) == len(d["thigh_gyr"]) else v) for k, v in d.items() if not k.startswith("sim_")}
    out["trials"] = out["trials"][out["trials"][:, 1] <= N]
    return out


def _mutate(d, kind, field, i, j, scale, rng):
    d = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in d.items()}
    lo, hi = sorted((i, j))
    if kind == "nan":
        d[field][lo:hi + 1] = np.nan
    elif kind == "inf":
        d[field][lo, 0] = -np.inf
    elif kind == "deg_per_s":
        d[field.replace("acc", "gyr").replace("quat", "gyr")] = np.degrees(d[field.replace("acc", "gyr").replace("quat", "gyr")])
    elif kind == "g_units":
        d[field.replace("gyr", "acc").replace("quat", "acc")] = d[field.replace("gyr", "acc").replace("quat", "acc")] / 9.81
    elif kind == "quat_scale":
        d[field.replace("gyr", "quat").replace("acc", "quat")][lo:hi + 1] *= scale
    elif kind == "quat_signs":
        q = field.replace("gyr", "quat").replace("acc", "quat")
        d[q] = d[q] * rng.choice([-1.0, 1.0], size=(len(d[q]), 1))
    elif kind == "window":
        d[rng.choice(["still", "hinge_cal"])] = np.array([lo - 50, hi * 2])
    elif kind == "drop":
        del d[field]
    elif kind == "truncate":
        d[field] = d[field][: max(lo, 1)]
    elif kind == "garbage":
        d[field] = np.array(["x"] * 3)
    elif kind == "noise":
        d[field] = d[field] + rng.normal(scale=0.01, size=d[field].shape)
    return d


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    kind=st.sampled_from(["nan", "inf", "deg_per_s", "g_units", "quat_scale", "quat_signs", "window", "drop", "truncate", "garbage", "noise"]),
    field=st.sampled_from(FIELDS),
    i=st.integers(0, N - 1),
    j=st.integers(0, N - 1),
    scale=st.floats(0.0, 5.0),
    seed=st.integers(0, 2**31 - 1),
)
def test_malformed_sessions_fail_cleanly_or_give_finite_angles(base, kind, field, i, j, scale, seed):
    d = _mutate(base, kind, field, i, j, scale, np.random.default_rng(seed))
    try:
        s = kneejax.validate_session(d, source="fuzz.npz")
    except SessionError as e:
        assert str(e).startswith("fuzz.npz: field '"), str(e)
        return
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = kneejax.calibrate(s)
    out = kneejax.estimate(s, cal)
    assert out.fe.shape == (N,)
    assert np.all(np.isfinite(np.asarray(out.angles)))


GRAD_N = 1024


@pytest.fixture(scope="module")
def base_calibration(base):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return kneejax.calibrate(kneejax.validate_session(base, source="fuzz.npz"))


@pytest.fixture(scope="module")
def soft_loss_grad():
    """Mean RMS error of the soft path and its gradient in the thresholds, temperature and both hinge
    axes (compiled once; every example below has the same shapes)."""
    import jax
    import jax.numpy as jnp

    from kneejax.metrics import rms_error

    def loss(params, n_t, n_s, signals, cal, truth, mask):
        cal = dataclasses.replace(cal, n_thigh=n_t / jnp.linalg.norm(n_t), n_shank=n_s / jnp.linalg.norm(n_s))
        r = kneejax.estimate_signals(signals, cal, params)
        return jnp.mean(rms_error(r.angles, truth, mask))

    return jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2)))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    start=st.integers(0, N - GRAD_N),
    gyr_noise=st.floats(0.0, 0.5),
    still=st.booleans(),
    temperature=st.floats(1e-3, 2.0),
    acc_tol=st.floats(0.0, 0.5),
    tilt_deg=st.floats(0.0, 30.0),
    rate_dps=st.floats(0.0, 200.0),
    align=st.floats(0.0, 1.0),
    still_rate_dps=st.one_of(st.just(float("inf")), st.floats(0.0, 50.0)),
    axes=st.sampled_from(["fitted", "aligned", "opposite", "random"]),
    seed=st.integers(0, 2**31 - 1),
)
def test_soft_gradient_finite_on_random_sessions_and_parameters(
    base, base_calibration, soft_loss_grad, start, gyr_noise, still, temperature, acc_tol, tilt_deg, rate_dps, align, still_rate_dps, axes, seed
):
    """Gradient safety: random stretches of a session, perturbed or frozen still (zero
    rates), random thresholds and temperatures, hinge axes at the singular points."""
    import jax
    import jax.numpy as jnp

    from kneejax.estimator import Signals

    rng = np.random.default_rng(seed)
    s = kneejax.validate_session(base, source="fuzz.npz")
    cal = base_calibration
    sig = Signals.from_session(s, start, start + GRAD_N)
    gyr = np.asarray(sig.thigh_gyr) + rng.normal(scale=gyr_noise, size=(GRAD_N, 3)).astype(np.float32)
    if still:
        gyr[: GRAD_N // 2] = 0.0  # exactly zero angular rate
    sig = dataclasses.replace(sig, thigh_gyr=jnp.asarray(gyr))
    n_t, n_s = np.asarray(cal.n_thigh), np.asarray(cal.n_shank)
    if axes == "aligned":  # both hinge axes along the superior axes (parallel to gravity at rest)
        n_t, n_s = np.asarray(cal.a0_thigh), np.asarray(cal.a0_shank)
    elif axes == "opposite":
        n_s = -n_t
    elif axes == "random":
        n_t, n_s = rng.normal(size=3), rng.normal(size=3)
    params = kneejax.Params(acc_tol=acc_tol, tilt_max=np.radians(tilt_deg), rate_min=np.radians(rate_dps), align_min=align,
                            temperature=temperature, still_rate_max=np.radians(still_rate_dps))
    truth = jnp.asarray(s.truth_deg[start:start + GRAD_N], jnp.float32)
    mask = jnp.ones(GRAD_N, jnp.float32)
    val, grads = soft_loss_grad(params, jnp.asarray(n_t, jnp.float32), jnp.asarray(n_s, jnp.float32), sig, cal, truth, mask)
    assert np.isfinite(float(val))
    leaves = jax.tree.leaves(grads)
    assert leaves and all(np.all(np.isfinite(np.asarray(g))) for g in leaves), grads
