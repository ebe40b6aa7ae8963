"""The padded lengths recordings are compiled at.

Every compiled function is specialised to its inputs' shapes, and a compile takes seconds where a
run takes milliseconds. So recordings are padded to a ladder of lengths,
buckets, and cut back after the call: a cohort of recordings of assorted lengths to a coarse
ladder (:func:`bucket_length`, :func:`kneejax.batching.estimate_cohort`), one recording to a fine
one (:func:`fine_bucket_length`: :func:`kneejax.estimate`, both IMUs through the orientation
filter in :func:`kneejax.orientation.estimate_pair`). A new recording then calls a program that an
earlier recording of its bucket compiled (in this process, or from the compilation cache),
instead of compiling one for its own length.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import ArrayLike, Shaped

#: samples per compiled call of :func:`kneejax.estimate`: a longer recording is processed in pieces of this
#: length (:func:`kneejax.long.estimate_long`; 17 min at 128 Hz), a larger batch of trials in groups of at most
#: this many samples (bounded memory; calls of this size also stay in the CPU's caches,
#: docs/performance.md)
PIECE = 1 << 17
#: shortest padded length of a recording (samples; 64 s at 128 Hz)
BUCKET_BASE = 1 << 13
#: ratio of consecutive padded lengths of a cohort's recordings (:func:`bucket_length`): recordings
#: of 1.5-10 min at 100-128 Hz fall into 4 buckets (4 compiled shapes), and the padding costs at
#: most half the work of a call, on average a third (the estimator runs at millions of samples per
#: second; a compilation takes seconds)
BUCKET_FACTOR = 2
#: padded lengths per doubling of one recording's length (:func:`fine_bucket_length`): its padding
#: costs at most 1/8 of a call's work, and recordings of 1.5-10 min at 100-128 Hz fall into 26
#: buckets
FINE_STEPS = 8


def bucket_length(n: int, base: int = BUCKET_BASE, factor: int = BUCKET_FACTOR) -> int:
    """The padded length of a cohort's recording of ``n`` samples: the smallest ``base * factor**k >= n``.

    Coarse, since a cohort pads each recording once and calls each bucket's program on a group of
    recordings: few buckets, few compilations."""
    length = base
    while length < n:
        length *= factor
    return length


def fine_bucket_length(n: int, base: int = BUCKET_BASE, steps: int = FINE_STEPS) -> int:
    """The padded length of one recording of ``n`` samples: ``base``, beyond it the next of
    ``steps`` evenly spaced lengths in its doubling (the next multiple of ``2**k / steps``, where
    ``2**k < n <= 2**(k+1)``), at most ``1/steps`` more samples.

    Finer than :func:`bucket_length`, since one recording's call is often repeated (a session
    estimated with several variants, a tuning loop): a few compilations more, little padding."""
    n = int(n)
    if n <= base:
        return base
    step = max(1, (1 << ((n - 1).bit_length() - 1)) // steps)
    return -(-n // step) * step


def pad_rows(x: Shaped[ArrayLike, " N *rest"], length: int, fill: bool | float | None = None) -> Shaped[np.ndarray, " L *rest"]:
    """``x`` (rows of samples along its first axis) as a host array of ``length`` rows: its own,
    then copies of its last row (``fill``: that value instead)."""
    x = np.asarray(x)
    n = x.shape[0]
    if n > length:
        raise ValueError(f"{n} samples do not fit a padded length of {length}")
    out = np.empty((length,) + x.shape[1:], x.dtype)
    out[:n] = x
    out[n:] = x[-1] if fill is None else fill
    return out
