"""Former module ``kneejax.reproduce``, kept so that old imports work: its names now live in
kneejax.evaluation (the command is kneejax.cli.reproduce) (CHANGELOG.md). Importing it warns; import from the new modules instead."""

import warnings

from .evaluation import evaluate_session, format_tables, load_sessions, results_json, trial_windows

warnings.warn("kneejax.reproduce is deprecated: its names moved to kneejax.evaluation (see CHANGELOG.md)",
              DeprecationWarning, stacklevel=2)

__all__ = ['evaluate_session', 'format_tables', 'load_sessions', 'results_json', 'trial_windows']
