"""Two streams on one grid (kneejax.stream_pairing): channels read from labels, gaps, stalls, late,
duplicate, off-rate and unreadable samples flagged, and the estimator fed block by block as chunk by chunk."""

from __future__ import annotations

import numpy as np
import pytest
from session_cut import cut_signals

import kneejax
from kneejax import live as L
from kneejax import units
from kneejax.stream_pairing import STALL_GRACE_S, Block, Pairing, StreamEstimator, estimator_for, layout_of

LABELS = ["AccX", "AccY", "AccZ", "GyroX", "GyroY", "GyroZ"]
FS = 100.0


def six():
    return layout_of("s", 6, LABELS, ["m/s^2"] * 3 + ["rad/s"] * 3)


# --------------------------------------------------------------------------- channels
def test_layout_reads_labels_in_any_order_and_spelling_with_units():
    labels = ["quat_w", "Quat_X", "quat-y", "QUATZ", "gyro_x", "gyro_y", "gyro_z", "accelerometer x", "accelerometer y",
              "accelerometer z"]
    layout = layout_of("s", 10, labels, [""] * 4 + ["deg/s"] * 3 + ["g"] * 3)
    assert layout.problem is None
    assert layout.quat == (0, 1, 2, 3) and layout.gyr == (4, 5, 6) and layout.acc == (7, 8, 9) and layout.mag is None
    rows = np.arange(10, dtype=float)[None]
    np.testing.assert_allclose(layout.read(rows, "gyr")[0], np.array([4, 5, 6]) * units.DEG, rtol=1e-6)
    np.testing.assert_allclose(layout.read(rows, "acc")[0], np.array([7, 8, 9]) * units.G, rtol=1e-6)


def test_layout_without_labels_goes_by_the_channel_count():
    layout = layout_of("s", 13)
    assert (layout.acc, layout.gyr, layout.mag, layout.quat) == ((0, 1, 2), (3, 4, 5), (6, 7, 8), (9, 10, 11, 12))


@pytest.mark.parametrize("count, labels, units_, says", [
    (5, None, None, "5 channels without labels"),
    (6, LABELS[:5], None, "5 channel labels for 6 channels"),
    (6, ["a", "b", "c", "d", "e", "f"], None, "no acc or gyr channels"),
    (5, LABELS[:5], None, "gyr has 2 of its 3 channels"),
    (6, LABELS, ["m/s^2"] * 3 + ["furlong/s"] * 3, "gyr unit 'furlong/s'"),
])
def test_an_unreadable_layout_says_why(count, labels, units_, says):
    assert says in layout_of("s", count, labels, units_).problem


# --------------------------------------------------------------------------- the grid
def rows(n, value=1.0):
    return np.full((n, 6), value)


def stamps(a, b, t0=1000.0):
    return t0 + np.arange(a, b) / FS


def test_slots_wait_for_both_streams_then_come_in_order():
    p = Pairing(FS, (six(), six()))
    p.push(0, stamps(0, 50), rows(50), now=0.0)
    p.push(1, stamps(0, 20), rows(20), now=0.0)
    b = p.ready(0.01)
    assert len(b) == 20 and not b.flags.any()
    np.testing.assert_allclose(b.t, stamps(0, 20))
    p.push(1, stamps(20, 50), rows(50 - 20), now=0.02)
    b = p.ready(0.02)
    np.testing.assert_allclose(b.t, stamps(20, 50))
    assert p.ready(0.03) is None


def test_a_stalled_stream_does_not_stop_the_other_and_its_slots_are_flagged():
    p = Pairing(FS, (six(), six()), stall_s=0.5)
    grace = int(round(STALL_GRACE_S * FS))
    p.push(0, stamps(0, 100), rows(100), now=0.0)
    p.push(1, stamps(0, 100), rows(100), now=0.0)
    assert len(p.ready(0.0)) == 100
    p.push(0, stamps(100, 200), rows(100), now=0.4)
    assert p.ready(0.4) is None  # the shank not silent long enough yet
    p.push(0, stamps(200, 300), rows(100), now=0.9)
    b = p.ready(0.9)  # the shank silent 0.9 s: the thigh's slots go on, STALL_GRACE_S behind its newest
    assert len(b) == 200 - grace
    assert np.all(b.flags == L.FLAGS.shank_missing | L.FLAGS.stalled)
    assert np.isnan(b.rows[1]).all() and np.isfinite(b.rows[0]).all()
    # it resumes at the thigh's slot, both pushed at once: the shank's first sample is not late
    p.push(0, stamps(300, 400), rows(100), now=1.0)
    p.push(1, stamps(300, 400), rows(100), now=1.0)
    b = p.ready(1.0)
    assert len(b) == 100 + grace and not b.flags[grace:].any()
    assert np.all(b.flags[:grace] == L.FLAGS.shank_missing | L.FLAGS.stalled)
    p.push(1, stamps(150, 160), rows(10), now=1.1)  # samples for slots handed out are late
    assert p.ready(1.1) is None
    thigh, shank = p.report
    assert shank.late == 10 and shank.missing == 200 and shank.stalled == 200 and thigh.missing == 0


def test_a_gap_in_both_streams_is_flagged_missing_and_a_long_one_stalled():
    p = Pairing(FS, (six(), six()), stall_s=0.5)
    keep = np.r_[0:100, 103:200, 260:300]  # a 3-sample gap, then a 0.6 s one
    for which in (0, 1):
        p.push(which, stamps(0, 300)[keep], rows(len(keep)), now=0.0)
    b = p.ready(0.0)
    assert len(b) == 300
    both = L.FLAGS.thigh_missing | L.FLAGS.shank_missing
    np.testing.assert_array_equal(b.flags[100:103], both)
    np.testing.assert_array_equal(b.flags[200:260], both | L.FLAGS.stalled)
    assert not b.flags[keep].any()


def test_duplicates_are_dropped_and_an_off_rate_stream_is_flagged():
    p = Pairing(FS, (six(), six()))
    p.push(0, stamps(0, 100), rows(100), now=0.0)
    p.push(0, stamps(50, 60), rows(10, 2.0), now=0.0)  # the same slots again
    fast = 1000.0 + np.arange(200) / (1.2 * FS)  # 20% fast: two samples share some slots
    p.push(1, fast, rows(200), now=0.0)
    b = p.ready(0.0)
    assert p.report[0].duplicate == 10 and np.all(b.rows[0][50:60] == 1.0)
    assert p.report[1].duplicate > 0
    assert np.all(b.flags & L.FLAGS.rate) and p.report[1].rate_flagged > 0
    assert not np.any(b.flags & L.FLAGS.thigh_missing)


def test_a_reconnect_flags_the_streams_next_sample_and_unreadable_channels_every_slot():
    bad = layout_of("s", 5)
    p = Pairing(FS, (six(), bad))
    p.push(0, stamps(0, 10), rows(10), now=0.0)
    p.push(1, stamps(0, 10), np.ones((10, 5)), now=0.0)
    p.reconnected(0)
    p.push(0, stamps(10, 20), rows(10), now=0.0)
    p.push(1, stamps(10, 20), np.ones((10, 5)), now=0.0)
    b = p.ready(0.0)
    assert np.all(b.flags & L.FLAGS.channels) and np.isnan(b.rows[1]).all()
    # the flag goes on the first slot handed out after the call (slot 0 here: nothing was handed out before)
    assert (b.flags & L.FLAGS.reconnect).nonzero()[0].tolist() == [0]
    assert p.report[0].reconnects == 1


# --------------------------------------------------------------------------- the estimator on the grid
@pytest.fixture(scope="module")
def short(fe_session):
    """200 samples of the fixture session around its first trial's end, and its calibration."""
    _, s, cal = fe_session
    start = int(s.trials[0][1]) - 150
    return cut_signals(s, start, 200), cal


def session_rows(s, side):
    return np.concatenate([getattr(s, f"{side}_{q}") for q in ("acc", "gyr", "quat")], axis=1)


def test_blocks_of_any_length_give_the_angles_of_chunks_of_one(short):
    s, cal = short
    layout = layout_of("s", 10)
    live = estimator_for(cal, kneejax.Params(), s.fs, (layout, layout))
    assert live.orientation is None  # both streams carry quaternions
    ref, ref_flags = L.replay(live, s, 1)
    est = StreamEstimator(live, (layout, layout), sizes=(10, 1))
    thigh, shank = session_rows(s, "thigh"), session_rows(s, "shank")
    thigh[57] = np.nan  # a bad sample: flagged, no state
    shank[120:123] = np.nan
    out, flags, at = [], [], 0
    for n in (1, 25, 3, 10, 61, 100):
        block = Block(np.arange(at, at + n) / s.fs, (thigh[at:at + n], shank[at:at + n]), np.zeros(n, np.int64))
        _, a, f = est.feed(block)
        out.append(a)
        flags.append(f)
        at += n
    out, flags = np.concatenate(out), np.concatenate(flags)
    bad = np.zeros(len(out), bool)
    bad[[57, 120, 121, 122]] = True
    assert np.all(flags[bad] & L.FLAGS.nonfinite) and np.isnan(out[bad]).all()
    assert not np.any(flags[~bad] & L.FLAGS.nonfinite) and np.isfinite(out[~bad]).all()
    np.testing.assert_allclose(out[:57], ref[:57], atol=1e-4)  # before the bad sample: the same
    # the bad samples entered no state: what follows differs only where the estimator's windows saw fewer samples
    assert np.max(np.abs(out[~bad] - ref[~bad])) < 0.05


def test_streams_without_quaternions_run_the_filter_inside(short):
    s, cal = short
    layout = layout_of("s", 9)
    live = estimator_for(cal, kneejax.Params(), s.fs, (layout, layout))
    assert live.orientation is not None and live.magnetometer


def test_where_both_streams_are_silent_neither_goes_ahead():
    p = Pairing(FS, (six(), six()), stall_s=0.5)
    p.push(0, stamps(0, 100), rows(100), now=0.0)
    p.push(1, stamps(0, 90), rows(90), now=0.0)
    b = p.ready(5.0)  # a host that read nothing for 5 s: no stall
    assert len(b) == 90 and not b.flags.any()
    p.push(1, stamps(90, 100), rows(10), now=5.1)
    assert len(p.ready(5.1)) == 10 and p.report[1].late == 0
