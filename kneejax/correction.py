"""Former module ``kneejax.correction``, kept so that old imports work: its names now live in
kneejax.corrections (one variant per module), kneejax.case2 and kneejax.recurrences (CHANGELOG.md). Importing it warns; import from the new modules instead."""

import warnings

from .case2 import Case2State, case2_summary
from .corrections import aligned_correction, heading_alignment, hinge_axes_in_world
from .recurrences import ew_two_sided_mean, ew_two_sided_sums

warnings.warn("kneejax.correction is deprecated: its names moved to kneejax.corrections (see CHANGELOG.md)",
              DeprecationWarning, stacklevel=2)

__all__ = ['Case2State', 'aligned_correction', 'case2_summary', 'ew_two_sided_mean', 'ew_two_sided_sums', 'heading_alignment', 'hinge_axes_in_world']
