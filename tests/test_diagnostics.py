"""The loose-strap diagnostic (kneejax.diagnostics) on a synthetic wobble and on clean movement."""

import glob
import os

import numpy as np
import pytest
from leg_recordings import leg_recording

from kneejax import diagnostics as dg

FS = 100.0
DATA = os.path.join(os.path.dirname(__file__), "..", "data")


@pytest.mark.parametrize("seg, amp, hz, axis", [("thigh", 3.0, 10.0, (0.0, 0.0, 1.0)), ("shank", 2.0, 14.0, (1.0, 0.5, 0.0))])
def test_wobble_is_flagged_with_frequency_amplitude_axis(seg, amp, hz, axis):
    d = leg_recording([("stand", 5), ("walk", 30)], seed=2, wobble=(seg, amp, hz, axis))
    w_t, w_s = dg.loose_straps(d["thigh_gyr"], d["shank_gyr"], FS)
    w, other = (w_t, w_s) if seg == "thigh" else (w_s, w_t)
    assert w.flagged and not other.flagged
    assert w.segment == seg and abs(w.frequency_hz - hz) <= 0.5
    assert abs(w.amplitude_deg - amp) <= 0.2 * amp, w.amplitude_deg
    u = np.asarray(axis) / np.linalg.norm(axis)
    assert np.degrees(np.arccos(min(abs(float(w.axis @ u)), 1.0))) < 5.0
    assert w.axis_share > 0.9
    line, warns = dg.wobble_lines((w_t, w_s))
    assert len(warns) == 1 and f"the {seg} IMU oscillates at {w.frequency_hz:.1f} Hz" in warns[0] and "strap" in warns[0]
    assert f"{seg}: {w.frequency_hz:.1f} Hz" in line


def test_a_small_wobble_is_not_flagged():
    """0.2 deg at 10 Hz: measured, but below the amplitude that matters."""
    d = leg_recording([("stand", 5), ("walk", 30)], seed=2, wobble=("thigh", 0.2, 10.0, (0.0, 0.0, 1.0)))
    w = dg.strap_wobble(d["thigh_gyr"], FS, segment="thigh")
    assert not w.flagged and abs(w.frequency_hz - 10.0) <= 0.5 and 0.1 < w.amplitude_deg < 0.3


def test_clean_walking_and_landings_are_not_flagged():
    for parts in ([("stand", 5), ("walk", 30)], [("stand", 5), ("land", 30)], [("stand", 5), ("flexion", 20)]):
        d = leg_recording(parts, seed=6)
        ws = dg.loose_straps(d["thigh_gyr"], d["shank_gyr"], FS)
        assert not any(w.flagged for w in ws), [w.describe() for w in ws]
        line, warns = dg.wobble_lines(ws)
        assert line.startswith("no loose-strap oscillation") and not warns


def test_shipped_sessions_are_not_flagged():
    files = sorted(glob.glob(os.path.join(DATA, "*.npz")))
    assert files
    for f in files:
        with np.load(f) as z:
            ws = dg.loose_straps(z["thigh_gyr"], z["shank_gyr"], float(z["fs"]))
        assert not any(w.flagged for w in ws), (f, [w.describe() for w in ws])


def test_rest_only_is_not_analysed():
    rng = np.random.default_rng(0)
    w = dg.strap_wobble(0.01 * rng.standard_normal((3000, 3)), FS, segment="thigh")
    assert not w.flagged and w.moving_s == 0 and "no movement" in w.describe()


def test_simulated_human_walking():
    sh = pytest.importorskip("kneejax.sim_human", reason="kneejax.sim_human (the human-leg simulator) is not in this tree")
    clean = sh.simulate_human("walking", seed=3, duration_s=20)
    assert not any(w.flagged for w in dg.loose_straps(clean["thigh_gyr"], clean["shank_gyr"], float(clean["fs"])))
    loose = sh.simulate_human("walking", seed=3, duration_s=20, loose_strap=3.0, strap_hz=11.0, strap_segment="thigh")
    w_t, w_s = dg.loose_straps(loose["thigh_gyr"], loose["shank_gyr"], float(loose["fs"]))
    assert w_t.flagged and not w_s.flagged and abs(w_t.frequency_hz - 11.0) <= 0.5
    assert np.degrees(np.arccos(min(abs(float(w_t.axis @ loose["sim_strap_axis"])), 1.0))) < 10.0
