"""Former module ``kneejax.io``, kept so that old imports work: its names now live in
kneejax.readers (CHANGELOG.md). Importing it warns; import from the new modules instead."""

import warnings

from .readers import (
    CSV_DEFAULT_COLUMNS,
    EXTENSIONS,
    FORMATS,
    detect_format,
    load_recording,
    load_recording_dict,
    read_apdm,
    read_csv,
    read_npz,
    read_qmt_mat,
    read_recording,
    with_estimated_orientation,
)

warnings.warn("kneejax.io is deprecated: its names moved to kneejax.readers (see CHANGELOG.md)",
              DeprecationWarning, stacklevel=2)

__all__ = ['CSV_DEFAULT_COLUMNS', 'EXTENSIONS', 'FORMATS', 'detect_format', 'load_recording', 'load_recording_dict', 'read_apdm', 'read_csv', 'read_npz', 'read_qmt_mat', 'read_recording', 'with_estimated_orientation']
