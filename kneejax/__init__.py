"""kneejax: 3D knee rotations (FE, IE, AA) from two IMUs, after Vitali et al. 2017 (Sensors 17:1970).

The paper's method as one jit-compiled, vmappable JAX pipeline::

    import kneejax
    session = kneejax.load_session("session.npz")
    calibration = kneejax.calibrate(session)
    result = kneejax.estimate(session, calibration)   # result.angles: (N, 3) degrees [FE, IE, AA]

Conventions (quaternions scalar-first, sensor -> world; SI units inside, degrees at the boundary)
are in ``docs/CONVENTIONS.md``.
"""

from .api import calibrate, estimate, for_knee, with_orientation
from .batching import batch_windows
from .calibration import Calibration
from .criteria import HingeCriteria, gate, hinge_criteria
from .estimator import RESULTS, Result, Signals, estimate_signals
from .frames import anatomical_frame, superior_axis
from .hinge_fit import HingeFit, fit_hinge_axes
from .long import estimate_long
from .orientation import OrientationParams, OrientationResult, estimate_orientation, orientation_errors, validate_imu
from .params import Params, load_params
from .session import Session, SessionError, load_session, validate_session
from . import readers, windows  # readers (kneejax.readers), automatic calibration windows
from .readers import load_recording, read_recording
from .windows import fill_windows

__version__ = "0.1.0"

__all__ = [
    "Calibration",
    "HingeCriteria",
    "HingeFit",
    "OrientationParams",
    "OrientationResult",
    "Params",
    "RESULTS",
    "Result",
    "Session",
    "SessionError",
    "Signals",
    "anatomical_frame",
    "batch_windows",
    "calibrate",
    "estimate",
    "estimate_long",
    "estimate_orientation",
    "estimate_signals",
    "fill_windows",
    "fit_hinge_axes",
    "for_knee",
    "gate",
    "hinge_criteria",
    "load_params",
    "load_recording",
    "load_session",
    "read_recording",
    "readers",
    "windows",
    "orientation_errors",
    "superior_axis",
    "validate_imu",
    "validate_session",
    "with_orientation",
]
