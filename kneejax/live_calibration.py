"""Calibration at the start of a live session: a stand of a few seconds, then ordinary movement,
then the angles.

Without a calibration recording (``kneejax live`` without ``--calibration``), the live session
calibrates itself from its own first seconds, as ``kneejax estimate`` calibrates a recording without
a flexion-only movement (:func:`kneejax.calibrate`, the movement calibration of
:mod:`kneejax.movement_calibration`). :class:`CalibratingEstimator` goes through three phases
(:data:`PHASES`, its ``phase``):

1. ``stand``: the samples are kept until a still stand of at least ``stand_s`` (both IMUs at
   rest, :func:`kneejax.windows.still_stretches`) has ended, the longest if there are several:
   the superior axes (Eqs. 1-2);
2. ``movement``: the samples are kept; once ``min_movement_s`` of movement (both segments turning)
   follows the stand, and then every ``attempt_every_s`` of movement, the kept samples are
   calibrated. The calibration is *sound* when it has no warning (the fit converged, the axes are
   identifiable, their relative sign decided: :meth:`kneejax.calibration.Calibration.warnings`) and
   its hinge axes moved by less than ``settle_deg`` since the previous sound-looking attempt: more
   of the same movement no longer changes them. (Their 1-sigma is no test: its fit part shrinks
   as one over the square root of the samples whatever the movement, and the rest, the axis terms
   of :data:`kneejax.uncertainty.MOVEMENT_MODEL`, no movement changes; both are reported,
   :func:`axis_sigma_deg`);
3. ``running``: the live estimator is made with that calibration, fed the kept samples (so its
   state, orientation filters and correction, is the one of a run from the first sample; their
   angles are not given again), and the angles flow from the next sample on.

Until then every sample's angles are NaN and flagged ``calibrating``
(:class:`kneejax.live.FLAGS`); :attr:`CalibratingEstimator.attempts` says what each attempt found.

The kept samples are calibrated padded to :func:`kneejax.batching.bucket_length` with a still
tail that the calibration leaves out (the movement fit's ``exclude``; no rate, so not in the
shank's stand reference either), so that an attempt compiles nothing after the first of a
length bucket (81 s at 100 Hz); where the streams give no quaternions, the padded buffer's are
kneejax's filter's (:func:`kneejax.api.with_orientation`, causal: the tail does not reach back).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from .api import calibrate
from .batching import bucket_length
from .calibration import Calibration
from .live import FLAGS, LiveEstimator
from .rotations import angle_between
from .session import validate_session
from .stream_pairing import Block, Layout, StreamEstimator, chunk_of, estimator_for, orientation_for
from .uncertainty import MOVEMENT_MODEL, prior_cov
from .windows import movement_mask, still_stretches

#: the phases of :class:`CalibratingEstimator`, in order
PHASES = ("stand", "movement", "running")
#: s of new samples between two looks at the kept ones (a stand found, an attempt due)
CHECK_EVERY_S = 0.5


@dataclasses.dataclass(frozen=True)
class LiveCalibrationOptions:
    """When a live session's own calibration is made and taken (module docstring).

    Attributes:
        stand_s: the still stand needed first, s.
        min_movement_s: movement (both segments turning) after the stand before the first attempt, s.
        attempt_every_s: movement between attempts, s.
        settle_deg: the largest change of either hinge axis between two attempts for the later
            one to be taken, deg.
        movement: keyword arguments of the movement calibration (``axes``, ``tilt``; :func:`kneejax.calibrate`).
    """

    stand_s: float = 3.0
    min_movement_s: float = 10.0
    attempt_every_s: float = 5.0
    settle_deg: float = 1.0
    movement: tuple[tuple[str, object], ...] = ()


@dataclasses.dataclass(frozen=True)
class Attempt:
    """One calibration attempt: at ``samples`` kept samples, how far the hinge axes moved since the
    previous sound-looking attempt (deg, the larger of the two; NaN for the first), their 1-sigma
    (deg; ``fit``: the part the movement tells, :func:`axis_sigma_deg`), the calibration's
    identifiability and warnings, and whether it was taken."""

    samples: int
    moved_deg: float
    sigma_deg: float
    fit_sigma_deg: float
    identifiability: float
    warnings: tuple[str, ...]
    taken: bool
    calibration: Calibration | None = None

    def line(self) -> str:
        what = "; ".join(self.warnings) if self.warnings else ("taken" if self.taken else "not settled yet")
        return (f"  calibration  at {self.samples} samples: hinge axes moved {self.moved_deg:.2f} deg, "
                f"{self.sigma_deg:.2f} deg (1 sigma; the fit's {self.fit_sigma_deg:.2f}), identifiability "
                f"{self.identifiability:.3f}: {what}")


def axis_sigma_deg(calibration: Calibration, prior: bool = True) -> float:
    """The hinge axes' 1-sigma, deg: the square root of the largest eigenvalue of ``axis_cov``
    (rad^2, the axes' displacements towards the anatomical Y and Z), or of its part that the
    movement tells (``prior=False``: without :data:`kneejax.uncertainty.MOVEMENT_MODEL`'s axis
    terms, which no movement changes)."""
    cov = np.asarray(calibration.axis_cov, np.float64)
    if not prior:
        cov = cov - prior_cov(MOVEMENT_MODEL)
    return float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(0.5 * (cov + cov.T)).max(), 0.0))))


def axis_angle_deg(a, b) -> float:
    """The angle between two axes, deg, sign ignored (a hinge axis and its negative are one axis):
    :func:`kneejax.rotations.angle_between` (exact near 0), folded at 90 deg."""
    angle = float(np.degrees(angle_between(a, b)))
    return min(angle, 180.0 - angle)


class CalibratingEstimator:
    """A live estimator that calibrates itself from the session's first seconds (module docstring);
    fed :class:`~kneejax.stream_pairing.Block` s like :class:`~kneejax.stream_pairing.StreamEstimator`.

    Args:
        fs: the grid's rate, Hz.
        layouts: the two streams' layouts (thigh, shank).
        make_live: ``calibration -> LiveEstimator`` (e.g. :func:`kneejax.stream_pairing.estimator_for`
            with the parameters).
        sizes: chunk sizes of the estimator once running.
        options: :class:`LiveCalibrationOptions`.
        say: ``None``, or called with a line as the phases go on (the stand found, each attempt).
        background: run each attempt in a thread beside the stream (live runs: the samples go on
            being read meanwhile); else within :meth:`feed`.
    """

    def __init__(self, fs: float, layouts: Sequence[Layout], make_live: Callable[[Calibration], LiveEstimator],
                 sizes: Sequence[int] = (10, 1), options: LiveCalibrationOptions | None = None,
                 say: Callable[[str], None] | None = None, background: bool = False):
        self.fs, self.layouts, self.make_live, self.sizes = float(fs), tuple(layouts), make_live, tuple(sizes)
        self.say = say
        self.options = LiveCalibrationOptions() if options is None else options
        orientation, self.magnetometer = orientation_for(self.layouts)
        self.quaternions = orientation is None
        self.kept: list[Block] = []
        self.stand: tuple[int, int] | None = None
        self.attempts: list[Attempt] = []
        self.calibration: Calibration | None = None
        self.running: StreamEstimator | None = None
        self._next_attempt = 0.0
        self._checked = 0
        # an attempt (seconds, a compilation the first time) runs beside the stream where asked,
        # so that the samples go on being read and kept meanwhile
        self._pool = ThreadPoolExecutor(max_workers=1) if background else None
        self._pending: Future | None = None

    @property
    def phase(self) -> str:
        """``"stand"``, ``"movement"`` or ``"running"`` (:data:`PHASES`)."""
        return "running" if self.running is not None else "movement" if self.stand is not None else "stand"

    def compile(self) -> None:
        """Nothing to compile before the calibration: the estimator's steps compile when it is made."""

    def feed(self, block: Block) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(t, angles (k, 3) deg, flags)`` of a block: NaN and ``calibrating`` until the calibration is taken."""
        if self.running is not None:
            return self.running.feed(block)
        self.kept.append(block)
        self._advance()
        nan = np.full((len(block), 3), np.nan, np.float32)
        bad = ~np.all([np.isfinite(x).all(axis=-1) for x in chunk_of(block, self.layouts, self.quaternions,
                                                                      self.magnetometer) if x is not None], axis=0)
        return block.t, nan, block.flags | FLAGS.calibrating | np.where(bad, FLAGS.nonfinite, 0)

    # ------------------------------------------------------------------ the phases
    def _arrays(self) -> dict[str, np.ndarray]:
        block = Block(np.concatenate([b.t for b in self.kept]), tuple(np.concatenate([b.rows[i] for b in self.kept])
                                                                       for i in range(2)), np.zeros(0, np.int64))
        c = chunk_of(block, self.layouts, self.quaternions, self.magnetometer)
        return {name: np.asarray(x) for name, x in c._asdict().items() if x is not None}

    def _advance(self) -> None:
        if self._pending is not None:
            if not self._pending.done():
                return
            outcome, self._pending = self._pending.result(), None
            self._conclude(outcome)
            if self.running is not None:
                return
        n = sum(len(b) for b in self.kept)
        if n - self._checked < CHECK_EVERY_S * self.fs:  # the kept samples are looked at twice a second
            return
        self._checked = n
        d = self._arrays()
        finite = np.all([np.isfinite(x).all(axis=-1) for x in d.values()], axis=0)
        clean = {k: np.nan_to_num(v) for k, v in d.items()}  # a bad sample reads as neither still nor moving
        if self.stand is None:
            # a stand counts once it has ended (the whole of it, not its first stand_s), the longest
            ended = [(a, b) for a, b in still_stretches(clean, self.fs, min_s=self.options.stand_s)
                     if finite[a:b].all() and b < n - CHECK_EVERY_S * self.fs]
            if ended:
                self.stand = max(ended, key=lambda w: w[1] - w[0])
                self._say(f"  calibration  stand found at {self.stand[0] / self.fs:.1f}-{self.stand[1] / self.fs:.1f} s; "
                          "now ordinary movement")
            return
        moving = movement_mask(clean, self.fs) & finite
        moved = int(moving[self.stand[1]:].sum()) / self.fs
        due = max(self.options.min_movement_s, self._next_attempt)
        if moved >= due:
            self._next_attempt = moved + self.options.attempt_every_s
            kept = list(self.kept)
            if self._pool is None:
                self._conclude(self._attempt(d, n, finite, kept))
            else:
                self._pending = self._pool.submit(self._attempt, d, n, finite, kept)

    def _attempt(self, d: dict[str, np.ndarray], n: int, finite: np.ndarray, kept: list[Block]):
        """One attempt on the ``n`` kept samples ``d``: ``(Attempt, StreamEstimator fed ``kept`` or
        None)``; reads no state that :meth:`feed` changes (it may run in the background)."""
        try:
            cal = calibrate_kept(d, self.fs, self.stand, finite, dict(self.options.movement))
        except ValueError as e:  # too little movement, a stand the validation refuses: try again later
            return Attempt(n, *[float("nan")] * 4, (str(e),), False), None
        warnings = tuple(cal.warnings())
        last = next((a.calibration for a in reversed(self.attempts) if not a.warnings), None)
        moved = float("nan") if last is None else max(axis_angle_deg(getattr(cal, k), getattr(last, k))
                                                        for k in ("n_thigh", "n_shank"))
        taken = not warnings and moved <= self.options.settle_deg  # NaN (no previous): not taken
        attempt = Attempt(n, moved, axis_sigma_deg(cal), axis_sigma_deg(cal, prior=False), float(cal.identifiability),
                          warnings, taken, cal)
        if not taken:
            return attempt, None
        running = StreamEstimator(self.make_live(cal), self.layouts, self.sizes)
        for block in kept:  # its state as from the first sample; these angles were given as NaN
            running.feed(block)
        return attempt, running

    def _conclude(self, outcome) -> None:
        attempt, running = outcome
        self.attempts.append(attempt)
        self._say(attempt.line())
        if running is not None:
            fed = sum(len(b) for b in self.kept) - attempt.samples  # samples kept while the attempt ran
            rest, at = [], 0
            for block in self.kept:
                if at >= attempt.samples:
                    rest.append(block)
                at += len(block)
            for block in rest:
                running.feed(block)
            self.calibration, self.running, self.kept = attempt.calibration, running, []
            self._say(f"  calibration  taken: the angles flow from {(attempt.samples + fed) / self.fs:.1f} s")

    def finish(self) -> None:
        """At the end of a run: wait for an attempt still running, so that the summary has it."""
        if self._pending is not None:
            outcome, self._pending = self._pending.result(), None
            self._conclude(outcome)

    def _say(self, line: str) -> None:
        if self.say is not None:
            self.say(line)

    def lines(self) -> list[str]:
        """The phase reached and every attempt, for the run's summary."""
        return [f"  calibration  phase {self.phase}"] + [a.line() for a in self.attempts]


def calibrating(method: Callable[[Calibration], tuple], options: LiveCalibrationOptions | None = None,
                say: Callable[[str], None] | None = None):
    """``(fs, layouts, sizes) -> CalibratingEstimator``: the ``feeder_for`` of
    :func:`kneejax.lsl.run` for a live session's own calibration; ``method(calibration) ->
    (calibration, params)``: what is estimated with once a calibration is taken (a tuned
    convention's offsets applied, the correction chosen for it, as ``kneejax estimate`` does)."""
    return lambda fs, layouts, sizes: CalibratingEstimator(
        fs, layouts, lambda cal: estimator_for(*method(cal), fs, layouts), sizes, options, say, background=True)


def calibrate_kept(d: dict[str, np.ndarray], fs: float, stand: tuple[int, int], finite: np.ndarray,
                   movement: dict) -> Calibration:
    """The movement calibration of the kept samples ``d`` (SI arrays of the session's fields) with
    the still ``stand``, padded to :func:`kneejax.batching.bucket_length` by a still tail that it
    leaves out, like the non-finite samples (module docstring)."""
    n = len(d["thigh_gyr"])
    m = bucket_length(n)
    fields = {}
    for name, x in d.items():
        x = np.asarray(x, np.float64)
        x = np.where(finite[:, None], x, x[np.flatnonzero(finite)[-1]])  # a bad sample: the last good one, left out
        last = x[np.flatnonzero(finite)[-1]]
        tail = np.zeros_like(last) if name.endswith("gyr") else last
        fields[name] = np.concatenate([x, np.broadcast_to(tail, (m - n,) + x.shape[1:])])
    gone = np.ones(m, bool)
    gone[:n] = ~finite
    session = validate_session({"fs": fs, **fields, "still": np.asarray(stand)}, source="live session")
    return calibrate(session, "movement", exclude=gone, **movement)
