"""Gradient fit of a :class:`~tuning.loss.Tunable` on the soft path, kept on the hard path.

BFGS (``optimistix.BFGS``), stepped one iteration at a time from Python so that progress is
shown and the fit stops early. The gate temperature is annealed over stages (default 0.2 then
0.05): a warm soft loss first, whose gradients see thresholds far from the data, then one close
to the hard path. After every BFGS step the accepted point is also scored on the hard path (the
paper's comparisons, temperature 0), and the best hard-path point is returned -- what a user will
run. A stage ends when BFGS converges, after ``steps`` iterations, or when the hard-path loss has
not improved for ``patience`` iterations.

Evaluations are counted as the grid search counts them: one pass of the pipeline over the whole
training set, a gradient evaluation (soft path, forward and backward) and a hard-path scoring
each counting one.
"""

from __future__ import annotations

import dataclasses
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .loss import TrainingSet, Tunable, hard_rms, loss


@dataclasses.dataclass
class FitResult:
    tunable: Tunable  # best on the hard path (temperature left at the last stage's)
    hard_loss: float  # mean RMS (deg) on the training set, hard path
    initial_hard_loss: float
    n_gradient_evaluations: int
    n_hard_evaluations: int
    seconds: float
    history: list  # one dict per step: stage, temperature, step, soft, hard

    @property
    def n_evaluations(self) -> int:
        return self.n_gradient_evaluations + self.n_hard_evaluations


def _fn(diff, args):
    static, data = args
    return loss(eqx.combine(diff, static), data), None


def _filter(tunable: Tunable, fit_axes: bool, fit_superior: bool):
    spec = jax.tree.map(lambda _: False, tunable)
    return eqx.tree_at(
        lambda t: (t.thresholds, t.log_temperature, t.hinge_offsets, t.superior_offsets),
        spec,
        (True, False, bool(fit_axes), bool(fit_superior)),
    )


_OPTIONS: dict = {}
_TAGS: frozenset = frozenset()


@eqx.filter_jit
def _init(solver, diff, static, data):
    f_struct = jax.ShapeDtypeStruct((), jnp.float32)
    return solver.init(_fn, diff, (static, data), _OPTIONS, f_struct, None, _TAGS)


@eqx.filter_jit
def _step(solver, diff, state, static, data):
    diff, state, _ = solver.step(_fn, diff, (static, data), _OPTIONS, state, _TAGS)
    done, result = solver.terminate(_fn, diff, (static, data), _OPTIONS, state, _TAGS)
    return diff, state, done, state.f_info.f


def fit(
    data: TrainingSet,
    init: Tunable | None = None,
    *,
    temperatures=(0.2, 0.05),
    steps: int = 25,
    patience: int = 8,
    fit_axes: bool = True,
    fit_superior: bool = False,
    rtol: float = 1e-4,
    atol: float = 1e-4,
    verbose: bool = True,
    print_fn=print,
) -> FitResult:
    """Fit thresholds (and the population calibration offsets) to a :class:`TrainingSet`.

    Args:
        data: from :func:`tuning.prepare`.
        init: starting point (default: the paper's values, offsets zero).
        temperatures: the annealing stages (relative gate temperatures, > 0).
        steps: BFGS iterations per stage at most.
        patience: stop a stage after this many iterations without a better hard-path loss.
        fit_axes: fit the hinge-axis offsets; ``fit_superior``: also the superior-axis offsets.
        rtol, atol: BFGS convergence tolerances.
    """
    t0 = time.perf_counter()
    tunable = Tunable.paper() if init is None else init
    best_hard, _ = hard_rms(tunable, data)
    first_hard = best_hard
    best = tunable
    n_grad, n_hard = 0, 1
    history = []
    if verbose:
        print_fn(f"  start: hard-path RMS {best_hard:.3f} deg (mean over sessions and FE/IE/AA)")
    solver = optx.BFGS(rtol=rtol, atol=atol)
    for stage, T in enumerate(temperatures):
        tunable = best.with_temperature(T)
        diff, static = eqx.partition(tunable, _filter(tunable, fit_axes, fit_superior))
        state = _init(solver, diff, static, data)
        stale = 0
        for k in range(steps):
            diff, state, done, soft = _step(solver, diff, state, static, data)
            n_grad += 1
            cand = eqx.combine(diff, static)
            hard, _ = hard_rms(cand, data)
            n_hard += 1
            soft = float(soft)
            history.append({"stage": stage, "temperature": float(T), "step": k + 1, "soft": soft, "hard": hard})
            improved = np.isfinite(hard) and hard < best_hard - 1e-4
            if improved:
                best, best_hard, stale = cand, hard, 0
            else:
                stale += 1
            if verbose:
                print_fn(f"  stage {stage + 1}/{len(temperatures)} T={T:g} step {k + 1:3d}: soft {soft:.3f}  hard {hard:.3f}  best {best_hard:.3f}" + (" *" if improved else ""), flush=True)
            if bool(done) or stale >= patience:
                break
    return FitResult(
        tunable=best,
        hard_loss=best_hard,
        initial_hard_loss=first_hard,
        n_gradient_evaluations=n_grad,
        n_hard_evaluations=n_hard,
        seconds=time.perf_counter() - t0,
        history=history,
    )
