"""One XLA-level device of the estimator's hot path: computing a stage once (docs/performance.md)."""

from __future__ import annotations

import jax


def stage(fn, *args, token=None):
    """``fn(*args)``, computed by XLA once, into buffers, before its consumers run.

    XLA:CPU fuses element-wise maths into each consumer, and the estimator works on component
    tuples (``(w, x, y, z)`` as four arrays), so a stage with four outputs read by several later
    stages is otherwise recomputed per output component and per consumer (the Case 2 slerp, for
    example, once per component of Eq. 9's product). A branch is a fusion boundary, which
    ``lax.optimization_barrier`` is not on CPU: both branches are ``fn``, so the result does not
    depend on ``token``, which only has to be a traced boolean that is not batched (the pipeline's
    comes from :class:`~kneejax.params.Params`, which its ``vmap`` leaves unbatched; where it is
    batched, ``vmap`` makes the branch a select between two identical results). Differentiated,
    ``fn`` is rematerialised (``jax.checkpoint``): the backward pass keeps only the stage's
    inputs and recomputes its maths, so the residuals of the branch stay small. ``token=None``:
    plain ``fn(*args)``. The values are the same either way.
    """
    if token is None:
        return fn(*args)
    f = jax.checkpoint(fn)
    return jax.lax.cond(token, f, f, *args)


def stage_token(params) -> jax.Array:
    """The pipeline's :func:`stage` token: a traced boolean from ``params`` (its value does not matter)."""
    return params.temperature >= 0
