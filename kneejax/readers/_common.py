"""What the readers share: errors that name file and field, option choices, units."""

from __future__ import annotations

import numpy as np

from .. import units
from ..session import SessionError

GYR_UNITS = {"rad/s": 1.0, "deg/s": units.DEG}
ACC_UNITS = {"m/s^2": 1.0, "m/s2": 1.0, "g": units.G}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
QUAT_ORDERS = ("wxyz", "xyzw")
XYZ = ("x", "y", "z")


def err(source, field, problem) -> SessionError:
    return SessionError(f"{source}: field '{field}': {problem}")


def choice(source, field, value, allowed):
    if value not in allowed:
        raise err(source, field, f"unknown option {value!r}; choose one of {', '.join(allowed)}")
    return allowed[value] if isinstance(allowed, dict) else value


def reorder_quat(q: np.ndarray, order: str) -> np.ndarray:
    return q if order == "wxyz" else q[:, [3, 0, 1, 2]]
