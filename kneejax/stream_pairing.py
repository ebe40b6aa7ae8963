"""Two sensor streams on one sample grid: the live estimator's input, from streams whose samples
arrive late, out of step, twice or not at all.

A stream transport (Lab Streaming Layer, :mod:`kneejax.lsl`) gives each IMU's samples with time
stamps, both in one clock once the transport's clock offsets are applied. The live estimator
(:class:`kneejax.live.LiveEstimator`) wants pairs of samples on a regular grid at the declared rate.
:class:`Pairing` puts every sample on the nearest slot of the grid ``t_k = t_0 + k / fs``
(``t_0``: the first time stamp seen) and hands out the slots in order, once they are final:

* a slot is final when both streams have passed it, or when the stream that has not has been
  silent (wall clock) for ``stall_s`` while the other was not: then the other stream's samples
  go on without it, :data:`STALL_GRACE_S` behind the other's newest (so that the stalled
  stream's first sample when it resumes is not raced by the other stream's of the same slot),
  the silent stream's slots flagged ``stalled`` (its samples NaN, which the estimator flags and
  keeps out of its state), so that a stalled sensor never stops the output;
* a slot without a sample of a stream is flagged ``thigh_missing`` / ``shank_missing``; a run of
  missing slots of ``stall_s`` or longer is also flagged ``stalled``;
* a sample for a slot already handed out (``late``), or for a slot that already has one
  (``duplicate``), is counted in :attr:`Pairing.report` and dropped;
* the stream's rate, the median of the last :data:`RATE_WINDOW` time-stamp differences
  (robust to gaps), more than ``rate_tolerance`` from the declared rate: ``rate`` on its samples;
* a stream whose channels cannot be read (:class:`Layout` ``problem``): ``channels`` on every
  slot, and NaN samples;
* :meth:`Pairing.reconnected`: ``reconnect`` on the stream's next sample.

Flags are the bits of :class:`kneejax.live.FLAGS`. Nothing here raises on bad data: what cannot
be used is flagged per slot and counted, so a live run goes on.

Channels (:func:`layout_of`)
----------------------------
A stream names its channels in its metadata (LSL's ``desc/channels/channel`` with ``label`` and
``unit``, the XDF meta-data convention): labels such as ``AccX`` / ``acc_x`` /
``accelerometer_x``, ``GyroX`` / ``gyr_x``, ``MagX``, ``QuatW`` ... ``QuatZ`` (scalar first, sensor
to world) are matched case- and separator-blind; units ``m/s^2`` or ``g``, ``rad/s`` or ``deg/s``
(none: SI). A stream without labels is read by its channel count: 6 (acc, gyr), 9 (+ mag), 10
(+ quat) or 13 (+ mag + quat).
"""

from __future__ import annotations

import dataclasses
import re
from collections import deque
from collections.abc import Sequence

import numpy as np

from . import units
from .live import FLAGS, Chunk, LiveEstimator, bound_step
from .orientation import OrientationParams

#: time-stamp differences of a stream's rate estimate (the median of the last ones)
RATE_WINDOW = 64
#: relative difference between a stream's measured and declared rate flagged ``rate``
RATE_TOLERANCE = 0.05
#: wall seconds of silence after which a stream counts as stalled
STALL_S = 0.5
#: while one stream is stalled, the other's slots are handed out this many seconds (of the grid)
#: behind its newest: the stalled stream, resuming, pushes its first sample at the same moment as
#: the other's of that slot, and the reader may take the other's first
STALL_GRACE_S = 0.1

#: quantity -> label prefixes it goes by (lower case, no separators)
_PREFIXES = {"acc": ("acc", "accel", "accelerometer", "acceleration"),
             "gyr": ("gyr", "gyro", "gyroscope", "angularvelocity", "angvel"),
             "mag": ("mag", "magnetometer", "magneticfield"),
             "quat": ("quat", "quaternion", "orientation")}
_AXES = {"acc": "xyz", "gyr": "xyz", "mag": "xyz", "quat": "wxyz"}
#: unit (lower case, no spaces) -> factor to SI, per quantity
_UNITS = {"acc": {"": 1.0, "m/s^2": 1.0, "m/s2": 1.0, "m/s²": 1.0, "ms-2": 1.0, "g": units.G},
          "gyr": {"": 1.0, "rad/s": 1.0, "deg/s": units.DEG, "dps": units.DEG, "degrees/s": units.DEG, "°/s": units.DEG}}
#: channel count -> quantities in that order, for a stream without channel labels
_UNLABELLED = {6: ("acc", "gyr"), 9: ("acc", "gyr", "mag"), 10: ("acc", "gyr", "quat"), 13: ("acc", "gyr", "mag", "quat")}


@dataclasses.dataclass(frozen=True)
class Layout:
    """Where a stream's quantities sit among its ``count`` channels, and their factors to SI.

    ``acc`` / ``gyr`` / ``mag``: 3 channel indices (x, y, z); ``quat``: 4 (w, x, y, z); ``None``:
    the stream has none. ``problem``: why the stream cannot be used (its slots are flagged
    ``channels``), ``None`` where it can.
    """

    stream: str
    count: int
    acc: tuple[int, ...] | None = None
    gyr: tuple[int, ...] | None = None
    mag: tuple[int, ...] | None = None
    quat: tuple[int, ...] | None = None
    acc_scale: float = 1.0
    gyr_scale: float = 1.0
    problem: str | None = None

    def read(self, rows: np.ndarray, name: str) -> np.ndarray | None:
        """Quantity ``name`` (``acc``, ``gyr``, ``mag``, ``quat``) of ``rows`` (k, count) in SI, float32."""
        idx = getattr(self, name)
        if idx is None:
            return None
        scale = {"acc": self.acc_scale, "gyr": self.gyr_scale}.get(name, 1.0)
        return (np.asarray(rows, np.float64)[:, list(idx)] * scale).astype(np.float32)


def _key(label: str) -> str:
    return re.sub(r"[\s_\-.:]", "", label.lower())


def layout_of(stream: str, count: int, labels: Sequence[str] | None = None,
              channel_units: Sequence[str] | None = None) -> Layout:
    """The :class:`Layout` of a stream of ``count`` channels named ``labels`` (with ``channel_units``;
    module docstring). Never raises: an unusable stream gets a ``problem``."""
    labels = [str(x) for x in labels] if labels else []
    if not labels:
        order = _UNLABELLED.get(count)
        if order is None:
            return Layout(stream, count, problem=f"{count} channels without labels (unlabelled streams need "
                          f"{sorted(_UNLABELLED)} channels: acc, gyr[, mag][, quat])")
        found, i = {}, 0
        for q in order:
            found[q] = tuple(range(i, i + len(_AXES[q])))
            i += len(_AXES[q])
        return Layout(stream, count, **found)
    if len(labels) != count:
        return Layout(stream, count, problem=f"{len(labels)} channel labels for {count} channels")
    keys = [_key(x) for x in labels]
    unit_of = [_key(u) if u else "" for u in (channel_units or [""] * count)]
    found: dict[str, tuple[int, ...]] = {}
    scales: dict[str, float] = {}
    for q, prefixes in _PREFIXES.items():
        idx = []
        for axis in _AXES[q]:
            hits = [i for i, k in enumerate(keys) if any(k == p + axis for p in prefixes)]
            if len(hits) > 1:
                return Layout(stream, count, problem=f"two channels for {q} {axis}: {', '.join(labels[i] for i in hits)}")
            idx += hits
        if not idx:
            continue
        if len(idx) != len(_AXES[q]):
            return Layout(stream, count, problem=f"{q} has {len(idx)} of its {len(_AXES[q])} channels")
        found[q] = tuple(idx)
        if q in _UNITS:
            got = {unit_of[i] for i in idx}
            if len(got) > 1 or next(iter(got)) not in _UNITS[q]:
                return Layout(stream, count, problem=f"{q} unit {', '.join(sorted(got))!r} (known: "
                              f"{', '.join(u for u in _UNITS[q] if u)})")
            scales[f"{q}_scale"] = _UNITS[q][next(iter(got))]
    missing = [q for q in ("acc", "gyr") if q not in found]
    if missing:
        return Layout(stream, count, problem=f"no {' or '.join(missing)} channels among {', '.join(labels)}")
    return Layout(stream, count, **found, **scales)


@dataclasses.dataclass
class StreamReport:
    """What one stream delivered: samples received, slots without one, and what was dropped or flagged."""

    received: int = 0
    missing: int = 0
    late: int = 0
    duplicate: int = 0
    stalled: int = 0
    rate_flagged: int = 0
    reconnects: int = 0


class Block:
    """Slots handed out by :meth:`Pairing.ready`: ``t`` (k,) s, ``rows`` per stream (k, count)
    (NaN where missing), ``flags`` (k,) int (:class:`kneejax.live.FLAGS` bits)."""

    def __init__(self, t, rows, flags):
        self.t, self.rows, self.flags = t, rows, flags

    def __len__(self) -> int:
        return len(self.t)


class _Stream:
    """One stream's pending samples and its state on the grid."""

    def __init__(self, layout: Layout, missing_flag: int):
        self.layout, self.missing_flag = layout, missing_flag
        self.pending: dict[int, np.ndarray] = {}
        self.newest = -1              # newest slot with a sample
        self.last_data = -1           # newest slot handed out with a sample
        self.heard: float | None = None  # wall time of the last sample
        self.stamps: deque = deque(maxlen=RATE_WINDOW + 1)
        self.reconnect = False
        self.report = StreamReport()

    def rate(self) -> float | None:
        if len(self.stamps) < 8:
            return None
        d = np.diff(np.asarray(self.stamps))
        d = d[d > 0]
        return None if not len(d) else 1.0 / float(np.median(d))


class Pairing:
    """The two streams (thigh, shank) on one grid of ``fs`` Hz (module docstring).

    Args:
        fs: the declared sample rate, Hz.
        layouts: the two streams' :class:`Layout` (thigh, shank).
        stall_s: wall seconds of silence after which a stream is stalled (its slots go on without it).
        rate_tolerance: relative rate difference flagged ``rate``.
    """

    def __init__(self, fs: float, layouts: tuple[Layout, Layout], stall_s: float = STALL_S,
                 rate_tolerance: float = RATE_TOLERANCE):
        self.fs, self.stall_s, self.rate_tolerance = float(fs), float(stall_s), float(rate_tolerance)
        self.streams = (_Stream(layouts[0], FLAGS.thigh_missing), _Stream(layouts[1], FLAGS.shank_missing))
        self.t0: float | None = None
        self.next_slot = 0
        self.started: float | None = None  # wall time of the first sample of either stream

    @property
    def report(self) -> tuple[StreamReport, StreamReport]:
        return tuple(s.report for s in self.streams)

    def push(self, which: int, stamps, rows, now: float) -> None:
        """Samples of stream ``which`` (0 thigh, 1 shank): time stamps (k,) s and rows (k, count),
        received at wall time ``now`` (s)."""
        stamps = np.asarray(stamps, np.float64).reshape(-1)
        if not len(stamps):
            return
        s = self.streams[which]
        rows = np.asarray(rows, np.float64).reshape(len(stamps), -1)
        if self.t0 is None:
            self.t0, self.started = float(stamps[0]), now
        s.heard = now
        slots = np.rint((stamps - self.t0) * self.fs).astype(np.int64)
        for slot, stamp, row in zip(slots.tolist(), stamps.tolist(), rows):
            s.report.received += 1
            s.stamps.append(stamp)
            if slot < self.next_slot:
                s.report.late += 1
            elif slot in s.pending:
                s.report.duplicate += 1
            else:
                s.pending[slot] = row
                s.newest = max(s.newest, slot)

    def reconnected(self, which: int) -> None:
        """Stream ``which`` was opened anew: its next sample handed out is flagged ``reconnect``."""
        self.streams[which].reconnect = True
        self.streams[which].report.reconnects += 1

    def silent_for(self, which: int, now: float) -> float:
        """Wall seconds since stream ``which``'s last sample (since the first of either, where it
        has sent none; 0 before any)."""
        heard = self.streams[which].heard
        heard = self.started if heard is None else heard
        return 0.0 if heard is None else now - heard

    def ready(self, now: float) -> Block | None:
        """The slots that are final at wall time ``now`` (module docstring), in order; ``None``: none."""
        if self.t0 is None:
            return None
        # a stalled stream is waited for no longer, but where both are silent neither goes ahead
        # of the other: a host too busy to read its inputs is no stalled sensor
        ahead = [s.newest for i, s in enumerate(self.streams) if self.silent_for(i, now) <= self.stall_s]
        passed = min(s.newest for s in self.streams)  # final whatever the wall clock says
        if len(ahead) == 1:  # one stream stalled: the other goes on, a little behind (STALL_GRACE_S)
            end = max(passed, ahead[0] - int(round(STALL_GRACE_S * self.fs)))
        else:
            end = min(ahead) if ahead else passed
        return self._hand_out(min(end, max(s.newest for s in self.streams)))

    def flush(self) -> Block | None:
        """Every slot up to the newest sample of either stream (at the end of a run)."""
        return None if self.t0 is None else self._hand_out(max(s.newest for s in self.streams))

    def _hand_out(self, end: int) -> Block | None:
        if end < self.next_slot:
            return None
        slots = np.arange(self.next_slot, end + 1)
        flags = np.zeros(len(slots), np.int64)
        rows = []
        for s in self.streams:
            r, f = self._rows(s, slots)
            rows.append(r)
            flags |= f
        self.next_slot = end + 1
        return Block(self.t0 + slots / self.fs, tuple(rows), flags)

    def _rows(self, s: _Stream, slots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Stream ``s``'s rows on ``slots`` (NaN where missing) and its flags there."""
        rows = np.full((len(slots), s.layout.count), np.nan)
        have = np.zeros(len(slots), bool)
        for i, slot in enumerate(slots.tolist()):
            row = s.pending.pop(slot, None)
            if row is not None:
                rows[i], have[i] = row, True
        flags = np.zeros(len(slots), np.int64)
        if s.layout.problem is not None:
            return np.full_like(rows, np.nan), flags | FLAGS.channels
        missing = ~have
        flags[missing] |= s.missing_flag
        s.report.missing += int(missing.sum())
        if missing.any():  # a missing run as long as stall_s (or one still open) is a stall
            known = np.array(sorted([s.last_data, *slots[have].tolist(), *s.pending]), np.int64)
            at = slots[missing]
            prev = known[np.searchsorted(known, at) - 1]
            after = np.searchsorted(known, at, side="right")
            nxt = np.where(after < len(known), known[np.minimum(after, len(known) - 1)], np.iinfo(np.int64).max)
            stall = (nxt - prev - 1) >= self.stall_s * self.fs
            flags[np.flatnonzero(missing)[stall]] |= FLAGS.stalled
            s.report.stalled += int(stall.sum())
        if have.any():
            s.last_data = int(slots[have][-1])
            if s.reconnect:
                flags[np.flatnonzero(have)[0]] |= FLAGS.reconnect
                s.reconnect = False
        rate = s.rate()
        if rate is not None and abs(rate / self.fs - 1.0) > self.rate_tolerance:
            flags[have] |= FLAGS.rate
            s.report.rate_flagged += int(have.sum())
        return rows, flags


# --------------------------------------------------------------------------- the estimator on the grid
def orientation_for(layouts: Sequence[Layout]) -> tuple[OrientationParams | None, bool]:
    """``(orientation, magnetometer)`` of a :class:`~kneejax.live.LiveEstimator` for streams of these
    layouts: ``(None, False)`` (the streams' quaternions) where every usable stream has them, else
    the VQF port inside (``OrientationParams()``), 9D where every usable stream has a magnetometer."""
    usable = [layout for layout in layouts if layout.problem is None] or list(layouts)
    if all(layout.quat is not None for layout in usable):
        return None, False
    return OrientationParams(), all(layout.mag is not None for layout in usable)


def estimator_for(calibration, params, fs: float, layouts: Sequence[Layout]) -> LiveEstimator:
    """The :class:`~kneejax.live.LiveEstimator` for streams of these layouts (:func:`orientation_for`)."""
    orientation, magnetometer = orientation_for(layouts)
    return LiveEstimator(calibration, params, fs=fs, orientation=orientation, magnetometer=magnetometer)


def chunk_of(block: Block, layouts: Sequence[Layout], quaternions: bool, magnetometer: bool) -> Chunk:
    """A block's samples as a :class:`~kneejax.live.Chunk` (SI units, float32; NaN where missing),
    with the streams' quaternions where ``quaternions`` and magnetometers where ``magnetometer``."""
    def field(side, q):
        if (q == "quat" and not quaternions) or (q == "mag" and not magnetometer):
            return None
        x = layouts[side].read(block.rows[side], q)
        return np.full((len(block), 4 if q == "quat" else 3), np.nan, np.float32) if x is None else x

    return Chunk(field(0, "gyr"), field(1, "gyr"), field(0, "acc"), field(1, "acc"), field(0, "quat"), field(1, "quat"),
                 field(0, "mag"), field(1, "mag"))


class StreamEstimator:
    """:class:`~kneejax.live.LiveEstimator` fed with :class:`Block` s: the state kept between them,
    each block cut into chunks of ``sizes`` (largest first; one compiled program per size, so any
    block length runs without a new compilation), through :func:`kneejax.live.bound_step`."""

    def __init__(self, live: LiveEstimator, layouts: Sequence[Layout], sizes: Sequence[int] = (10, 1)):
        if 1 not in sizes:
            raise ValueError(f"sizes must include 1 (any block length), got {tuple(sizes)}")
        self.live, self.layouts = live, tuple(layouts)
        self.sizes = tuple(sorted(set(int(n) for n in sizes), reverse=True))
        self.state = live.init()
        self._step = bound_step(live)  # the calibration compiled in: half a small chunk's dispatch

    def compile(self) -> None:
        """Compile the step of every size now (before the streams flow; the state is not touched)."""
        for size in self.sizes:
            nan = Block(np.zeros(size), tuple(np.full((size, layout.count), np.nan) for layout in self.layouts),
                        np.zeros(size, np.int64))
            np.asarray(self._step(self.state, self.chunk(nan))[1])

    def chunk(self, block: Block) -> Chunk:
        """The block's samples as the estimator reads them (:func:`chunk_of`)."""
        return chunk_of(block, self.layouts, self.live.orientation is None, self.live.magnetometer)

    def feed(self, block: Block) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(t (k,) s, angles (k, 3) deg, flags (k,))`` of a block: the estimator's flags with the
        block's stream flags."""
        chunk = self.chunk(block)
        angles, flags, at = [], [], 0
        while at < len(block):
            size = next(n for n in self.sizes if n <= len(block) - at)
            part = Chunk(*(None if x is None else x[at:at + size] for x in chunk))
            self.state, a, f = self._step(self.state, part)
            angles.append(np.asarray(a))
            flags.append(np.asarray(f))
            at += size
        return block.t, np.concatenate(angles), np.concatenate(flags).astype(np.int64) | block.flags


def calibrated(calibration, params):
    """``(fs, layouts, sizes) -> StreamEstimator`` for a given calibration and parameters: the
    ``feeder_for`` of :func:`kneejax.lsl.run` (:func:`kneejax.live_calibration.calibrating` for a
    live session's own calibration)."""
    return lambda fs, layouts, sizes: StreamEstimator(estimator_for(calibration, params, fs, layouts), layouts, sizes)
