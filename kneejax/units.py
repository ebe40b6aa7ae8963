"""Units at the boundary, in one place.

Inside kneejax everything is SI: rad, rad/s, m/s^2, seconds, Hz. Degrees appear only in what users
read (CSV files, tables, plots, ``truth_deg``, the angles of a result). Every conversion between the
two goes through this module.
"""

from __future__ import annotations

import math

#: standard gravity in m/s^2; Eq. 10's ``g``
G = 9.81
DEG = math.pi / 180.0


def deg2rad(x):
    """Degrees to radians (works on floats, NumPy and JAX arrays)."""
    return x * DEG


def rad2deg(x):
    """Radians to degrees (works on floats, NumPy and JAX arrays)."""
    return x / DEG
