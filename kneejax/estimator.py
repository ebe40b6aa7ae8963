"""The estimator: the paper's method as one pure, jit-compiled, vmappable function.

Read in the order of the method::

    signals, calibration, params
      -> hinge criteria (Eqs. 10-13)            kneejax.criteria
      -> corrections at updates (Eqs. 6-8)       kneejax.corrections (one variant per module)
      -> interpolation between updates (Case 2)  kneejax.case2
      -> R_AT/AS (Eq. 9) -> FE, IE, AA           kneejax.angles

:func:`estimate_signals` is the pure function (jit / vmap / grad through it) on :class:`Signals`,
a :class:`~kneejax.calibration.Calibration` and :class:`~kneejax.params.Params`, returning a
:class:`Result` pytree with a :class:`RESULTS` code. The user entry points (sessions, batches,
long recordings) are in :mod:`kneejax.api`.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from . import aot, units
from ._xla import stage, stage_token, staged
from .angles import decompose_xzy_soa, knee_rotation_soa
from .calibration import MIN_IDENTIFIABILITY, MIN_SIGN_AGREEMENT, Calibration
from .case2 import continuous_signs_soa
from .corrections import hinge_axes_in_world_soa
from .criteria import hinge_criteria
from .params import Params
from .session import Session
from .shapes import PIECE  # noqa: F401 (re-exported: the estimator's call size)
from .soa import split

SIGNAL_FIELDS = ("thigh_gyr", "shank_gyr", "thigh_acc", "shank_acc", "thigh_quat", "shank_quat")


class RESULTS(eqx.Enumeration):
    """Result codes of :func:`estimate_signals` (as ``optimistix.RESULTS``), one per recording or trial.

    Computed inside the compiled estimate (:func:`result_code`), so a vmapped batch of trials
    carries one code per trial (``result.result == RESULTS.successful`` is then an array);
    ``RESULTS[code]`` is the message of a single code. Where several apply, the first of this
    order wins: ``nonfinite``, ``ill_conditioned``, ``no_updates``, ``long_gap``. Like
    optimistix's ``throw``, :func:`kneejax.api.estimate` can raise instead (``throw=True``,
    ``RESULTS.error_if``).
    """

    successful = ""
    no_updates = (
        "the hinge criteria (Eqs. 10-13) never held: no world-frame correction could be computed, "
        "the angles are the uncorrected Eq. 5"
    )
    long_gap = (
        "the longest stretch without a hinge update exceeds Params.max_gap_s (--max-gap): the correction "
        "is interpolated over long drift"
    )
    ill_conditioned = (
        "the calibration is poorly conditioned: the movement did not identify the hinge axes "
        f"(identifiability below {MIN_IDENTIFIABILITY:g}) or their relative sign (sign agreement below "
        f"{MIN_SIGN_AGREEMENT:g}); the angles may be wrong throughout"
    )
    nonfinite = "non-finite (NaN or inf) angles: the inputs or the calibration hold non-finite values"


#: the names of :class:`RESULTS`' codes, in their order of declaration (an ``eqx.Enumeration``
#: keeps its names only in this mapping; its class attributes are resolved by the metaclass)
RESULT_NAMES = tuple(RESULTS._name_to_item)


class Signals(eqx.Module):
    """The per-sample inputs of the estimator (SI units, sensor frames), optionally batched.

    ``valid`` marks real samples; padding (``False``) never triggers an update, so unequal trials
    can share one batch.
    """

    thigh_gyr: Float[Array, "*B N 3"]
    shank_gyr: Float[Array, "*B N 3"]
    thigh_acc: Float[Array, "*B N 3"]
    shank_acc: Float[Array, "*B N 3"]
    thigh_quat: Float[Array, "*B N 4"]
    shank_quat: Float[Array, "*B N 4"]
    valid: Bool[Array, "*B N"]
    fs: Float[Array, "*B"]

    @classmethod
    def from_session(cls, session: Session, start: int | np.integer = 0, stop: int | np.integer | None = None) -> Signals:
        """The samples ``[start, stop)`` of a session with orientations (:func:`kneejax.api.with_orientation`
        gives them to one without), as float32 JAX arrays.

        Slices, not gathers: one float32 cast and one transfer per field. The whole session's
        signals are kept on the session while it lives (:meth:`Session.once`; a session is
        immutable), so estimating the same session again (other parameters, a tuning loop, a
        benchmark) converts nothing.
        """
        if start in (0, None) and (stop is None or stop >= session.n):
            return session.once("signals", lambda: cls._of(session, 0, None))
        return cls._of(session, start, stop)

    @classmethod
    def _of(cls, session: Session, start, stop) -> Signals:
        out = {k: jnp.asarray(v[start:stop]) for k, v in session_fields(session).items()}
        n = out["thigh_gyr"].shape[0]
        return cls(valid=jnp.asarray(np.ones(n, bool)), fs=jnp.asarray(np.float32(session.fs)), **out)


class Result(eqx.Module):
    """Output of :func:`estimate` (a leading trial axis on every field when batched).

    Attributes:
        fe, ie, aa: knee angles in degrees (``R_AT/AS = Rx(FE) Rz(IE) Ry(AA)``).
        case1a, case1b: Case 1a / 1b weights per sample (0/1 on the hard path).
        correction_wxyz: ``C_WT/WS`` per sample (unit quaternions, shank world -> thigh world)
            as its four components ``(w, x, y, z)``; :attr:`correction` stacks them.
        since_update: samples since the previous update (before the first: since the start).
        update_share: share of valid samples that are updates.
        longest_gap_s: longest stretch without a sample the correction used (:attr:`used`), s.
        calibration_residual: the hinge fit's RMS residual, rad/s.
        result: a :class:`RESULTS` code (one per trial when batched).
        corrected: static; False where no correction was applied (``correction="none"``, Eq. 5):
            :attr:`correction_wxyz` is then the identity, not a correction.
    """

    fe: Float[Array, "*B N"]
    ie: Float[Array, "*B N"]
    aa: Float[Array, "*B N"]
    case1a: Float[Array, "*B N"]
    case1b: Float[Array, "*B N"]
    correction_wxyz: tuple[Float[Array, "*B N"], Float[Array, "*B N"], Float[Array, "*B N"], Float[Array, "*B N"]]
    since_update: Float[Array, "*B N"]
    update_share: Float[Array, "*B"]
    longest_gap_s: Float[Array, "*B"]
    calibration_residual: Float[Array, "*B"]
    result: RESULTS
    corrected: bool = eqx.field(static=True, default=True)

    @property
    def angles(self) -> Float[Array, "*B N 3"]:
        """``[FE, IE, AA]`` in degrees, stacked (outside the compiled function, docs/performance.md)."""
        return jnp.stack([self.fe, self.ie, self.aa], axis=-1)

    @property
    def correction(self) -> Float[Array, "*B N 4"]:
        """``C_WT/WS`` per sample as unit quaternions ``(w, x, y, z)``, stacked outside the compiled
        function: a stacked output inside it makes XLA recompute the Case 2 slerp once per
        component and again for Eq. 9 (docs/performance.md)."""
        return jnp.stack(self.correction_wxyz, axis=-1)

    @property
    def update(self) -> Float[Array, "*B N"]:
        """Update weight (Case 1a or 1b)."""
        return self.case1a + self.case1b

    @property
    def used(self) -> Bool[Array, "*B N"]:
        """The samples at which the correction took a measurement (:attr:`since_update` is 0 there):
        the updates, and for the variants that weigh measurements of their own between them (the
        tracked and smoother variants' informed samples) those too. :attr:`longest_gap_s` is the
        longest stretch without one (the CSV's ``used`` column)."""
        return self.since_update < 0.5

    @property
    def status(self) -> str | np.ndarray:
        """The :attr:`result` code's name (``"successful"``, ``"long_gap"``, ..., :data:`RESULT_NAMES`):
        a ``str``, or for a batch a NumPy array of names, one per trial (``RESULTS[code]`` is the
        message of one code; the code itself prints as ``RESULTS<message>``, empty for success)."""
        names = np.asarray(RESULT_NAMES)
        hits = np.stack([np.asarray(self.result == getattr(RESULTS, k)) for k in RESULT_NAMES], axis=-1)
        out = names[np.argmax(hits, axis=-1)]
        return str(out) if out.ndim == 0 else out


class Updates(NamedTuple):
    """The per-sample outputs of the hinge criteria (Eqs. 10-13) and of Eqs. 6-8."""

    case1a: Float[Array, " N"]
    case1b: Float[Array, " N"]
    measured: tuple  # C_WT/WS at every sample (w, x, y, z), used where the update weight > 0
    thigh_quat: tuple
    shank_quat: tuple
    valid: Float[Array, " N"]

    @property
    def weight(self) -> Float[Array, " N"]:
        return self.case1a + self.case1b

    def trim(self, context: int) -> Updates:
        """Without ``context`` samples at either end (the context of a piece, :func:`kneejax.long.estimate_long`)."""
        if not context:
            return self
        cut = lambda x: x[context:-context]  # noqa: E731
        return Updates(*(tuple(map(cut, f)) if isinstance(f, tuple) else cut(f) for f in self))

    def chained(self, ref=None, variant=None) -> Updates:
        """With the measured corrections' signs chained, each in its predecessor's hemisphere
        (:func:`~kneejax.case2.continuous_signs_soa`; ``ref``: the last one before a piece;
        ``variant``: the correction variant, whose :meth:`~kneejax.corrections.base.AbstractCorrection.chain`
        is used, default the Case 2 chaining)."""
        if variant is None:
            return self._replace(measured=continuous_signs_soa(self.measured, ref))
        return self._replace(measured=variant.chain(self.measured, ref))


def measure_updates(signals: Signals, calibration: Calibration, params: Params) -> Updates:
    """Hinge criteria (Eqs. 10-13) and the correction measured at every sample (Eqs. 6-8)."""
    valid = signals.valid.astype(signals.thigh_acc.dtype)

    def criteria(s, c, params, valid):
        crit = hinge_criteria(s.thigh_acc, s.shank_acc, s.thigh_gyr, s.shank_gyr, c.a0_thigh, c.a0_shank,
                              c.n_thigh, c.n_shank, params, fs=s.fs, valid=valid, w0_thigh=c.w0_thigh,
                              w0_shank=c.w0_shank)
        return crit.case1a * valid, crit.case1b * valid

    # every step with several consumers is a stage: computed once, not in each consumer
    # (kneejax._xla); the per-sample chain runs on component tuples (w, x, y, z): nothing is
    # stacked until the outputs (stacking inside the chain makes XLA recompute it per column)
    with staged(stage_token(params)):
        case1a, case1b = stage(criteria, signals, calibration, params, valid)
        thigh_quat, shank_quat = split(signals.thigh_quat), split(signals.shank_quat)
        a, b = stage(hinge_axes_in_world_soa, thigh_quat, shank_quat, split(calibration.n_thigh), split(calibration.n_shank))
        measured = params.correction.measure(signals, calibration, params, a, b, case1a + case1b)
    return Updates(case1a, case1b, measured, thigh_quat, shank_quat, valid)


def finish(u: Updates, calibration: Calibration, params: Params, fs, border=None) -> Result:
    """Case 2 (or the variant's interpolation) between the updates, Eq. 9 and the decomposition;
    ``border``: the variant's state at the borders of a piece of a longer recording
    (:meth:`~kneejax.corrections.base.AbstractCorrection.borders`)."""
    weight = u.weight
    variant = params.correction
    with staged(stage_token(params)):
        corr, tau_p = variant.interpolate(u.measured, weight, u.valid, fs, params, border)
        if not variant.applied:  # Eq. 5: what is reported is what was applied, the identity
            one, zero = jnp.ones_like(corr[0]), jnp.zeros_like(corr[0])
            corr = (one, zero, zero, zero)
        q = stage(knee_rotation_soa, u.thigh_quat, u.shank_quat, split(calibration.q_at_t), split(calibration.q_as_s),
                  corr if variant.applied else None)
    fe, ie, aa = (units.rad2deg(x) for x in decompose_xzy_soa(q))
    n_valid = jnp.maximum(jnp.sum(u.valid), 1.0)
    share = jnp.sum(weight) / n_valid
    longest = jnp.max(tau_p * u.valid) / fs
    return Result(
        fe=fe,
        ie=ie,
        aa=aa,
        case1a=u.case1a,
        case1b=u.case1b,
        correction_wxyz=tuple(corr),
        since_update=tau_p,
        update_share=share,
        longest_gap_s=longest,
        calibration_residual=calibration.residual_rms,
        result=result_code((fe, ie, aa), u.valid, jnp.sum(weight), longest, calibration, params),
        corrected=variant.applied,
    )


def result_code(
    angles: tuple[Float[Array, " N"], Float[Array, " N"], Float[Array, " N"]],
    valid: Float[Array, " N"],
    updates: Float[Array, ""],
    longest_gap_s: Float[Array, ""],
    calibration: Calibration,
    params: Params,
) -> RESULTS:
    """The :class:`RESULTS` code of one recording (traceable: inside jit, vmapped per trial).

    Args:
        angles: FE, IE, AA per sample (any unit).
        valid: 1 for real samples, 0 for padding (padding never makes a result non-finite).
        updates: the summed update weight (Case 1a + Case 1b) over the recording.
        longest_gap_s: the longest stretch without an update, s (against ``params.max_gap_s``).
        calibration: its ``identifiability`` and ``sign_agreement`` against
            :data:`~kneejax.calibration.MIN_IDENTIFIABILITY` / :data:`~kneejax.calibration.MIN_SIGN_AGREEMENT`
            (a NaN in either counts as poorly conditioned).
        params: ``max_gap_s``, and the variant: with no correction applied (Eq. 5) neither
            ``no_updates`` nor ``long_gap`` applies.
    """
    real = valid > 0
    finite = jnp.all(jnp.stack([jnp.isfinite(a) | ~real for a in angles]))
    sound = (calibration.identifiability >= MIN_IDENTIFIABILITY) & (jnp.abs(calibration.sign_agreement) >= MIN_SIGN_AGREEMENT)
    code = RESULTS.successful
    if params.correction.applied:
        code = RESULTS.where(longest_gap_s > params.max_gap_s, RESULTS.long_gap, code)
        code = RESULTS.where(updates > 0, code, RESULTS.no_updates)
    code = RESULTS.where(sound, code, RESULTS.ill_conditioned)
    return RESULTS.where(finite, code, RESULTS.nonfinite)


def estimate_signals(signals: Signals, calibration: Calibration, params: Params) -> Result:
    """The whole per-sample pipeline for one recording (pure; jit / vmap / grad friendly)."""
    u = measure_updates(signals, calibration, params).chained(variant=params.correction)
    return finish(u, calibration, params, signals.fs)


# plain jax.jit: every leaf of Signals, Calibration and Params is an array (the variant's class and
# static fields are in Params' structure), and its dispatch is cheaper than eqx.filter_jit's; the
# command line's one recording calls a variant compiled for its compile time (aot.run_once)
estimate_one = aot.persistent_jit(estimate_signals, "estimate_one", once=aot.RUN_ONCE)
estimate_batch = aot.persistent(jax.jit(jax.vmap(estimate_signals, in_axes=(0, None, None))), "estimate_batch")


def session_fields(session: Session) -> dict[str, np.ndarray]:
    """The six signal arrays of a session as float32 host arrays; ``ValueError`` without orientations."""
    if session.thigh_quat is None or session.shank_quat is None:
        raise ValueError("the session has no orientation quaternions: kneejax.with_orientation(session) computes them")
    return {k: np.asarray(getattr(session, k), dtype=np.float32) for k in SIGNAL_FIELDS}


def take(fields: dict, idx: np.ndarray, valid: np.ndarray, fs) -> Signals:
    """:class:`Signals` of the samples ``idx`` (any shape) of host arrays, with the given mask."""
    out = {k: jnp.asarray(v[idx]) for k, v in fields.items()}
    return Signals(valid=jnp.asarray(valid), fs=jnp.broadcast_to(jnp.asarray(fs, jnp.float32), idx.shape[:-1]), **out)
