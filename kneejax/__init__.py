"""kneejax: 3D knee rotations (FE, IE, AA) from two IMUs, after Vitali et al. 2017 (Sensors 17:1970).

The paper's method as one jit-compiled, vmappable JAX pipeline::

    import kneejax
    session = kneejax.load_session("session.npz")
    calibration = kneejax.calibrate(session)
    result = kneejax.estimate(session, calibration)   # result.angles: (N, 3) degrees [FE, IE, AA]

Conventions (quaternions scalar-first, sensor -> world; SI units inside, degrees at the boundary)
are in ``docs/CONVENTIONS.md``.

``import kneejax`` imports nothing heavy: each public name below is imported from its module on
first use (module ``__getattr__``), so a command line or a script that needs only part of the
package does not pay for JAX, equinox and optimistix until it computes (docs/performance.md).
"""

from __future__ import annotations

import importlib
import importlib.util

from ._version import __version__ as __version__

#: public name -> the module that defines it
_NAMES = {
    "calibrate": "api",
    "default_correction": "api",
    "estimate": "api",
    "estimate_default": "api",
    "for_knee": "api",
    "with_orientation": "api",
    "batch_windows": "batching",
    "estimate_cohort": "batching",
    "Calibration": "calibration",
    "with_own_stand": "calibration",
    "HingeCriteria": "criteria",
    "gate": "criteria",
    "hinge_criteria": "criteria",
    "RESULTS": "estimator",
    "Result": "estimator",
    "Signals": "estimator",
    "estimate_signals": "estimator",
    "anatomical_frame": "frames",
    "superior_axis": "frames",
    "HingeFit": "hinge_fit",
    "fit_hinge_axes": "hinge_fit",
    "estimate_long": "long",
    "OrientationParams": "orientation",
    "OrientationResult": "orientation",
    "estimate_orientation": "orientation",
    "orientation_errors": "orientation",
    "validate_imu": "orientation",
    "Params": "params",
    "load_params": "params",
    "Session": "session",
    "SessionError": "session",
    "load_session": "session",
    "validate_session": "session",
    "load_recording": "readers",
    "read_recording": "readers",
    "fill_windows": "windows",
}
#: submodules reachable as attributes (``kneejax.readers``, ``kneejax.windows``)
_SUBMODULES = ("readers", "windows")

__all__ = sorted([*_NAMES, *_SUBMODULES])


def __getattr__(name: str):
    if name in _NAMES:
        value = getattr(importlib.import_module(f".{_NAMES[name]}", __name__), name)
    elif name in _SUBMODULES or (not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}") is not None):
        value = importlib.import_module(f".{name}", __name__)  # any submodule, as an eager import made them
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value  # later lookups are plain attribute reads
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
