"""Leave-one-recording-out cross-validation of a fit: is there a convention to learn?

A fit on a lab's labelled recordings learns what they share (the offsets between kneejax's frames
and the lab's, docs/tuning.md) and what each person has of their own (a femur turned its own way,
a landmark placed a few degrees off). Its training error cannot tell the two apart; a recording it
did not see can. :func:`cross_validate` fits once per training recording with that recording held
out (:meth:`~tuning.loss.TrainingSet.without`: weight 0, the same shapes, so every fold runs the
programs the full fit compiled) and scores it with the starting point (the defaults) and with the
fold's fit. :attr:`CrossValidation.learns` says whether the held-out recordings gained;
``kneejax tune --cross-validate guard`` writes the defaults where they did not.
"""

from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np
from jaxtyping import Float

from .fit import fit
from .loss import TrainingSet, Tunable, hard_rms


def relative_change(before, after) -> np.ndarray:
    """The change of the RMS (the mean of FE, IE, AA over the last axis of the (..., 3) figures,
    deg) from ``before`` to ``after``, a share of ``before``'s (-0.2: 20% smaller)."""
    b = np.mean(before, axis=-1)
    return (np.mean(after, axis=-1) - b) / b


class CrossValidation(NamedTuple):
    """Each training recording scored by the fit that did not see it.

    Attributes:
        names: the recordings (:attr:`TrainingSet.names`).
        defaults: (S, 3) each recording's RMS error FE / IE / AA, deg, with the fits' starting point.
        held_out: (S, 3) the same with the fit on the other recordings.
        tunables: the S folds' fitted points.
    """

    names: tuple
    defaults: Float[np.ndarray, "S 3"]
    held_out: Float[np.ndarray, "S 3"]
    tunables: tuple

    @property
    def change(self) -> Float[np.ndarray, " S"]:
        """Each recording's held-out change of its RMS (the mean of FE, IE, AA), a share of its
        defaults' (-0.2: 20% smaller)."""
        return relative_change(self.defaults, self.held_out)

    @property
    def gain(self) -> float:
        """The mean of :attr:`change` over the recordings: below 0, the fits carried to the
        recordings they did not see made them better on the whole."""
        return float(np.mean(self.change))

    @property
    def n_better(self) -> int:
        """How many recordings the fit that did not see them made better."""
        return int(np.sum(self.change < 0))

    @property
    def learns(self) -> bool:
        """Whether there is a convention to learn: the held-out recordings gained on the whole
        (:attr:`gain` below 0) and most of them gained (:attr:`n_better` over half). What the
        people share carries to most of them; a gain of one recording alone, or the whole's
        carried by one, is what five people's folds give by chance where they share little."""
        return self.gain < 0 and 2 * self.n_better > len(self.names)


def cross_validate(data: TrainingSet, init: Tunable, say=None, **fit_options) -> CrossValidation:
    """Fit ``data`` once per session with that session held out, and score it.

    Args:
        data: the training set (:func:`tuning.prepare`), at least two sessions.
        init: the fits' starting point (the defaults the held-out sessions are compared with).
        say: called with one line per fold (``None``: silent).
        fit_options: :func:`tuning.fit`'s keywords, as for the full fit (``verbose`` is off).

    Returns:
        :class:`CrossValidation`.
    """
    if data.n_sessions < 2:
        raise ValueError(f"cross-validation needs at least 2 training recordings, got {data.n_sessions}")
    defaults = hard_rms(init, data)[1]
    held, tunables = [], []
    for k, name in enumerate(data.names):
        res = fit(data.without(k), init, verbose=False, **fit_options)
        per = hard_rms(res.tunable, data)[1][k]
        held.append(per)
        tunables.append(res.tunable)
        if say is not None:
            before, after = (" / ".join(f"{x:.2f}" for x in v) for v in (defaults[k], per))
            say(f"  held out {os.path.basename(str(name))}: {before} -> {after} deg "
                f"({100 * relative_change(defaults[k], per):+.0f}%; the fit on the other {data.n_sessions - 1}, {res.seconds:.0f} s)")
    return CrossValidation(names=data.names, defaults=np.asarray(defaults), held_out=np.asarray(held), tunables=tuple(tunables))
