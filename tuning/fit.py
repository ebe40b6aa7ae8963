"""Gradient fit of a :class:`~tuning.loss.Tunable` on the soft path, kept on the hard path.

Optionally (``screen``, the command line's default 16) a Latin hypercube of hard-path points
first, so that BFGS starts in the best basin seen. Then BFGS (``optimistix.BFGS``), stepped one
iteration at a time from Python so that progress is
shown and the fit stops early. The gate temperature is annealed over stages (default 0.2 then
0.05): a warm soft loss first, whose gradients see thresholds far from the data, then one close
to the hard path. After every BFGS step the accepted point is also scored on the hard path (the
paper's comparisons, temperature 0), and the best hard-path point is returned -- what a user will
run. A stage ends when BFGS converges, after ``steps`` iterations, or when the hard-path loss has
not improved for ``patience`` iterations.

The calibration offsets are accepted on their own as well: where a step's point is no better on
the hard path, its offsets are scored with the best point's other parameters. The angles are
smooth in the axes, so the soft path's direction for the offsets holds on the hard path, while its
direction for the thresholds often does not (a threshold the soft gate moves smoothly is a cliff
of the hard one). Accepted only jointly, the offsets never left the screened start (exactly zero)
wherever every step's thresholds were worse on the hard path, however much the offsets helped.

No point that makes one training session much worse than the start (:func:`made_worse`) becomes
the best: the loss is a mean over sessions, and a fit on a few people of two movements otherwise
buys its fall on one movement with the other (a drop landing's thresholds that break a cutting).

Evaluations are counted as the grid search counts them: one pass of the pipeline over the whole
training set, a gradient evaluation (soft path, forward and backward) and a hard-path scoring
each counting one.
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from kneejax import progress
from kneejax.corrections import from_name

from .loss import STILL_RATE_START, TrainingSet, Tunable, hard_rms, loss

#: a BFGS step's point replaces the best one only where it is better by this much, deg RMS (a
#: rejected step repeats the last point; rounding must not count as progress)
MARGIN_DEG = 1e-4
#: a point that raises one training session's RMS (the mean of FE, IE, AA) above the starting
#: point's by more than this share of it and by more than :data:`WORSE_MIN_DEG` is never the best
#: (:func:`made_worse`): the mean over sessions would otherwise buy its fall with one movement
WORSE_SHARE = 0.25
WORSE_MIN_DEG = 0.5


def made_worse(before: np.ndarray, after: np.ndarray, share: float = WORSE_SHARE, min_deg: float = WORSE_MIN_DEG) -> np.ndarray:
    """Which sessions ``after`` made worse than ``before`` (both (S, 3) RMS FE / IE / AA, deg): their
    mean over the angles rose by more than ``share`` of it and by more than ``min_deg``; (S,) bool."""
    b, a = np.mean(before, axis=1), np.mean(after, axis=1)
    return a - b > np.maximum(share * b, min_deg)


class BestSoFar(NamedTuple):
    """The best point on the hard path so far, as optimistix's best-so-far solvers keep one: its
    loss (mean RMS over sessions and FE/IE/AA, deg), the point, and the step it came from (its
    1-based index in :attr:`FitResult.history`; 0: a point scored before the first BFGS step)."""

    value: float
    params: Tunable
    step: int

    def offer(self, params: Tunable, value: float, step: int, margin: float = 0.0, admissible: bool = True) -> BestSoFar:
        """``params`` where it is ``admissible`` (:meth:`_HardPath.__call__`), its ``value`` is finite
        and below this record's by more than ``margin``, else this record."""
        better = admissible and np.isfinite(value) and value < self.value - margin
        return BestSoFar(value, params, step) if better else self


class Stage(NamedTuple):
    """How one annealing stage ended: its temperature, the BFGS steps it took, and why it stopped:
    ``"converged"`` (the solver's ``terminate``), ``"steps"``, ``"patience"``, or the message of the
    solver's :class:`optimistix.RESULTS` where a step did not succeed (a non-finite point included)."""

    temperature: float
    steps: int
    stopped: str


@dataclasses.dataclass
class FitResult:
    tunable: Tunable  # best on the hard path (temperature left at the last stage's)
    hard_loss: float  # mean RMS (deg) on the training set, hard path
    initial_hard_loss: float
    n_gradient_evaluations: int
    n_hard_evaluations: int
    seconds: float
    history: list  # one dict per step: stage, temperature, step, soft (the soft-path loss at the point
    # the step started from), hard, offsets_hard (the step's offsets with the best point's other
    # parameters, where scored; else None)
    best_step: int  # where the best point came from (BestSoFar.step)
    stages: list  # one Stage per stage run

    @property
    def n_evaluations(self) -> int:
        return self.n_gradient_evaluations + self.n_hard_evaluations


@dataclasses.dataclass
class _HardPath:
    """The hard-path loss of a point on ``data`` (:func:`tuning.hard_rms`), counting its calls. The
    first point scored (the fit's start) is the baseline of every later one's admissibility."""

    data: TrainingSet
    calls: int = 0
    baseline: np.ndarray | None = None  # (S, 3): the first point's per-session RMS

    def __call__(self, tunable: Tunable) -> tuple[float, bool]:
        """The mean RMS (deg), and whether the point is admissible: it makes no training session
        (weight above 0: a held-out one does not count) worse than the baseline (:func:`made_worse`)."""
        self.calls += 1
        value, per = hard_rms(tunable, self.data)
        if self.baseline is None:
            self.baseline = per
        trained = np.asarray(self.data.weights) > 0
        return value, not bool(np.any(made_worse(self.baseline, per)[trained]))


def _fn(diff, args):
    static, data = args
    value = loss(eqx.combine(diff, static), data)
    return value, value  # the value as aux too: the step reports it without a look into the solver's state


def with_offsets_of(best: Tunable, cand: Tunable) -> Tunable:
    """``best`` with ``cand``'s calibration offsets (hinge and superior axes) and temperature: the
    point that scores a step's offsets alone (see the module docstring)."""
    return eqx.tree_at(lambda t: (t.hinge_offsets, t.superior_offsets, t.log_temperature), best,
                       (cand.hinge_offsets, cand.superior_offsets, cand.log_temperature))


def _same_offsets(a: Tunable, b: Tunable) -> bool:
    return bool(np.array_equal(np.asarray(a.hinge_offsets), np.asarray(b.hinge_offsets))
                and np.array_equal(np.asarray(a.superior_offsets), np.asarray(b.superior_offsets)))


def _filter(tunable: Tunable, fit_axes: bool, fit_superior: bool, fit_still_rate: bool = False):
    spec = jax.tree.map(lambda _: False, tunable)
    on = bool(fit_still_rate and tunable.rate_condition_on)
    return eqx.tree_at(
        lambda t: (t.thresholds, t.log_temperature, t.hinge_offsets, t.superior_offsets, t.still_rate, t.window, t.still_rate_on,
                   t.smoother),
        spec,
        # the variant's own settings are fitted where it has any (the smoother's noise and weights)
        (True, False, bool(fit_axes), bool(fit_superior), on, on, False, bool(from_name(tunable.correction).settings())),
    )


def _stage_filter(tunable: Tunable, temperature: float, fit_axes: bool, fit_superior: bool, fit_still_rate: bool):
    """What a stage at ``temperature`` fits (an :func:`equinox.partition` filter), or ``None``: nothing."""
    if temperature > 0:
        return _filter(tunable, fit_axes, fit_superior, fit_still_rate)
    if not (fit_axes or fit_superior):
        return None
    # the hard path itself: the gates are steps (no gradient for the thresholds), but the angles
    # are smooth in the axes, so the offsets are fitted on the exact loss
    return eqx.tree_at(lambda t: t.thresholds, _filter(tunable, fit_axes, fit_superior, False), False)


@eqx.filter_jit
def _init(solver, diff, static, data):
    f_struct = jax.ShapeDtypeStruct((), jnp.float32)
    return solver.init(_fn, diff, (static, data), {}, f_struct, f_struct, frozenset())


@eqx.filter_jit
def _step(solver, diff, state, static, data):
    """One solver step: the new point and state, whether the solver terminates and its
    :class:`optimistix.RESULTS` (``nonfinite`` where the point is, as ``optimistix`` does), and the
    soft loss at the point the step started from (the step's aux)."""
    new, state, soft = solver.step(_fn, diff, (static, data), {}, state, frozenset())
    done, result = solver.terminate(_fn, new, (static, data), {}, state, frozenset())
    finite = jnp.all(jnp.asarray([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(new)]))
    return new, state, done, optx.RESULTS.where(finite, result, optx.RESULTS.nonfinite), soft


def _breaks(admissible: bool, what: str = "") -> str:
    """The progress line's mark of a point that makes a training session worse (not admissible)."""
    return "" if admissible else f" (breaks a session{what})"


def _switch_on_rate_condition(start: Tunable, best: BestSoFar, hard: _HardPath, say) -> tuple[Tunable, BestSoFar]:
    """``start`` with the stationary rate condition on at :data:`~tuning.loss.STILL_RATE_START`:
    the fit goes on from there even if it is not better yet (the soft gate needs it on to move
    it); the best hard-path point so far stays the fallback."""
    on = start.with_still_rate(STILL_RATE_START)
    value, admissible = hard(on)
    say(f"  rate condition on at {np.degrees(STILL_RATE_START):.0f} deg/s: hard-path RMS {value:.3f} deg" + _breaks(admissible))
    return on, best.offer(on, value, 0, admissible=admissible)


def _screen(start: Tunable, best: BestSoFar, hard: _HardPath, n: int, seed: int, say) -> BestSoFar:
    """``n`` points of a Latin hypercube over ``start``'s thresholds (and its rate condition's
    limit, where on) on the hard path; the best so far with the best of them."""
    rng = np.random.default_rng(seed)
    dims = 5 if start.rate_condition_on else 4
    # Latin hypercube: one point per stratum in every dimension
    x = (np.stack([rng.permutation(n) for _ in range(dims)], axis=1) + rng.uniform(size=(n, dims))) / n
    u = np.arctanh(0.75 * (2.0 * x - 1.0))
    screened = BestSoFar(np.inf, start, 0)
    for row in u:
        cand = eqx.tree_at(lambda t: t.thresholds, start, jnp.asarray(row[:4], jnp.float32))
        if dims == 5:
            cand = eqx.tree_at(lambda t: t.still_rate, cand, jnp.float32(row[4]))
        value, admissible = hard(cand)
        screened = screened.offer(cand, value, 0, admissible=admissible)
    say(f"  screen: {n} points on the hard path, best {screened.value:.3f} deg")
    return best.offer(screened.params, screened.value, 0)


def _stage(solver, start: Tunable, spec, best: BestSoFar, hard: _HardPath, data: TrainingSet, stage: int, n_stages: int,
           temperature: float, steps: int, patience: int, history: list, say) -> tuple[BestSoFar, Stage]:
    """Stage ``stage`` (0-based, of ``n_stages``): BFGS from ``start`` (at ``temperature``) on the
    parameters ``spec`` selects, one step at a time, each step's point scored on the hard path (and
    its offsets alone, where it is no better); the best so far and how the stage ended, ``history``
    extended by one entry per step."""
    diff, static = eqx.partition(start, spec)
    state = _init(solver, diff, static, data)
    stale, scored, stopped, first = 0, None, "steps", len(history)
    # the offsets are scored alone where the stage moves them with other parameters
    others = eqx.tree_at(lambda t: (t.hinge_offsets, t.superior_offsets), spec, (False, False))
    moves_offsets = (bool(spec.hinge_offsets) or bool(spec.superior_offsets)) and any(jax.tree.leaves(others))
    for k in progress.iterate(range(steps), desc=f"tune: stage {stage + 1}/{n_stages}", unit="step"):
        diff, state, done, result, soft = _step(solver, diff, state, static, data)
        cand = eqx.combine(diff, static)
        before = best
        value, admissible = hard(cand)
        best = best.offer(cand, value, len(history) + 1, MARGIN_DEG, admissible)
        offsets_hard, mark = None, " *" if best is not before else _breaks(admissible)
        # else the step's offsets alone, with the best point's other parameters; not again for a
        # rejected BFGS step, which repeats the last point
        if best is before and moves_offsets and not _same_offsets(cand, best.params) and not (
                scored is not None and _same_offsets(cand, scored)):
            scored, mixed = cand, with_offsets_of(best.params, cand)
            offsets_hard, admissible = hard(mixed)
            best = best.offer(mixed, offsets_hard, len(history) + 1, MARGIN_DEG, admissible)
            mark = " * (offsets)" if best is not before else mark + _breaks(admissible, " (offsets)")
        stale = 0 if best is not before else stale + 1
        history.append({"stage": stage, "temperature": temperature, "step": k + 1, "soft": float(soft), "hard": value,
                        "offsets_hard": offsets_hard})
        say(f"  stage {stage + 1}/{n_stages} T={temperature:g} step {k + 1:3d}: soft {float(soft):.3f}  hard {value:.3f}  "
            f"best {best.value:.3f}" + mark, flush=True)
        if bool(result != optx.RESULTS.successful):  # the solver's own verdict first, as optimistix's loop
            stopped = optx.RESULTS[result]
        elif bool(done):
            stopped = "converged"
        elif stale >= patience:
            stopped = "patience"
        if stopped != "steps":
            break
    if stopped not in ("steps", "converged", "patience"):
        say(f"  stage {stage + 1}/{n_stages}: stopped, the solver's step failed: {stopped}")
    return best, Stage(temperature, len(history) - first, stopped)


def fit(
    data: TrainingSet,
    init: Tunable | None = None,
    *,
    temperatures=(0.2, 0.05),
    steps: int = 25,
    patience: int = 8,
    fit_axes: bool = True,
    fit_superior: bool = False,
    fit_still_rate: bool = True,
    screen: int = 0,
    screen_seed: int = 0,
    rtol: float = 1e-4,
    atol: float = 1e-4,
    verbose: bool = True,
    print_fn=print,
) -> FitResult:
    """Fit thresholds (and the population calibration offsets) to a :class:`TrainingSet`.

    Args:
        data: from :func:`tuning.prepare`.
        init: starting point (default: the paper's values, offsets zero).
        temperatures: the annealing stages (relative gate temperatures). A stage at 0 fits the
            calibration offsets alone on the exact hard-path loss (the gates are steps there, so
            the thresholds have no gradient); not in the default (it overfits the offsets, see
            docs/tuning.md).
        steps: BFGS iterations per stage at most.
        patience: stop a stage after this many iterations without a better hard-path loss.
        fit_axes: fit the hinge-axis offsets; ``fit_superior``: also the superior-axis offsets.
            A step whose point is no better on the hard path has its offsets scored alone, with the
            best point's other parameters (one more hard-path evaluation; the module docstring).
        fit_still_rate: fit the stationary rate condition (``still_rate_max`` and its window
            ``window_s``). Where ``init`` has it off (the paper's path), it is switched on at
            :data:`~tuning.loss.STILL_RATE_START`, near the top of its range; both points are
            scored, and the fit starts from the switched-on one (the soft gate needs it on to
            move it) while the better of the two stays the fallback.
        screen: before the first stage, score this many points of a Latin hypercube over the
            thresholds (and the rate condition's limit) on the hard path, ``tanh(u)`` in
            (-0.75, 0.75) (factors 1/5.6 to 5.6), offsets zero; BFGS starts from the best of them
            and the starting point(s). The hard-path loss has more than one basin (Case 1b on with
            a loose Case 1a, or Case 1a only at true rest); a local fit from the paper's point finds
            the nearest. 0: no screen.
        rtol, atol: BFGS convergence tolerances.

    A stage stops where the solver's ``terminate`` says it converged, where its
    :class:`optimistix.RESULTS` is not ``successful`` (:attr:`FitResult.stages` says which), after
    ``steps``, or after ``patience`` steps without a better hard-path point; the result is the
    best hard-path point of all (:class:`BestSoFar`), whichever way the stages ended.
    """
    t0 = time.perf_counter()
    say = print_fn if verbose else (lambda *a, **k: None)
    hard = _HardPath(data)
    start = Tunable.paper() if init is None else init
    best = BestSoFar(hard(start)[0], start, 0)
    first_hard = best.value
    say(f"  start: hard-path RMS {best.value:.3f} deg (mean over sessions and FE/IE/AA)")
    if fit_still_rate and not start.rate_condition_on:
        start, best = _switch_on_rate_condition(start, best, hard, say)
    if screen > 0:
        best = _screen(start, best, hard, screen, screen_seed, say)
        # the fit starts from the best point seen (the screen's, or the starting point)
        start = best.params if (best.params.rate_condition_on or not fit_still_rate) else start
    solver = optx.BFGS(rtol=rtol, atol=atol)
    history: list = []
    stages = []
    for stage, T in enumerate(temperatures):
        point = (start if stage == 0 else best.params).with_temperature(T)
        spec = _stage_filter(point, T, fit_axes, fit_superior, fit_still_rate)
        if spec is None:
            continue
        best, ended = _stage(solver, point, spec, best, hard, data.unnamed(), stage, len(temperatures), float(T), steps, patience,
                             history, say)
        stages.append(ended)
    return FitResult(
        tunable=best.params,
        hard_loss=best.value,
        initial_hard_loss=first_hard,
        n_gradient_evaluations=len(history),
        n_hard_evaluations=hard.calls,
        seconds=time.perf_counter() - t0,
        history=history,
        best_step=best.step,
        stages=stages,
    )
