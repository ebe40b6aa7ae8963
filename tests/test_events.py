"""kneejax.events: gait events, landing contacts and repetitions, by hand and against the human simulator.

The simulator knows its events (``sim_initial_contact``, ``sim_toe_off``, ``sim_landing_contact``),
and its shank carries them the way a real shank does: its forward rotation ends at the heel
strike, its knee flexes once per stride, a cut's plant foot stops. The criteria are the issue's:
initial contacts within 20 ms, toe-offs within 40 ms, landing contacts within 10 ms.
"""

from __future__ import annotations

import numpy as np
import pytest

from kneejax import events, sim_human, units

FS = 100.0
#: the published IC rule, which the synthetic rates below are drawn for (an IC dip after each swing)
MINIMUM = events.GaitParams(ic_feature="minimum")


@pytest.fixture(scope="module")
def sims():
    """One short session per movement, 16 s after a 3 s stand (stairs' shortest; one length for all,
    so that the simulator's jitted helpers compile once)."""
    return {m: sim_human.simulate_human(m, seed=4, duration_s=16.0, still_s=3.0) for m in sim_human.HUMAN_MOVEMENTS}


def _gait(d, **kw):
    return events.gait_events(events.sagittal_rate(d["shank_gyr"], d["true_n_shank"]), d["fs"], events.GaitParams(**kw))


def _errors_ms(found, truth, fs):
    """Per true event, the nearest found one's offset (ms); inf where none was found."""
    found = np.asarray(found)
    if len(found) == 0:
        return np.full(len(truth), np.inf)
    d = found[None, :] - np.asarray(truth)[:, None]
    return d[np.arange(len(truth)), np.argmin(np.abs(d), axis=1)] / fs * 1e3


# --------------------------------------------------------------------------- by hand
def test_local_minima_by_hand():
    assert events.local_minima(np.array([3, 1, 2, 0, 0, 0, 5, 4, 4])).tolist() == [1, 3]
    assert events.local_minima(np.array([1.0, 2.0, 3.0])).tolist() == []
    assert events.local_minima(np.array([2.0, 2.0])).tolist() == []


def test_smooth_keeps_constants_and_centres():
    assert np.allclose(events.smooth(np.full(50, 2.5), 3.0), 2.5)
    x = np.zeros(101)
    x[50] = 1.0
    y = events.smooth(x, 4.0)
    assert np.argmax(y) == 50 and np.isclose(y.sum(), 1.0) and np.allclose(y[:50], y[51:][::-1])


def _bump(t, centre, width, height):
    return height * np.exp(-0.5 * ((t - centre) / width) ** 2)


def _synthetic_gait(swings, n):
    """A shank rate (rad/s) with a mid-swing peak at each time, a TO dip 0.2 s before and an IC dip 0.12 s after."""
    t = np.arange(n) / FS
    rate = np.zeros(n)
    for s in swings:
        rate += _bump(t, s, 0.06, 4.0) + _bump(t, s - 0.2, 0.04, -2.0) + _bump(t, s + 0.12, 0.03, -2.5)
    return rate


def test_gait_events_on_a_synthetic_rate():
    swings = np.array([1.0, 2.1, 3.2, 4.3])
    g = events.gait_events(_synthetic_gait(swings, 600), FS, MINIMUM)
    assert np.array_equal(g.mid_swing, np.round(swings * FS).astype(int))
    assert np.all(np.abs(g.initial_contact - (swings + 0.12) * FS) <= 1)
    assert np.all(np.abs(g.toe_off - (swings - 0.2) * FS) <= 1)
    # strides: IC after swing k to IC after swing k+1, with the TO before swing k+1
    assert g.strides.shape == (3, 3)
    assert np.array_equal(g.strides[:, 0], g.initial_contact[:-1]) and np.array_equal(g.strides[:, 2], g.initial_contact[1:])
    assert np.array_equal(g.strides[:, 1], g.toe_off[1:])


def test_a_notch_in_the_swing_peak_is_no_event():
    swings = np.array([1.0, 2.1, 3.2])
    t = np.arange(450) / FS
    rate = _synthetic_gait(swings, 450) - sum(_bump(t, s + 0.03, 0.01, 1.0) + _bump(t, s - 0.04, 0.01, 1.0) for s in swings)
    g = events.gait_events(rate, FS, MINIMUM)
    assert np.all(np.abs(g.initial_contact - (swings + 0.12) * FS) <= 1)
    assert np.all(np.abs(g.toe_off - (swings - 0.2) * FS) <= 1)


def test_a_stand_between_bouts_is_no_stride():
    swings = np.array([1.0, 2.1, 3.2, 7.0, 8.1])  # 3.8 s between the bouts' swings: a stand
    g = events.gait_events(_synthetic_gait(swings, 1000), FS)
    assert len(g.mid_swing) == 5 and len(g.strides) == 3
    assert not np.any((g.strides[:, 0] < 4.0 * FS) & (g.strides[:, 2] > 6.0 * FS))


def test_small_swings_are_no_strides():
    rate = 0.2 * _synthetic_gait(np.arange(1.0, 6.0, 1.1), 700)  # peaks of 0.8 rad/s, under 50 deg/s
    g = events.gait_events(rate, FS)
    assert len(g.mid_swing) == 0 and g.strides.shape == (0, 3)


def test_zero_crossing_ic_is_the_end_of_the_forward_swing():
    rate = _synthetic_gait(np.array([1.0, 2.1, 3.2]), 450)
    g = events.gait_events(rate, FS)  # the default
    light = events.smooth(rate, 1.0)
    assert np.all(light[g.initial_contact] <= 0) and np.all(light[g.initial_contact - 1] > 0)
    assert np.all(g.initial_contact > g.mid_swing)


def test_bad_input_is_named():
    # a wrong shape: the ValueError, or the type checker's TypeError where the suite runs one
    with pytest.raises((ValueError, TypeError), match="rate"):
        events.gait_events(np.zeros((5, 3)), FS)
    with pytest.raises(ValueError, match="non-finite"):
        events.gait_events(np.array([0.0, np.nan, 1.0]), FS)
    with pytest.raises(ValueError, match="ic_feature"):
        events.gait_events(np.zeros(10), FS, events.GaitParams(ic_feature="peak"))
    with pytest.raises((ValueError, TypeError), match="shank_acc"):
        events.landing_contacts(np.zeros(10), FS)
    with pytest.raises(ValueError, match="fe_deg has non-finite"):
        events.repetitions(np.array([0.0, np.inf]), FS)


def test_landing_contact_by_hand():
    acc = np.tile([0.0, 0.0, units.G], (300, 1))
    acc[100:130] = 0.0  # free fall
    acc[130:133] = [0.0, 0.0, 12 * units.G]  # the impact, from sample 130
    acc[60] = [0.0, 0.0, 6 * units.G]  # a step-off jolt, smaller and within a second: not a landing
    assert events.landing_contacts(acc, FS).tolist() == [130]
    assert events.landing_contacts(np.tile([0.0, 0.0, units.G], (50, 1)), FS).tolist() == []


def test_repetitions_by_hand():
    t = np.arange(1000) / FS
    fe = 5 + sum(_bump(t, c, 0.4, 80.0) for c in (2.0, 5.0, 8.0)) + _bump(t, 9.5, 0.1, 10.0)  # a 10 deg wiggle is none
    r = events.repetitions(fe, FS)
    assert np.allclose(r.peak, [200, 500, 800], atol=1)
    assert np.all((r.start < r.peak) & (r.peak < r.stop))


# --------------------------------------------------------------------------- the simulator's events
def test_simulator_events_are_ordered(sims):
    d = sims["walking"]
    ic, to = d["sim_initial_contact"], d["sim_toe_off"]
    assert len(ic) >= 6 and np.all(np.diff(ic) > 0)
    # each stride's toe-off at the simulator's stance share (its phase, with the stride-time jitter)
    k = np.searchsorted(ic, to) - 1
    inside = (k >= 0) & (k + 1 < len(ic))
    share = (to[inside] - ic[k[inside]]) / (ic[k[inside] + 1] - ic[k[inside]])
    assert np.allclose(share, sim_human.TOE_OFF_PHASE, atol=0.03)
    assert len(sims["squats"]["sim_initial_contact"]) == 0 and len(sims["drop_landing"]["sim_landing_contact"]) == 1


def test_sagittal_rate_swings_forward_positive(sims):
    """Forward positive: the shank's rate is positive through every swing from a third of it (the
    toe-off's backward turn ends) to the heel strike, and negative on average through every
    stance; its peak a real mid-swing's (2-8 rad/s)."""
    d = sims["walking"]
    rate = events.sagittal_rate(d["shank_gyr"], d["true_n_shank"])
    ic, to = d["sim_initial_contact"], d["sim_toe_off"]
    swings = [(t, ic[np.searchsorted(ic, t)]) for t in to if np.searchsorted(ic, t) < len(ic)]
    stances = [(a, to[np.searchsorted(to, a)]) for a in ic if np.searchsorted(to, a) < len(to)]
    assert len(swings) >= 6 and len(stances) >= 6
    assert all(rate[a + (b - a) // 3:b - 1].min() > 0 for a, b in swings)
    assert all(rate[a:b].mean() < 0 for a, b in stances)
    assert 2.0 < rate.max() < 8.0


def test_walking_toe_off_within_40_ms(sims):
    d = sims["walking"]
    err = _errors_ms(_gait(d).toe_off, d["sim_toe_off"], d["fs"])
    assert np.mean(np.abs(err) <= 40) >= 0.95, err


def test_walking_strides_are_the_simulators(sims):
    """Every simulated stride is found once (its IC within one stride's tenth), and nothing else."""
    d = sims["walking"]
    g = _gait(d)
    ic = d["sim_initial_contact"]
    assert abs(len(g.strides) - (len(ic) - 1)) <= 1
    err = _errors_ms(g.strides[:, 0], ic[:-1], d["fs"])
    assert np.mean(np.abs(err) <= 150) >= 0.9


def test_walking_initial_contact_within_20_ms(sims):
    d = sims["walking"]
    err = _errors_ms(_gait(d).initial_contact, d["sim_initial_contact"], d["fs"])
    assert np.mean(np.abs(err) <= 20) >= 0.95


def test_stairs_events_within_20_and_40_ms(sims):
    d = sims["stairs"]
    g = _gait(d)
    err_ic = _errors_ms(g.initial_contact, d["sim_initial_contact"], d["fs"])
    err_to = _errors_ms(g.toe_off, d["sim_toe_off"], d["fs"])
    assert np.mean(np.abs(err_ic) <= 20) >= 0.95 and np.mean(np.abs(err_to) <= 40) >= 0.95
    assert len(g.strides) <= len(d["sim_initial_contact"])


def test_drop_landing_contacts_within_10_ms(sims):
    d = sims["drop_landing"]
    found = events.landing_contacts(d["shank_acc"], d["fs"])
    assert len(found) == len(d["sim_landing_contact"])
    assert np.all(np.abs(_errors_ms(found, d["sim_landing_contact"], d["fs"])) <= 10)


def test_cutting_contacts_within_10_ms(sims):
    d = sims["cutting"]
    found = events.landing_contacts(d["shank_acc"], d["fs"])
    assert np.all(np.abs(_errors_ms(found, d["sim_landing_contact"], d["fs"])) <= 10) and len(found) >= 1


@pytest.mark.parametrize("movement", ["squats", "sit_to_stand", "drop_landing"])
def test_no_strides_outside_gait(sims, movement):
    assert _gait(sims[movement]).strides.shape == (0, 3)


def test_no_events_in_the_stand(sims):
    d = sims["walking"]
    a, b = d["still"]
    g = _gait(d)
    assert not np.any((g.mid_swing >= a) & (g.mid_swing < b))
    assert events.landing_contacts(d["shank_acc"][a:b], d["fs"]).size == 0
    assert events.repetitions(d["truth_deg"][a:b, 0], d["fs"]).peak.size == 0


@pytest.mark.parametrize("movement", ["squats", "sit_to_stand"])
def test_flexion_repetitions(sims, movement):
    d = sims[movement]
    r = events.repetitions(d["truth_deg"][:, 0], d["fs"])
    lo, hi = d["trials"][0]
    assert len(r.peak) >= 1 and np.all((r.start >= lo - d["fs"]) & (r.stop <= hi + d["fs"]))
    assert np.all(d["truth_deg"][r.peak, 0] > 60)
