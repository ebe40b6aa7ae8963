"""Fitting kneejax's thresholds and calibration offsets to labelled sessions.

The soft path of :func:`kneejax.estimate_signals` (a positive gate temperature) is differentiable
in the thresholds of Eqs. 10-13 and in the calibration; :mod:`tuning.loss` turns a set of labelled
sessions into one batched, compiled RMS-error loss, :mod:`tuning.fit` fits it by BFGS with the
temperature annealed and every step scored on the hard path, :mod:`tuning.search` is the grid /
random-search baseline, :mod:`tuning.cross_validation` asks whether what a fit learns carries
to recordings it did not see, :mod:`tuning.knees` says which knee each session is (and how its truth is
signed), and :func:`save_tuned` / :func:`load_tuned` write and read ``PARAMS.json``.
See docs/tuning.md.
"""

from .cross_validation import CrossValidation, cross_validate
from .fit import BestSoFar, FitResult, Stage, fit
from .knees import Knee, knee_in_file, session_knee
from .loss import (
    SPAN,
    TrainingSet,
    Tunable,
    adjust_calibration,
    calibrate_sessions,
    hard_rms,
    load_tuned,
    loss,
    prepare,
    save_tuned,
    session_rms,
    training_correction,
    tunable_from_json,
    tunable_to_json,
    update_agreements,
    windows_whole,
)
from .search import SearchResult, grid_search, random_search

__all__ = [
    "SPAN", "BestSoFar", "CrossValidation", "FitResult", "Knee", "SearchResult", "Stage", "TrainingSet", "Tunable", "adjust_calibration", "calibrate_sessions",
    "cross_validate", "fit", "grid_search", "hard_rms", "knee_in_file", "load_tuned", "loss", "prepare", "random_search", "save_tuned",
    "session_knee", "session_rms", "training_correction", "tunable_from_json", "tunable_to_json", "update_agreements",
    "windows_whole",
]
