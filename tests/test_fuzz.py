"""Fuzz: random malformed sessions give a clean error naming the field, or a finite result;
never a crash, a hang or silent NaN angles."""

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
