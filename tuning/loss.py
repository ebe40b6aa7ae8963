"""The tuning loss: RMS error of FE, IE, AA against ``truth_deg`` over the trial windows.

Every trial window of every training session is cut into padded batches of windows of similar
length (:func:`prepare`; long walking bouts and short trials do not share one padding), each
window carrying its own session's calibration, so the whole training set is estimated by one
``vmap`` of :func:`kneejax.estimate_signals` over (signals, calibration) pairs per batch, all in
one compiled call. The loss is the RMS error per axis pooled over the trial proper of a
session's windows (as :func:`kneejax.evaluation.evaluate_session` scores), averaged over the three
axes and over the sessions.

What is fitted is a :class:`Tunable`, one pytree with the parametrisation that keeps everything
in range:

* the four thresholds of Eqs. 10-13 as unconstrained reals ``u``, mapped by ``tanh`` into a
  log-scale range around the paper's values, ``value = paper * SPAN ** tanh(u)`` (``u = 0`` *is*
  the paper's value): ``acc_tol``, ``tilt_max`` and ``rate_min`` within a factor :data:`SPAN`
  either side, ``1 - align_min`` too (so ``align_min`` stays in (0.9, 0.999) for ``SPAN = 10``);
* the gate temperature as ``log T`` (not fitted by default; annealed by :mod:`tuning.fit`;
  ``log T < -20`` is the hard path, temperature exactly 0);
* the stationary rate condition (``Params.still_rate_max``, an extension off in the paper's
  path) as ``u`` with ``value = 8 deg/s * SPAN ** tanh(u)`` and a 0/1 switch (a leaf, never fitted),
  and its window as ``w`` with ``window_s = 0.5 s * 4 ** tanh(w)``;
* calibration offsets shared by the population, in each session's anatomical frame (so they
  transfer between sessions whose IMUs are mounted differently): the hinge axis of each segment
  turned about the anatomical ``Y`` and ``Z`` axes (two angles per segment), and the superior axis
  turned about the hinge (one angle per segment). The axes stay unit vectors by construction
  (Rodrigues rotations). With ``shared_y`` the offset about ``Y`` is one for both segments (their
  mean), so the fit cannot set the standing knee's AA in the truth's frames, a person's alignment
  more than a lab's convention (docs/tuning.md, "One recording to learn from").
"""

from __future__ import annotations

import dataclasses
import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

import kneejax
from kneejax import units
from kneejax.api import NOT_A_HINGE_CORRECTION, with_orientation
from kneejax.batching import estimate_cohort, window_index
from kneejax.calibration import Calibration, adjust_calibration
from kneejax.corrections import AbstractCorrection, from_name, name_of
from kneejax.corrections.smoother import MIN_TIME_CONSTANT_S
from kneejax.estimator import Signals, estimate_signals
from kneejax.evaluation import bucketed, trial_mask, trial_windows
from kneejax.files import atomic_write
from kneejax.hinge_agreement import UpdateAgreement, recording_agreement
from kneejax.metrics import angle_error
from kneejax.params import knee_sign, offsets_from_json, offsets_mirrored, offsets_to_json

from .knees import KNEE_KEYS, Knee, as_knee, session_knee  # noqa: F401 (KNEE_KEYS: where the knee is read)

#: each threshold (and ``1 - align_min``) can move by this factor either side of the paper's value
SPAN = 10.0
_PAPER = kneejax.Params()
#: the paper's values in the fitted coordinates (``1 - align_min`` for Eq. 13)
_CENTRE = np.array([float(_PAPER.acc_tol), float(_PAPER.tilt_max), float(_PAPER.rate_min), 1.0 - float(_PAPER.align_min)])
#: the rate condition of the stationary case (``Params.still_rate_max``, an extension that is off
#: in the paper's path): ``value = STILL_RATE_CENTRE * SPAN ** tanh(u)``, 0.8-80 deg/s
STILL_RATE_CENTRE = float(units.deg2rad(8.0))
#: ``still_rate_max`` where the fit switches the rate condition on (near the top of its range, so
#: that it starts close to "off" but where the soft gate still has a gradient)
STILL_RATE_START = float(units.deg2rad(40.0))
#: the window of the rate condition: ``window_s = WINDOW_CENTRE * WINDOW_SPAN ** tanh(w)``, 0.125-2 s
WINDOW_CENTRE, WINDOW_SPAN = 0.5, 4.0
#: a correction variant's own settings (:meth:`kneejax.corrections.AbstractCorrection.settings`):
#: ``value = default * SMOOTHER_SPAN ** tanh(u)`` each, ``u = 0`` the variant's defaults
SMOOTHER_SPAN = 10.0
#: the most settings a variant has (the smoother's six; the ``u`` vector's length)
N_SETTINGS = 6


def _from_box(u, centre, span):
    """The fitted coordinate ``u`` as a value: ``centre * span ** tanh(u)`` (JAX; any shape)."""
    return centre * jnp.exp(jnp.log(span) * jnp.tanh(u))


def _to_box(value, centre, span) -> np.ndarray:
    """Inverse of :func:`_from_box` (NumPy), clipped into the open range (a zero value clips to
    the bottom), as float32."""
    with np.errstate(divide="ignore"):
        x = np.clip(np.log(np.asarray(value, np.float64) / centre) / np.log(span), -0.999, 0.999)
    return np.arctanh(x).astype(np.float32)


#: ``kneejax tune --offsets``: how the segments' hinge offsets are fitted (:func:`shared_y`)
OFFSETS = ("auto", "each", "shared-y")


def shared_y(choice: str, train_files) -> bool:
    """Whether the thigh and the shank share their hinge offset about ``Y`` (``Tunable.shared_y``):
    ``--offsets shared-y``, or ``auto`` on a single training recording, where a difference between
    them would be that person's standing AA, not a convention (docs/tuning.md, "One recording to
    learn from")."""
    return choice == "shared-y" or (choice == "auto" and len(train_files) == 1)


class Tunable(eqx.Module):
    """The differentiable parameters, unconstrained (see the module docstring).

    Attributes:
        thresholds: (4,) ``u`` for acc_tol, tilt_max, rate_min, align_min; 0 = the paper's values.
        log_temperature: log of the gate temperature used by the soft path.
        hinge_offsets: (2, 2) degrees; thigh / shank hinge axis turned about anatomical Y, then Z.
        superior_offsets: (2,) degrees; thigh / shank superior axis turned about the hinge.
        still_rate: ``u`` of the stationary rate condition's limit (:data:`STILL_RATE_CENTRE`
            ``* SPAN ** tanh(u)``); only used while ``still_rate_on`` is 1 (0, off, for the paper;
            a leaf, never fitted, so that on and off share one compilation).
        window: ``w`` of its window, ``window_s = WINDOW_CENTRE * WINDOW_SPAN ** tanh(w)``.
        smoother: (6,) ``u`` of the correction variant's own settings, in their order
            (:meth:`kneejax.corrections.AbstractCorrection.settings`, ``default * SMOOTHER_SPAN ** tanh(u)``);
            fitted where the variant has any (``"smoother"``, ``"tracked"``).
        correction: static; the correction variant the loss runs (``"paper"`` by default).
        shared_y: static; ``True``: the hinge offsets about ``Y`` one for both segments, the mean of
            the two rows (:meth:`hinge_offsets_deg`). Their difference is the standing knee's AA in
            the truth's frames: the person's frontal alignment (varus / valgus), which one person's
            recording cannot tell from a lab's convention.
        min_time_constant_s: static; the shortest time constant the fitted settings give the
            smoother's track, s (``kneejax tune --min-time-constant``; 0: the box alone): the walks
            are capped there (:meth:`variant`), so that the fit cannot turn the drift track into one
            that follows the hinge model sample by sample (docs/tuning.md).
        (Offsets are in degrees so that every fitted coordinate has a scale of about one.)
    """

    thresholds: Float[Array, "4"]
    log_temperature: Float[Array, ""]
    hinge_offsets: Float[Array, "2 2"]
    superior_offsets: Float[Array, "2"]
    still_rate: Float[Array, ""] = eqx.field(default_factory=lambda: jnp.zeros((), jnp.float32))
    window: Float[Array, ""] = eqx.field(default_factory=lambda: jnp.zeros((), jnp.float32))
    still_rate_on: Float[Array, ""] = eqx.field(default_factory=lambda: jnp.zeros((), jnp.float32))
    smoother: Float[Array, "6"] = eqx.field(default_factory=lambda: jnp.zeros(N_SETTINGS, jnp.float32))
    correction: str = eqx.field(default="paper", static=True)
    shared_y: bool = eqx.field(default=False, static=True)
    min_time_constant_s: float = eqx.field(default=MIN_TIME_CONSTANT_S, static=True)

    @classmethod
    def paper(cls, temperature: float = 0.1) -> Tunable:
        """The paper's thresholds and the calibration as it comes (all offsets zero)."""
        return cls(
            thresholds=jnp.zeros(4, jnp.float32),
            log_temperature=jnp.asarray(np.log(max(temperature, 1e-12)), jnp.float32),
            hinge_offsets=jnp.zeros((2, 2), jnp.float32),
            superior_offsets=jnp.zeros(2, jnp.float32),
        )

    def with_temperature(self, temperature: float) -> Tunable:
        return eqx.tree_at(lambda t: t.log_temperature, self, jnp.asarray(np.log(max(temperature, 1e-12)), jnp.float32))

    def with_still_rate(self, value: float | None = STILL_RATE_START) -> Tunable:
        """The rate condition switched on at ``value`` rad/s (``None``: off, the paper's path)."""
        if value is None:
            return eqx.tree_at(lambda t: t.still_rate_on, self, jnp.zeros((), jnp.float32))
        return eqx.tree_at(lambda t: (t.still_rate, t.still_rate_on), self,
                           (jnp.asarray(_to_box(value, STILL_RATE_CENTRE, SPAN)), jnp.ones((), jnp.float32)))

    @property
    def rate_condition_on(self) -> bool:
        """Whether the stationary rate condition is on (host value)."""
        return bool(np.asarray(self.still_rate_on) > 0.5)

    def still_rate_value(self):
        """``still_rate_max`` (rad/s; ``inf`` while the rate condition is off)."""
        value = _from_box(self.still_rate, STILL_RATE_CENTRE, SPAN)
        return jnp.where(self.still_rate_on > 0.5, value, jnp.inf)

    def window_value(self):
        """``window_s`` of the rate condition, s."""
        return _from_box(self.window, WINDOW_CENTRE, WINDOW_SPAN)

    def threshold_values(self) -> Float[Array, "4"]:
        """``(acc_tol, tilt_max, rate_min, align_min)`` in SI units (align dimensionless)."""
        v = _from_box(self.thresholds, jnp.asarray(_CENTRE, jnp.float32), SPAN)
        return v.at[3].set(1.0 - v[3])

    def variant(self, correction: str | None = None) -> AbstractCorrection:
        """The correction variant ``correction`` (default: the tunable's own) with its own settings
        from :attr:`smoother` (SI units), its time constants at least :attr:`min_time_constant_s`
        (:meth:`~kneejax.corrections.base.AbstractCorrection.with_min_time_constant`)."""
        variant = from_name(self.correction if correction is None else correction)
        own = variant.settings()
        if not own:
            return variant
        v = _from_box(self.smoother[: len(own)], jnp.asarray(settings_centre(variant)), SMOOTHER_SPAN)
        return variant.with_settings(**{k: v[i] for i, k in enumerate(own)}).with_min_time_constant(self.min_time_constant_s)

    def params(self, temperature=None, correction: str | None = None) -> kneejax.Params:
        """The :class:`kneejax.Params` these values give; ``temperature=0`` for the hard path;
        ``correction``: the variant (default: the tunable's own)."""
        acc, tilt, rate, align = self.threshold_values()
        # log T below -20 (``with_temperature(0)``) is the hard path itself: T exactly 0
        T = jnp.where(self.log_temperature < -20.0, 0.0, jnp.exp(self.log_temperature)) if temperature is None else temperature
        return kneejax.Params(acc_tol=acc, tilt_max=tilt, rate_min=rate, align_min=align, temperature=T,
                              correction=self.variant(correction), still_rate_max=self.still_rate_value(),
                              window_s=self.window_value())

    def hinge_offsets_deg(self) -> Float[Array, "2 2"]:
        """The hinge offsets applied, (thigh, shank) x (about ``Y``, about ``Z``), deg: the fitted
        ones, with :attr:`shared_y` the column about ``Y`` replaced by its mean."""
        h = self.hinge_offsets
        return h.at[:, 0].set(jnp.mean(h[:, 0])) if self.shared_y else h

    def adjust(self, calibration: Calibration, knee_sign=1.0) -> Calibration:
        """A session's calibration with the population offsets applied (works batched too);
        ``knee_sign`` -1 mirrors them for a left knee (:func:`kneejax.calibration.adjust_calibration`)."""
        return adjust_calibration(calibration, units.deg2rad(self.hinge_offsets_deg()), units.deg2rad(self.superior_offsets), knee_sign)

    @classmethod
    def from_values(cls, acc_tol, tilt_max, rate_min, align_min, temperature=0.1, hinge_offsets=None, superior_offsets=None,
                    still_rate_max=float("inf"), window_s=WINDOW_CENTRE, smoother=None, correction: str = "paper") -> Tunable:
        """Inverse of :meth:`threshold_values` (SI units), clipped into the range; an infinite
        ``still_rate_max`` leaves the rate condition off."""
        v = np.array([acc_tol, tilt_max, rate_min, 1.0 - align_min], np.float64)
        t = eqx.tree_at(
            lambda t: (t.thresholds, t.hinge_offsets, t.superior_offsets, t.window),
            cls.paper(temperature),
            (
                jnp.asarray(_to_box(v, _CENTRE, SPAN)),
                jnp.zeros((2, 2), jnp.float32) if hinge_offsets is None else jnp.asarray(hinge_offsets, jnp.float32),
                jnp.zeros(2, jnp.float32) if superior_offsets is None else jnp.asarray(superior_offsets, jnp.float32),
                jnp.asarray(_to_box(float(window_s), WINDOW_CENTRE, WINDOW_SPAN)),
            ),
        )
        if smoother is not None or correction != "paper":
            u = np.zeros(N_SETTINGS, np.float32)
            if smoother is not None:
                u[: len(smoother)] = _to_box(np.asarray(smoother, np.float64), settings_centre(from_name(correction)), SMOOTHER_SPAN)
            t = dataclasses.replace(t, smoother=jnp.asarray(u), correction=correction)
        return t.with_still_rate(float(still_rate_max)) if np.isfinite(still_rate_max) else t


def settings_centre(variant: AbstractCorrection) -> np.ndarray:
    """The default values of ``variant``'s own settings (SI units, their order), float32."""
    # the defaults are built with jnp operations, which a jit trace (the loss) would make tracers
    with jax.ensure_compile_time_eval():
        return np.array([float(v) for v in type(variant)().settings().values()], np.float32)


class WindowGroup(eqx.Module):
    """Trial windows of one padded length (see :class:`TrainingSet`).

    Attributes:
        signals: (B, L) :class:`kneejax.Signals`; padding is invalid.
        calibration: (B,) each window's session calibration (leaves with a leading axis).
        truth: (B, L, 3) ``truth_deg`` in the same layout, in kneejax's computed convention
            (right-knee angles on either leg; :meth:`~tuning.knees.Knee.truth_signs`).
        mask: (B, L) 1 inside a trial proper (the scored samples), else 0.
        session: (S, B) one-hot membership of each window in its session (all sessions of the set).
        knee_sign: (B,) +1 for a window of a right knee, -1 for a left one (the population offsets
            are a right knee's, mirrored for a left one).
    """

    signals: Signals
    calibration: Calibration
    truth: Float[Array, "B L 3"]
    mask: Float[Array, "B L"]
    session: Float[Array, "S B"]
    knee_sign: Float[Array, " B"]


class TrainingSet(eqx.Module):
    """All trial windows of a set of labelled sessions, in padded batches.

    Windows of similar length share one batch (a :class:`WindowGroup`), so a set that mixes long
    walking bouts with short trials does not pad every window to the longest: a window joins the
    group of the longest window if its length is more than half of it, else it starts a new group
    (two groups for the population of docs/tuning.md). Each group is one ``vmap``; a session's
    squared errors are pooled over all groups.

    Attributes:
        groups: the :class:`WindowGroup` batches, longest first.
        weights: (S,) each session's weight in :func:`loss` (1 as :func:`prepare` makes the set; 0
            holds a session out of the fit with the shapes, so the compiled programs, unchanged:
            :meth:`without`, :mod:`tuning.cross_validation`).
        names: static; the session sources.
    """

    groups: tuple
    weights: Float[Array, " S"]
    names: tuple = eqx.field(static=True)

    def unnamed(self) -> TrainingSet:
        """The same set without its names, as the compiled functions take it: the names are static
        (part of jit's cache key), so sets of one shape share their programs only without them."""
        return dataclasses.replace(self, names=())

    def without(self, k: int) -> TrainingSet:
        """The same set with session ``k`` held out: weight 0 in :func:`loss` (and so in the fit, its
        admissibility included), still scored in :func:`session_rms`."""
        return eqx.tree_at(lambda d: d.weights, self, self.weights.at[k].set(0.0))

    @property
    def n_sessions(self) -> int:
        return len(self.names)

    @property
    def n_windows(self) -> int:
        return sum(int(g.mask.shape[0]) for g in self.groups)

    @property
    def n_samples(self) -> int:
        return sum(int(np.asarray(g.signals.valid).sum()) for g in self.groups)


def calibrate_sessions(sessions, method: str = "auto") -> list[Calibration]:
    """Each session's own calibration (:func:`kneejax.calibrate`, ``method``)."""
    return [kneejax.calibrate(s, method) for s in sessions]


def prepare(sessions, calibrations=None, length: int | None = None, margin_s: float | None = None,
            knees=None, calibration_method: str = "auto", whole: bool = False) -> TrainingSet:
    """Cut labelled sessions into one :class:`TrainingSet` (batches of windows of similar length).

    Args:
        sessions: :class:`kneejax.Session` objects (or NPZ paths) with ``trials`` and ``truth_deg``.
        calibrations: one per session, or ``None`` to calibrate each from its own windows.
        length: one common window length for all windows (default: groups by length, each padded
            to its longest window rounded up to :data:`kneejax.evaluation.BUCKET`).
        margin_s: rest kept around each trial (default that of :func:`kneejax.evaluation.trial_windows`).
        knees: per session a :class:`~tuning.knees.Knee`, or ``"right"`` / ``"left"`` (its truth
            then signed for that knee, as ``kneejax estimate --knee`` writes it); default: what each
            session's NPZ names (:func:`~tuning.knees.session_knee`), a ``ValueError`` where it names none.
        calibration_method: of :func:`kneejax.calibrate` where ``calibrations`` is ``None``.
        whole: one window per session, the whole recording (the error still counted over its
            trials only), instead of each trial with ``margin_s`` of rest: for the corrections
            anchored where the person stands (``"standing"``, ``"tracked"``), whose information
            lies in the stands between the trials (:func:`windows_whole`).
    """
    sessions = [kneejax.load_session(s) if not isinstance(s, kneejax.Session) else s for s in sessions]
    if not sessions:
        raise ValueError("no training sessions")
    for s in sessions:
        if s.trials is None or s.truth_deg is None:
            raise ValueError(f"{s.source}: fields 'trials'/'truth_deg': needed for tuning (labelled sessions)")
    # before the calibrations: a session without a side fails fast
    knees = [session_knee(s) for s in sessions] if knees is None else [as_knee(k) for k in knees]
    if len(knees) != len(sessions):
        raise ValueError(f"{len(knees)} knees for {len(sessions)} sessions")
    if calibrations is None:
        calibrations = calibrate_sessions(sessions, calibration_method)
    signs = [k.offset_sign for k in knees]
    kw = {} if margin_s is None else {"margin_s": margin_s}
    windows = [np.array([[0, s.n]]) if whole else trial_windows(s, **kw) for s in sessions]
    # (session, window) pairs, each with its padded length
    items = [(k, j, int(w[j, 1] - w[j, 0])) for k, w in enumerate(windows) for j in range(len(w))]
    if length is not None:
        plan = [(int(length), items)]
    else:
        plan, rest = [], sorted(items, key=lambda it: -it[2])
        while rest:
            top = bucketed(rest[0][2])
            plan.append((top, [it for it in rest if 2 * it[2] > top]))
            rest = [it for it in rest if 2 * it[2] <= top]
    in_trial = [trial_mask(s) for s in sessions]
    groups = []
    for L, members in plan:
        parts, cals, truths, masks, member, side = [], [], [], [], [], []
        for k in sorted({it[0] for it in members}):
            s, w = sessions[k], windows[k][[j for kk, j, _ in members if kk == k]]
            batch, lengths = kneejax.batch_windows(s, w, length=L)
            idx = window_index(w, L)
            parts.append(batch)
            cals += [calibrations[k]] * len(w)
            truths.append((np.asarray(s.truth_deg, np.float64) * knees[k].truth_signs()).astype(np.float32)[idx])
            masks.append((in_trial[k][idx] & np.asarray(batch.valid)).astype(np.float32))
            member += [k] * len(w)
            side += [signs[k]] * len(w)
        cat = lambda *xs: jnp.concatenate(xs, axis=0)  # noqa: E731
        groups.append(WindowGroup(
            signals=jax.tree.map(cat, *parts),
            calibration=jax.tree.map(lambda *xs: jnp.stack(xs), *cals),
            truth=jnp.asarray(np.concatenate(truths)),
            mask=jnp.asarray(np.concatenate(masks)),
            session=jnp.asarray(np.eye(len(sessions), dtype=np.float32)[np.asarray(member)].T),
            knee_sign=jnp.asarray(np.asarray(side, np.float32)),
        ))
    return TrainingSet(groups=tuple(groups), weights=jnp.ones(len(sessions), jnp.float32), names=tuple(s.source for s in sessions))


def windows_whole(correction: str) -> bool:
    """Whether :func:`prepare` should take whole recordings for ``correction``: the stand-anchored
    ones (no Case 1b: :attr:`kneejax.corrections.Stationary.rotating_case`) measure the frames where the person stands, which
    a trial window with a margin of rest mostly leaves out (docs/tuning.md)."""
    return not from_name(correction).stationary.rotating_case


def update_agreements(sessions, calibrations) -> list[UpdateAgreement]:
    """Each session's :func:`kneejax.hinge_agreement.recording_agreement`: its estimate with the
    paper's correction and whether those updates agree as a hinge's do (what
    :func:`kneejax.estimate_default` asks of one recording). The sessions are estimated as a cohort
    (:func:`kneejax.batching.estimate_cohort`: one program per length bucket, not per session)."""
    sessions = [with_orientation(s) for s in sessions]
    results = estimate_cohort(sessions, list(calibrations), kneejax.Params(correction=from_name("paper")))
    return [recording_agreement(s, r) for s, r in zip(sessions, results)]


def training_correction(calibrations, agreements=(), names=None) -> str:
    """The correction to tune where none is named: what ``kneejax estimate`` runs on the training
    sessions, which ``kneejax estimate --params`` then runs. :func:`kneejax.default_correction` of
    their calibrations (``"paper"`` for the paper's, ``"tracked"`` for calibrations from ordinary
    movement); for the paper's, :data:`kneejax.api.NOT_A_HINGE_CORRECTION` where the paper's
    updates disagree on any of them (``agreements``: :func:`update_agreements`; one correction is
    tuned for all, and the paper's on a knee that is no hinge costs several degrees of IE where
    ``standing`` on a hinge costs little: docs/corrections.md). A set that mixes both kinds of
    calibration is a ``ValueError``, which names the sessions calibrated from their movement
    (``names``: one per calibration, default their indices)."""
    defaults = [kneejax.default_correction(c) for c in calibrations]
    kinds = set(defaults)
    if len(kinds) > 1:
        names = [str(k) for k in range(len(defaults))] if names is None else [str(n) for n in names]
        moved = [n for n, c in zip(names, calibrations) if float(c.movement) > 0]
        raise ValueError(f"the training sessions mix calibrations whose default corrections differ ({', '.join(sorted(kinds))}): "
                         f"{len(moved)} of {len(names)} calibrated from their movement ({', '.join(moved)}: no flexion-only "
                         "hinge_cal, or one that leaves the axes undetermined), the others from their hinge_cal; "
                         "name one with --correction")
    kind = kinds.pop()
    if kind == "paper" and not all(a.agrees for a in agreements):
        return NOT_A_HINGE_CORRECTION
    return kind


def session_rms(tunable: Tunable, data: TrainingSet, temperature=None, correction: str | None = None) -> Float[Array, "S 3"]:
    """Per-session RMS error (deg) of FE, IE, AA over the trial proper of its windows.

    ``temperature=None`` uses the tunable's own (soft path); ``0.0`` the paper's hard path.
    """
    params = tunable.params(temperature, correction)
    se_s, n_s = 0.0, 0.0
    for g in data.groups:
        cal = tunable.adjust(g.calibration, g.knee_sign)
        res = jax.vmap(estimate_signals, in_axes=(0, 0, None))(g.signals, cal, params)
        err = angle_error(jnp.stack([res.fe, res.ie, res.aa], axis=-1), g.truth)
        se = jnp.sum(g.mask[..., None] * err**2, axis=1)  # (B, 3)
        se_s = se_s + g.session @ se
        n_s = n_s + g.session @ jnp.sum(g.mask, axis=1)
    return jnp.sqrt(se_s / jnp.maximum(n_s, 1.0)[:, None] + 1e-12)


def loss(tunable: Tunable, data: TrainingSet, temperature=None, correction: str | None = None) -> Float[Array, ""]:
    """Mean over sessions (weighted by :attr:`TrainingSet.weights`) and axes of the RMS error,
    degrees (differentiable in ``tunable``)."""
    per = jnp.mean(session_rms(tunable, data, temperature, correction), axis=1)
    return jnp.sum(data.weights * per) / jnp.sum(data.weights)


#: the compiled evaluators: one value function (soft or hard path, by the temperature argument)
#: and one value-and-gradient function; the correction variant is static, the set's names are not
#: seen (:meth:`TrainingSet.unnamed`)
_evaluate = eqx.filter_jit(lambda t, data, temperature: (loss(t, data, temperature), session_rms(t, data, temperature)))
_value_and_grad = eqx.filter_jit(eqx.filter_value_and_grad(lambda t, data, temperature: loss(t, data, temperature)))


def evaluate(tunable: Tunable, data: TrainingSet, temperature) -> tuple[Float[Array, ""], Float[Array, "S 3"]]:
    """:func:`loss` and :func:`session_rms` at ``temperature`` (0: the hard path), compiled."""
    return _evaluate(tunable, data.unnamed(), temperature)


def value_and_grad(tunable: Tunable, data: TrainingSet, temperature) -> tuple[Float[Array, ""], Tunable]:
    """:func:`loss` and its gradient in ``tunable`` at ``temperature``, compiled."""
    return _value_and_grad(tunable, data.unnamed(), temperature)


def hard_rms(tunable: Tunable, data: TrainingSet) -> tuple[float, np.ndarray]:
    """Hard-path (paper's comparisons) mean RMS (:func:`loss`'s weighting) and the per-session
    (S, 3) table (every session, held out or not), host values."""
    val, per = evaluate(tunable, data, jnp.float32(0.0))
    return float(val), np.asarray(per)




# --------------------------------------------------------------------------- PARAMS.json
def tunable_to_json(tunable: Tunable, meta: dict | None = None) -> dict:
    """``PARAMS.json`` content: hard-path thresholds under ``params`` (read by
    :func:`kneejax.load_params`), the population calibration offsets under ``calibration``."""
    p = tunable.params(temperature=0.0).to_json_dict()
    out = {"params": p, "calibration": offsets_to_json(tunable.hinge_offsets_deg(), tunable.superior_offsets)}
    if meta:
        out["meta"] = meta
    return out


def tunable_from_json(d: dict, source: str = "<dict>") -> Tunable:
    """Inverse of :func:`tunable_to_json` (a file without ``calibration`` gives zero offsets)."""
    params = kneejax.Params.from_json_dict(d.get("params", d), source=source)
    hinge, sup = offsets_from_json(d.get("calibration") or {}, source)
    t = Tunable.from_values(float(params.acc_tol), float(params.tilt_max), float(params.rate_min), float(params.align_min),
                            hinge_offsets=hinge, superior_offsets=sup, still_rate_max=float(params.still_rate_max),
                            window_s=float(params.window_s), correction=name_of(params.correction),
                            smoother=[float(v) for v in params.correction.settings().values()] or None)
    floor = (d.get("meta") or {}).get("min_time_constant_s", MIN_TIME_CONSTANT_S)  # what the fit ran with
    return dataclasses.replace(t, min_time_constant_s=float(floor))


def save_tuned(path, tunable: Tunable, meta: dict | None = None) -> None:
    """Write ``PARAMS.json`` atomically."""
    text = json.dumps(tunable_to_json(tunable, meta), indent=2)
    atomic_write(path, lambda f: f.write(text + "\n"))


def load_tuned(path) -> tuple[kneejax.Params, callable]:
    """``(params, adjust)`` from a ``PARAMS.json``: hard-path :class:`kneejax.Params` and a function
    that applies the file's calibration offsets to a session's :class:`~kneejax.Calibration`::

        params, adjust = tuning.load_tuned("PARAMS.json")
        result = kneejax.estimate(session, adjust(kneejax.calibrate(session)), params)
    """
    with open(path) as f:
        d = json.load(f)
    params = kneejax.load_params(path)
    t = tunable_from_json(d, source=str(path))
    mirrored = offsets_mirrored(d.get("calibration") or {}, str(path))

    def adjust(calibration: Calibration, knee: str = "right") -> Calibration:
        return t.adjust(calibration, knee_sign(knee, mirrored))

    return params, adjust



