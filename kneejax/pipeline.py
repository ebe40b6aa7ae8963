"""Former module ``kneejax.pipeline``, kept so that old imports work: its names now live in
kneejax.api, kneejax.estimator, kneejax.batching and kneejax.long (CHANGELOG.md). Importing it warns; import from the new modules instead."""

import warnings

from .api import calibrate, estimate, with_orientation
from .batching import PIECE, batch_windows
from .estimator import RESULTS, Result, Signals, estimate_signals
from .long import context_samples, estimate_long

warnings.warn("kneejax.pipeline is deprecated: its names moved to kneejax.api, kneejax.estimator, kneejax.batching and kneejax.long (see CHANGELOG.md)",
              DeprecationWarning, stacklevel=2)

__all__ = ['PIECE', 'RESULTS', 'Result', 'Signals', 'batch_windows', 'calibrate', 'context_samples', 'estimate', 'estimate_long', 'estimate_signals', 'with_orientation']
