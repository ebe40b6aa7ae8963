"""A recording streamed through Lab Streaming Layer on localhost (kneejax.lsl, ``kneejax live``):
replay in, angles out, every sample in order; a stream stalled for 2 s is flagged and the angles go on.

Skips, with the reason, where pylsl is not installed or LSL cannot open streams on the machine.
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
from session_cut import cut_signals

import kneejax
from kneejax import live as L

pylsl = pytest.importorskip("pylsl", reason="pylsl (kneejax[live]) is not installed")
lsl = pytest.importorskip("kneejax.lsl")

#: the streamed slice: seconds, and the thigh's stall in it (start, length)
SECONDS, STALL = 6.0, (2.0, 2.0)


@pytest.fixture(scope="module")
def lsl_works():
    """Skip where LSL cannot open and find a stream on localhost."""
    name = f"kneejax-probe-{os.getpid()}"
    try:
        outlet = pylsl.StreamOutlet(pylsl.StreamInfo(name, "probe", 1, 10, pylsl.cf_float32, name))
        found = pylsl.resolve_byprop("name", name, 1, 5.0)
    except Exception as e:  # liblsl missing or no network interface
        pytest.skip(f"LSL cannot open streams here: {e}")
    del outlet
    if not found:
        pytest.skip("LSL opened a stream but could not find it on localhost within 5 s (multicast off?)")


@pytest.fixture(scope="module")
def recording(fe_session):
    """SECONDS of the fixture session from its first trial (a flexion cycle in it), and its calibration."""
    _, s, cal = fe_session
    start, n = int(s.trials[0][0]), int(SECONDS * s.fs)
    return cut_signals(s, start, n, still=np.array([0, 10])), cal


class Consumer(threading.Thread):
    """Reads the angles' stream until it has been silent for a second after its first sample."""

    def __init__(self, name):
        super().__init__(daemon=True)
        self.name_, self.rows, self.stamps = name, [], []

    def run(self):
        inlet = pylsl.StreamInlet(lsl.resolve(self.name_, 60.0))
        inlet.open_stream(30.0)
        heard = None
        while heard is None or time.monotonic() - heard < 1.0:
            data, stamps = inlet.pull_chunk(timeout=0.05)
            if stamps:
                self.rows += data
                self.stamps += stamps
                heard = time.monotonic()


class Memory:
    """A sink that keeps what it is given."""

    def __init__(self):
        self.flags = []

    def open(self, fs):
        pass

    def write(self, t, angles, flags):
        self.flags.append(flags)

    def close(self):
        pass


def test_a_replay_streams_through_lsl_with_a_stall_flagged_and_every_sample_in_order(lsl_works, recording, tmp_path):
    s, cal = recording
    tag = f"{os.getpid()}"
    names = (f"kneejax-test-thigh-{tag}", f"kneejax-test-shank-{tag}", f"kneejax-test-angles-{tag}")
    params = kneejax.Params()
    replay = threading.Thread(target=lsl.replay, args=(s, names[0], names[1]),
                              kwargs=dict(speed=1.0, stall=("thigh", *STALL), wait_s=60.0), daemon=True)
    consumer = Consumer(names[2])
    replay.start()
    consumer.start()
    csv = lsl.CsvSink(str(tmp_path / "angles.csv"))
    sinks = [lsl.OutletSink(names[2], wait_s=60.0), csv]
    from kneejax.stream_pairing import calibrated
    try:
        report = lsl.run(calibrated(cal, params), names[0], names[1], sinks,
                         idle_stop_s=1.5, resolve_s=30.0)
    finally:
        for sink in sinks:
            sink.close()
    replay.join(30)
    consumer.join(30)

    # every sample, in order, through the angles' stream and the CSV
    n = s.n
    assert report.samples == n
    out = np.asarray(consumer.rows, np.float64)
    assert out.shape == (n, 4)
    t = np.asarray(consumer.stamps)
    np.testing.assert_allclose(np.diff(t), 1 / s.fs, atol=1e-5)
    table = np.genfromtxt(tmp_path / "angles.csv", delimiter=",", names=True)
    assert len(table) == n
    np.testing.assert_allclose(table["t"], t, atol=1e-5)

    # the stall: the thigh's samples missing and stalled there, and only there; the angles go on
    flags = out[:, 3].astype(int)
    i = np.arange(n) / s.fs
    gap = (i >= STALL[0]) & (i < STALL[0] + STALL[1])
    assert np.all(flags[gap] & L.FLAGS.thigh_missing) and np.all(flags[gap] & L.FLAGS.stalled)
    odd = np.flatnonzero(~gap & (flags & (L.FLAGS.thigh_missing | L.FLAGS.shank_missing | L.FLAGS.stalled) > 0))
    assert not len(odd), (odd, flags[odd], report.lines())
    assert np.isnan(out[gap, :3]).all() and np.isfinite(out[~gap, :3]).all()
    assert report.streams[0].missing == gap.sum() and report.streams[1].missing == 0
    assert report.streams[0].late == 0 and report.streams[1].late == 0

    # the angles are the causal estimator's, fed chunk by chunk (up to the stall: after it the
    # estimator has missed the thigh's samples)
    ref, _ = L.replay(L.LiveEstimator(cal, params, fs=s.fs), s, 1)
    before = i < STALL[0]
    np.testing.assert_allclose(out[before, :3], ref[before], atol=1e-3)
    np.testing.assert_allclose(table["fe_deg"][before], ref[before, 0], atol=1e-3)


def test_the_live_command_takes_a_replayed_recording_to_a_csv(lsl_works, session_file, tmp_path, capsys):
    from kneejax.cli import main

    path, d = session_file
    tag = f"cli-{os.getpid()}"
    names = ["--thigh-stream", f"kneejax-{tag}-thigh", "--shank-stream", f"kneejax-{tag}-shank"]
    out = tmp_path / "live.csv"
    codes = {}
    replay = threading.Thread(target=lambda: codes.setdefault("replay", main(
        ["live", "--replay", str(path), "--speed", "25", "--wait", "60", "--no-cache", *names])), daemon=True)
    replay.start()
    codes["live"] = main(["live", "--calibration", str(path), "--csv", str(out), "--idle-stop", "1.5", "--wait", "60",
                          "--no-cache", *names])
    replay.join(60)
    assert codes == {"replay": 0, "live": 0}
    table = np.genfromtxt(out, delimiter=",", names=True)
    n = len(d["thigh_gyr"])
    assert len(table) == n and np.all(np.diff(table["t"]) > 0)
    said = capsys.readouterr().out
    assert f"samples      {n} at" in said and "0 missing" in said


def test_the_live_command_says_what_is_missing(tmp_path, capsys):
    from kneejax.cli import main

    assert main(["live", "--chunk", "0", "--no-cache"]) == 2
    assert "--chunk must be at least 1" in capsys.readouterr().err
    assert main(["live", "--replay", "x.npz", "--stall", "knee:1:2", "--no-cache"]) == 2


def test_a_stream_whose_outlet_restarts_is_found_again_and_flagged(lsl_works, recording):
    s, cal = recording
    tag = f"restart-{os.getpid()}"
    names = (f"kneejax-{tag}-thigh", f"kneejax-{tag}-shank")
    replay = threading.Thread(target=lsl.replay, args=(s, *names),
                              kwargs=dict(speed=1.0, restart=("thigh", 1.5, 0.5), wait_s=60.0), daemon=True)
    replay.start()
    sink = Memory()
    from kneejax.stream_pairing import calibrated
    report = lsl.run(calibrated(cal, kneejax.Params()), *names, [sink],
                     idle_stop_s=1.5, resolve_s=30.0, reconnect_s=1.0)
    replay.join(30)
    flags = np.concatenate(sink.flags)
    assert report.samples == s.n and len(flags) == s.n
    assert report.streams[0].reconnects == 1 and report.streams[1].reconnects == 0
    first = np.flatnonzero(flags & L.FLAGS.reconnect)
    assert len(first) == 1
    # the flag is on the thigh's first sample after the gap, and the angles go on from it
    missing = np.flatnonzero(flags & L.FLAGS.thigh_missing)
    # the gap starts where the outlet closed (its last few samples may not have been sent yet)
    assert int(1.5 * s.fs) - 5 <= missing[0] <= int(1.5 * s.fs) and first[0] == missing[-1] + 1
    assert not np.any(flags[first[0]:] & L.FLAGS.thigh_missing)

