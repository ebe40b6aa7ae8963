"""Live knee angles over Lab Streaming Layer: two IMU streams in, the angles out (``kneejax live``).

The adapter of the optional ``pylsl`` (extra ``live``): nothing else in kneejax imports it, and
this module is imported only by the command line and by whoever wants it.

* :func:`run` resolves the thigh's and the shank's streams by name, pairs their samples by LSL's
  time stamps (LSL's clock offset of each stream added; no de-jittering, which would smooth a
  gap's jump over the following samples) on one grid
  (:class:`kneejax.stream_pairing.Pairing`), feeds the pairs to the causal estimator
  (:class:`kneejax.stream_pairing.StreamEstimator` over :class:`kneejax.live.LiveEstimator`, or
  :class:`kneejax.live_calibration.CalibratingEstimator`, which calibrates from the session's own
  stand and movement first) and
  writes every slot's angles and flags to the sinks: an LSL outlet (:func:`angles_outlet`) and / or
  a CSV file (:class:`CsvSink`). A stalled stream, a dropped sample, a bad one, a wrong channel
  layout or rate are flagged per sample (:class:`kneejax.live.FLAGS`) and counted, never an
  exception; a stream silent for ``reconnect_s`` is looked up again by name, and a new outlet of
  that name (a restarted sensor or app) is opened and flagged ``reconnect``.
* :func:`replay` plays a recording as the two streams, at ``speed`` times real time, for demos
  and tests; ``stall`` leaves a stretch of one stream out, as a sensor out of radio range would.

Streams' channels are named in their metadata as :func:`kneejax.stream_pairing.layout_of` reads
them (LSL's ``desc/channels/channel`` ``label`` / ``unit`` / ``type``); :func:`replay` writes them so.
"""

from __future__ import annotations

import dataclasses
import os
import threading
import time
from collections.abc import Sequence

import numpy as np
import pylsl
from pylsl.util import LostError

from .live import FLAGS
from .session import Session
from .stream_pairing import STALL_S, Layout, Pairing, StreamReport, layout_of

#: default stream names of :func:`replay` and ``kneejax live``
THIGH_STREAM, SHANK_STREAM, ANGLES_STREAM = "kneejax-thigh", "kneejax-shank", "kneejax-angles"
#: wall seconds a stream may be silent before :func:`run` looks it up again by name
RECONNECT_S = 2.0
#: the angles' channels (the CSV's columns after ``t``)
ANGLE_CHANNELS = (("FE", "deg"), ("IE", "deg"), ("AA", "deg"), ("flags", ""))
#: quantity -> (label prefix, unit, LSL channel type) of the channels :func:`replay` writes
_CHANNELS = {"acc": ("Acc", "m/s^2", "Acceleration"), "gyr": ("Gyro", "rad/s", "AngularVelocity"),
             "mag": ("Mag", "", "MagneticField"), "quat": ("Quat", "", "Orientation")}


class LslError(RuntimeError):
    """A live run cannot start (a stream not found, rates that disagree), in one line."""


# --------------------------------------------------------------------------- channels
def _channel_metadata(info: pylsl.StreamInfo, labels: Sequence[tuple[str, str, str]]) -> None:
    channels = info.desc().append_child("channels")
    for label, unit, kind in labels:
        ch = channels.append_child("channel")
        ch.append_child_value("label", label)
        ch.append_child_value("unit", unit)
        ch.append_child_value("type", kind)


def layout_of_info(info: pylsl.StreamInfo) -> Layout:
    """The :class:`~kneejax.stream_pairing.Layout` of a stream from its metadata (a full info, as
    :meth:`pylsl.StreamInlet.info` gives it)."""
    labels, units_ = [], []
    ch = info.desc().child("channels").child("channel")
    while not ch.empty():
        labels.append(ch.child_value("label"))
        units_.append(ch.child_value("unit"))
        ch = ch.next_sibling()
    return layout_of(info.name(), info.channel_count(), labels, units_)


def imu_channels(session: Session, side: str, quaternions: bool = True, magnetometer: bool = True):
    """``(labels [(label, unit, type)], rows (n, C) float32)`` of one IMU of ``session`` (``side``
    ``"thigh"`` / ``"shank"``): acc, gyr, then mag and quat where the session has them and asked."""
    labels, columns = [], []
    for q, axes in (("acc", "XYZ"), ("gyr", "XYZ"), ("mag", "XYZ"), ("quat", "WXYZ")):
        x = getattr(session, f"{side}_{q}")
        if x is None or (q == "mag" and not magnetometer) or (q == "quat" and not quaternions):
            continue
        prefix, unit, kind = _CHANNELS[q]
        labels += [(prefix + a, unit, kind) for a in axes]
        columns.append(np.asarray(x, np.float32))
    return labels, np.concatenate(columns, axis=1)


def imu_outlet(name: str, labels, fs: float) -> pylsl.StreamOutlet:
    """An LSL outlet ``name`` (type ``IMU``) with these channels, declared at ``fs`` Hz."""
    info = pylsl.StreamInfo(name, "IMU", len(labels), fs, pylsl.cf_float32, f"kneejax:{name}:{os.getpid()}")
    _channel_metadata(info, labels)
    return pylsl.StreamOutlet(info)


def angles_outlet(name: str, fs: float) -> pylsl.StreamOutlet:
    """The outlet of the angles: ``FE, IE, AA`` (deg, NaN where flagged as unusable) and ``flags``
    (:class:`kneejax.live.FLAGS` bits), time-stamped with their input samples' LSL times."""
    info = pylsl.StreamInfo(name, "KneeAngles", len(ANGLE_CHANNELS), fs, pylsl.cf_float32, f"kneejax:{name}:{os.getpid()}")
    _channel_metadata(info, [(label, unit, "Angle" if unit else "Flags") for label, unit in ANGLE_CHANNELS])
    return pylsl.StreamOutlet(info)


# --------------------------------------------------------------------------- sinks
class CsvSink:
    """The angles as CSV: ``t`` (the input's LSL time, s), ``fe_deg, ie_deg, aa_deg`` (empty where
    unusable) and ``flags``; each chunk's rows written whole and flushed, so a run that is stopped
    keeps every row it computed."""

    def __init__(self, path: str):
        self.path, self._f = path, None

    def open(self, fs: float) -> None:
        self._f = open(self.path, "w", newline="")
        self._f.write("t,fe_deg,ie_deg,aa_deg,flags\n")

    def write(self, t: np.ndarray, angles: np.ndarray, flags: np.ndarray) -> None:
        text = np.char.mod("%.4f", angles)
        text[~np.isfinite(angles)] = ""
        stamps = np.char.mod("%.6f", t)
        rows = [f"{s},{a},{b},{c},{f}\n" for s, (a, b, c), f in zip(stamps, text, flags.tolist())]
        self._f.write("".join(rows))
        self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()


class OutletSink:
    """The angles pushed to an LSL outlet (:func:`angles_outlet`)."""

    def __init__(self, name: str, wait_s: float = 0.0):
        self.name, self.wait_s, self.outlet = name, wait_s, None

    def open(self, fs: float) -> None:
        """Opens the outlet, and waits up to ``wait_s`` for a consumer (before the inputs are opened:
        a consumer that connects later misses the first angles)."""
        self.outlet = angles_outlet(self.name, fs)
        if self.wait_s > 0:
            self.outlet.wait_for_consumers(self.wait_s)

    def write(self, t: np.ndarray, angles: np.ndarray, flags: np.ndarray) -> None:
        self.outlet.push_chunk(np.concatenate([angles, flags[:, None]], axis=1).astype(np.float32), t.tolist())

    def close(self, linger_s: float = 0.5) -> None:
        if self.outlet is not None and self.outlet.have_consumers():
            time.sleep(linger_s)  # an outlet dropped at once loses what its consumers have not read yet
        self.outlet = None


# --------------------------------------------------------------------------- the live run
@dataclasses.dataclass
class LiveReport:
    """What a live run did: slots written, how many carry each flag, and each stream's delivery."""

    fs: float
    layouts: tuple[Layout, Layout]
    samples: int = 0
    flagged: dict = dataclasses.field(default_factory=dict)
    streams: tuple[StreamReport, StreamReport] | None = None
    notes: list = dataclasses.field(default_factory=list)  # the feeder's own lines (a live calibration's)

    def count(self, flags: np.ndarray) -> None:
        self.samples += len(flags)
        for name in FLAGS.names(-1):
            n = int(np.count_nonzero(flags & getattr(FLAGS, name)))
            if n:
                self.flagged[name] = self.flagged.get(name, 0) + n

    def lines(self) -> list[str]:
        """The run's summary, one line per stream and one of flags."""
        out = [f"  samples      {self.samples} at {self.fs:g} Hz"]
        for layout, rep in zip(self.layouts, self.streams or ()):
            what = layout.problem or "acc, gyr" + "".join(f", {q}" for q in ("mag", "quat") if getattr(layout, q))
            out.append(f"  {layout.stream:<12} {rep.received} received, {rep.missing} missing ({rep.stalled} in stalls), "
                       f"{rep.late} late, {rep.duplicate} duplicate, {rep.rate_flagged} off rate, "
                       f"{rep.reconnects} reconnects; channels: {what}")
        out.append("  flags        " + (", ".join(f"{k} {v}" for k, v in self.flagged.items()) or "none"))
        return out + self.notes


def resolve(name: str, timeout_s: float) -> pylsl.StreamInfo:
    """The stream named ``name`` on the network; :class:`LslError` where none appears in ``timeout_s``."""
    found = pylsl.resolve_byprop("name", name, 1, timeout_s)
    if not found:
        raise LslError(f"no LSL stream named {name!r} appeared within {timeout_s:g} s")
    return found[0]


def _inlet(info: pylsl.StreamInfo, timeout_s: float) -> tuple[pylsl.StreamInlet, pylsl.StreamInfo]:
    # LSL's clock offset is added here, not by proc_clocksync, which held back a stream's first
    # second of samples until its first estimate; the first call waits for that estimate, later
    # ones return the background updates at once
    inlet = pylsl.StreamInlet(info, max_buflen=360, recover=False)
    inlet.time_correction(timeout_s)
    return inlet, inlet.info(timeout_s)  # the full info: with the channels' metadata


def stream_rate(infos: Sequence[pylsl.StreamInfo], fs: float | None = None) -> float:
    """The grid's rate: ``fs`` where given, else the streams' declared one (:class:`LslError` where
    they declare different or irregular rates)."""
    rates = {info.name(): info.nominal_srate() for info in infos}
    if fs is not None:
        return float(fs)
    if any(r <= 0 for r in rates.values()) or len(set(rates.values())) > 1:
        raise LslError("the streams declare " + ", ".join(f"{n} {r:g} Hz" for n, r in rates.items())
                       + " (irregular or different rates: give the grid's rate, kneejax live --rate HZ)")
    return float(next(iter(rates.values())))


def run(feeder_for, thigh: str = THIGH_STREAM, shank: str = SHANK_STREAM, sinks: Sequence = (), *, fs: float | None = None,
        chunk: int = 10, stall_s: float = STALL_S, reconnect_s: float = RECONNECT_S, idle_stop_s: float | None = None,
        duration_s: float | None = None, resolve_s: float = 10.0, stop: threading.Event | None = None,
        signs: Sequence[float] = (1.0, 1.0, 1.0)) -> LiveReport:
    """Angles from the streams ``thigh`` and ``shank`` until ``stop`` is set, ``duration_s`` has
    passed, or every stream has been silent for ``idle_stop_s`` (module docstring).

    Args:
        feeder_for: ``(fs Hz, layouts, chunk sizes) -> feeder``: what turns the paired samples into
            angles, an object with ``compile()`` and ``feed(block) -> (t, angles, flags)``:
            :func:`kneejax.stream_pairing.calibrated` (a calibration given) or
            :func:`kneejax.live_calibration.calibrating` (the session's own); its ``lines()``, where
            it has them, end the report.
        thigh, shank: the streams' names.
        sinks: objects with ``open(fs)`` (called once the rate is known), ``write(t (k,), angles
            (k, 3) deg, flags (k,))`` and ``close()`` (the caller's; :class:`CsvSink`, :class:`OutletSink`).
        fs: the grid's rate, Hz (default: the streams' declared one).
        chunk: samples per estimator call where that many are ready (else one by one).
        stall_s: wall seconds of silence after which a stream is stalled.
        reconnect_s: wall seconds of silence after which a stream is looked up again.
        idle_stop_s, duration_s: when to stop (``None``: not so).
        resolve_s: how long to wait for each stream to appear.
        stop: set it (from another thread) to end the run; Ctrl-C ends it too.
        signs: factors of FE, IE, AA (:func:`kneejax.angles.knee_signs` of the knee).
    Returns:
        The :class:`LiveReport`.
    """
    names = (thigh, shank)
    infos = [resolve(name, resolve_s) for name in names]
    rate = stream_rate(infos, fs)
    opened = [_inlet(info, resolve_s) for info in infos]
    inlets = [inlet for inlet, _ in opened]
    uids = [info.uid() for _, info in opened]
    layouts = tuple(layout_of_info(info) for _, info in opened)
    pairing = Pairing(rate, layouts, stall_s=stall_s)
    estimator = feeder_for(rate, layouts, (chunk, 1))
    estimator.compile()  # before the streams are opened: a replay waits for them
    for inlet in inlets:
        inlet.open_stream(resolve_s)
    report = LiveReport(rate, layouts)
    for sink in sinks:
        sink.open(rate)
    begun, tried = time.monotonic(), [0.0, 0.0]

    def emit(block):
        if block is None:
            return
        t, angles, flags = estimator.feed(block)
        angles = angles * np.asarray(signs, angles.dtype)
        report.count(flags)
        for sink in sinks:
            sink.write(t, angles, flags)

    try:
        while not (stop is not None and stop.is_set()):
            got = False
            for i, inlet in enumerate(inlets):
                if inlet is None:  # lost: silent until found again
                    continue
                try:
                    data, stamps = inlet.pull_chunk(timeout=0.0, max_samples=4096)
                except LostError:  # its outlet is gone (the sensor's app ended)
                    inlet.close_stream()
                    inlets[i], uids[i] = None, None
                    continue
                if stamps:
                    pairing.push(i, np.asarray(stamps) + inlet.time_correction(resolve_s), data, time.monotonic())
                    got = True
            now = time.monotonic()
            emit(pairing.ready(now))
            for i in range(2):
                if pairing.silent_for(i, now) > reconnect_s and now - tried[i] > reconnect_s:
                    tried[i] = now
                    found = pylsl.resolve_byprop("name", names[i], 1, 0.05)
                    if found and found[0].uid() != uids[i]:
                        if inlets[i] is not None:
                            inlets[i].close_stream()
                        inlets[i], info = _inlet(found[0], resolve_s)
                        inlets[i].open_stream(resolve_s)
                        uids[i] = info.uid()
                        pairing.reconnected(i)
            if duration_s is not None and now - begun > duration_s:
                break
            if idle_stop_s is not None and pairing.t0 is not None and min(pairing.silent_for(i, now) for i in range(2)) > idle_stop_s:
                break
            if not got:
                time.sleep(0.001)
    except KeyboardInterrupt:  # Ctrl-C ends a run: what was received is still written
        pass
    finally:
        for inlet in inlets:
            if inlet is not None:
                inlet.close_stream()
    emit(pairing.flush())
    getattr(estimator, "finish", lambda: None)()  # an attempt of a live calibration still running
    report.streams = pairing.report
    report.notes = list(getattr(estimator, "lines", list)())
    return report


# --------------------------------------------------------------------------- replay
def replay(session: Session, thigh: str = THIGH_STREAM, shank: str = SHANK_STREAM, speed: float = 1.0,
           stall: tuple[str, float, float] | None = None, restart: tuple[str, float, float] | None = None,
           wait_s: float = 10.0, quaternions: bool = True, magnetometer: bool = True,
           stop: threading.Event | None = None, tick_s: float = 0.002, linger_s: float = 1.0) -> int:
    """Play ``session`` as two LSL streams; returns the samples pushed per stream.

    Sample ``i`` is time-stamped ``t_start + i / fs`` (the recording's own timeline, in LSL's clock)
    and pushed at wall time ``t_start + i / (fs speed)``. ``stall`` = ``(stream, start_s, length_s)``
    (``stream``: ``"thigh"``, ``"shank"`` or ``"both"``) leaves those samples of that stream out;
    ``restart`` (the same form) also closes that stream's outlet at ``start_s`` and opens a new one
    of the same name after ``length_s``, as a sensor's app that restarts. Waits up to ``wait_s``
    for a consumer of each stream before the first sample (else starts), and keeps the streams
    ``linger_s`` after the last one, for their consumers to read it.
    """
    names = (thigh, shank)
    labels_rows = [imu_channels(session, side, quaternions, magnetometer) for side in ("thigh", "shank")]
    outlets = [imu_outlet(name, labels, session.fs) for name, (labels, _) in zip(names, labels_rows)]
    index = np.arange(session.n)

    def cut(which_start_length, side):
        if which_start_length is None or which_start_length[0] not in (side, "both"):
            return np.zeros(session.n, bool)
        _, start, length = which_start_length
        return (index >= start * session.fs) & (index < (start + length) * session.fs)

    gone = np.stack([cut(stall, side) | cut(restart, side) for side in ("thigh", "shank")])
    closed = np.stack([cut(restart, side) for side in ("thigh", "shank")])
    for outlet in outlets:
        outlet.wait_for_consumers(wait_s)
    t_start, done = pylsl.local_clock(), 0
    while done < session.n and not (stop is not None and stop.is_set()):
        due = min(session.n, int((pylsl.local_clock() - t_start) * session.fs * speed) + 1)
        if due > done:
            idx = np.arange(done, due)
            stamps = t_start + idx / session.fs
            for i, (labels, rows) in enumerate(labels_rows):
                if closed[i, due - 1] and outlets[i] is not None:
                    outlets[i] = None  # the app ends: its consumers lose the stream
                elif not closed[i, due - 1] and outlets[i] is None:
                    outlets[i] = imu_outlet(names[i], labels, session.fs)  # a new outlet, a new uid
                keep = ~gone[i, idx]
                if keep.any() and outlets[i] is not None:
                    outlets[i].push_chunk(rows[idx[keep]], stamps[keep].tolist())
            done = due
        time.sleep(tick_s)
    time.sleep(linger_s)  # an outlet dropped at once loses what its consumers have not read yet
    return done
