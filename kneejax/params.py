"""The estimator's parameters as one pytree.

Thresholds of the hinge criteria (Eqs. 10-13) with the paper's values as defaults, the gate
temperature that selects the hard (paper) or soft (differentiable) path, and the correction
variant. Every numeric field is a JAX leaf, so ``jit``, ``vmap`` and ``grad`` see through a
``Params``; the correction variant is a static field (changing it compiles a new function).
"""

from __future__ import annotations

import json
import math
import os

import equinox as eqx
import numpy as np
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import units
from .calibration import Calibration, adjust_calibration
from .corrections import CORRECTIONS, PRESETS

#: the stationary-case rate limit that ``correction="robust"`` uses where ``still_rate_max`` is
#: left at ``inf`` (rad/s; applied to the window-averaged rate, see :mod:`kneejax.criteria`)
ROBUST_STILL_RATE = float(units.deg2rad(8.0))


def _f(x) -> Float[Array, ""]:
    return jnp.asarray(x, dtype=jnp.float32)


class Params(eqx.Module):
    """Hinge-criteria thresholds (SI units) and the gate temperature.

    Attributes:
        acc_tol: Eq. 10, tolerance on ``| |a| - g |`` as a fraction of ``g`` (paper: 0.02).
        tilt_max: Eq. 11, largest mean tilt from the still-period acceleration, rad (paper: 3 deg).
        rate_min: Eq. 12, smallest angular rate of both segments, rad/s (paper: 30 deg/s).
        align_min: Eq. 13, smallest mean ``|w . n| / |w|`` (paper: 0.99).
        temperature: gate temperature. 0 gives the paper's hard comparisons; > 0 replaces each
            comparison ``value <= threshold`` by ``sigmoid((threshold - value) / (temperature * scale))``
            with ``scale`` the threshold itself, so the temperature is relative and dimensionless.
        still_rate_max: extension of Eqs. 10-11 (off by default, ``inf``): Case 1a also needs the
            relative turn of the segments about the vertical (their superior axes),
            ``|w_T . z_T - w_S . z_S|``, averaged over about ``2 * window_s``, at most this, rad/s. ``correction="robust"`` uses ``ROBUST_STILL_RATE`` while it is
            ``inf``.
        window_s: time constant of the exponential window (each side) of the ``"windowed"`` and
            ``"robust"`` corrections and of the rate condition, s.
        correction: static; ``"paper"`` (Eqs. 6-8 after aligning the headings, with Case 2
            interpolation), ``"absolute"`` (Eqs. 6-8 literally), ``"heading"`` (heading only),
            ``"windowed"`` (heading and tilt fitted over a window of updates), ``"robust"``
            (the paper's correction plus the stationary rate condition) or ``"none"`` (Eq. 5). See
            :mod:`kneejax.corrections` and ``docs/corrections.md``.
    """

    acc_tol: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.02), converter=_f)
    tilt_max: Float[Array, ""] = eqx.field(default_factory=lambda: _f(units.deg2rad(3.0)), converter=_f)
    rate_min: Float[Array, ""] = eqx.field(default_factory=lambda: _f(units.deg2rad(30.0)), converter=_f)
    align_min: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.99), converter=_f)
    temperature: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.0), converter=_f)
    still_rate_max: Float[Array, ""] = eqx.field(default_factory=lambda: _f(float("inf")), converter=_f)
    window_s: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.5), converter=_f)
    correction: str = eqx.field(default="paper", static=True)

    @property
    def still_rate_limit(self) -> Float[Array, ""]:
        """The stationary rate condition's limit, rad/s: ``still_rate_max``, or for a preset that
        switches the condition on (``"robust"``) :data:`ROBUST_STILL_RATE` where that is ``inf``."""
        if self.correction in PRESETS:
            return jnp.where(jnp.isinf(self.still_rate_max), ROBUST_STILL_RATE, self.still_rate_max)
        return self.still_rate_max

    def __check_init__(self):
        if self.correction not in CORRECTIONS:
            raise ValueError(f"Params.correction must be one of {CORRECTIONS}, got {self.correction!r}")

    # -- user-facing (degrees) serialisation -------------------------------------------------
    def to_json_dict(self) -> dict:
        """Human-readable form: angles in degrees, rates in deg/s."""
        return {
            "acc_tol_g": float(self.acc_tol),
            "tilt_max_deg": float(units.rad2deg(self.tilt_max)),
            "rate_min_dps": float(units.rad2deg(self.rate_min)),
            "align_min": float(self.align_min),
            "temperature": float(self.temperature),
            "still_rate_max_dps": float(units.rad2deg(self.still_rate_max)),
            "window_s": float(self.window_s),
            "correction": self.correction,
        }

    @classmethod
    def from_json_dict(cls, d: dict, source: str = "<dict>") -> "Params":
        """Inverse of :meth:`to_json_dict`; every problem is a ``ValueError`` naming ``source`` and the key."""
        known = {"acc_tol_g", "tilt_max_deg", "rate_min_dps", "align_min", "temperature", "correction",
                 "still_rate_max_dps", "window_s"}
        if not isinstance(d, dict):
            raise ValueError(f"{source}: parameters must be a JSON object, got {type(d).__name__}")
        unknown = set(d) - known - {"calibration", "meta"}
        if unknown:
            raise ValueError(f"{source}: unknown parameter(s) {sorted(map(str, unknown))}; known: {sorted(known)}")
        correction = d.get("correction", "paper")
        if correction not in CORRECTIONS:
            raise ValueError(f"{source}: parameter correction must be one of {', '.join(CORRECTIONS)}, got {correction!r}")
        p = cls()

        def num(key, default, allow_inf=False):
            return json_number(d.get(key, default), source, key, allow_inf=allow_inf, minimum=0.0)

        return cls(
            acc_tol=num("acc_tol_g", float(p.acc_tol)),
            tilt_max=units.deg2rad(num("tilt_max_deg", float(units.rad2deg(p.tilt_max)))),
            rate_min=units.deg2rad(num("rate_min_dps", float(units.rad2deg(p.rate_min)))),
            align_min=num("align_min", float(p.align_min)),
            temperature=num("temperature", 0.0),
            correction=correction,
            still_rate_max=units.deg2rad(num("still_rate_max_dps", float("inf"), allow_inf=True)),
            window_s=num("window_s", float(p.window_s)),
        )


def json_number(value, source: str, key: str, allow_inf: bool = False, minimum: float | None = None) -> float:
    """``value`` of ``key`` in a JSON file as a float: ``ValueError`` naming ``source`` and ``key``
    unless it is a real number (not a string, ``null``, list or boolean), finite unless
    ``allow_inf`` (``Infinity``; never NaN), and at least ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{source}: parameter {key} must be a number, got {json.dumps(value) if _jsonable(value) else repr(value)}")
    v = float(value)
    if v != v or (not allow_inf and not math.isfinite(v)):
        raise ValueError(f"{source}: parameter {key} must be a finite number, got {v}")
    if minimum is not None and v < minimum:
        raise ValueError(f"{source}: parameter {key} must be at least {minimum:g}, got {v}")
    return v


def _jsonable(value) -> bool:
    try:
        json.dumps(value)
    except (TypeError, ValueError):
        return False
    return True


def load_params(path: str | os.PathLike) -> Params:
    """Read a ``PARAMS.json`` (as written by ``kneejax tune``)."""
    d = _read_json(path)
    return Params.from_json_dict(d.get("params", d), source=str(path))


# --------------------------------------------------------------------------- calibration offsets
def offsets_to_json(hinge_offsets, superior_offsets, mirrored: bool = True) -> dict:
    """The ``calibration`` block of ``PARAMS.json``: population offsets of the axes, degrees.

    ``hinge_offsets`` (2, 2) and ``superior_offsets`` (2,) as for
    :func:`kneejax.calibration.adjust_calibration`, but in degrees, for (thigh, shank).
    ``mirrored``: the offsets are a right knee's, mirrored for a left knee (the hinge offsets
    negated); a file without the key (older ones) applies them unchanged to either knee.
    """
    h = np.asarray(hinge_offsets, np.float64)
    s = np.asarray(superior_offsets, np.float64)
    return {
        "frame": "anatomical (Eqs. 1-4) of each session's own calibration; degrees",
        "mirrored": bool(mirrored),
        "hinge_offsets_deg": {"thigh": [float(h[0, 0]), float(h[0, 1])], "shank": [float(h[1, 0]), float(h[1, 1])]},
        "superior_offsets_deg": {"thigh": float(s[0]), "shank": float(s[1])},
    }


def offsets_from_json(cal, source: str = "<dict>") -> tuple[np.ndarray, np.ndarray]:
    """Population calibration offsets from the ``calibration`` block of ``PARAMS.json``, degrees (as written
    by :func:`offsets_to_json`): ``hinge_offsets_deg`` ``{thigh, shank: [Y, Z]}`` and
    ``superior_offsets_deg`` ``{thigh, shank: number}`` (absent: zero), checked as numbers."""
    if not isinstance(cal, dict):
        raise ValueError(f"{source}: calibration must be a JSON object of offsets, got {type(cal).__name__}")
    h, s = cal.get("hinge_offsets_deg", {}), cal.get("superior_offsets_deg", {})
    for key, block in (("hinge_offsets_deg", h), ("superior_offsets_deg", s)):
        if not isinstance(block, dict):
            raise ValueError(f"{source}: calibration.{key} must be a JSON object {{thigh: ..., shank: ...}}, got {type(block).__name__}")
    hinge = []
    for seg in ("thigh", "shank"):
        yz = h.get(seg, [0.0, 0.0])
        key = f"calibration.hinge_offsets_deg.{seg}"
        if not isinstance(yz, list) or len(yz) != 2:
            raise ValueError(f"{source}: {key} must be [Y, Z] in degrees, got {yz!r}")
        hinge.append([json_number(v, source, key) for v in yz])
    sup = [json_number(s.get(seg, 0.0), source, f"calibration.superior_offsets_deg.{seg}") for seg in ("thigh", "shank")]
    return np.array(hinge, np.float64), np.array(sup, np.float64)


def _read_json(path) -> dict:
    try:
        with open(path) as f:
            d = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: cannot read parameters: {e}") from e
    if not isinstance(d, dict):
        raise ValueError(f"{path}: parameters must be a JSON object")
    return d


def offsets_mirrored(cal, source: str = "<dict>") -> bool:
    """Whether the ``calibration`` block's offsets are a right knee's, mirrored for a left knee
    (``"mirrored": true``, as ``kneejax tune`` writes); absent (older files): not mirrored."""
    m = (cal or {}).get("mirrored", False) if isinstance(cal, dict) else False
    if not isinstance(m, bool):
        raise ValueError(f"{source}: calibration.mirrored must be true or false, got {json.dumps(m) if _jsonable(m) else repr(m)}")
    return m


def knee_sign(knee: str, mirrored: bool = True) -> float:
    """+1 for a right knee (or where offsets are not mirrored), -1 for a left knee."""
    if knee not in ("right", "left"):
        raise ValueError(f"knee must be 'right' or 'left', not {knee!r}")
    return -1.0 if (mirrored and knee == "left") else 1.0


def adjust_from_json(path: str | os.PathLike, calibration: Calibration, knee: str = "right") -> Calibration:
    """A calibration with the population offsets of a ``PARAMS.json`` applied (unchanged if it has
    none); for a ``knee="left"`` the offsets of a mirrored file are mirrored
    (:func:`kneejax.calibration.adjust_calibration`)."""
    block = _read_json(path).get("calibration") or {}
    hinge, sup = offsets_from_json(block, str(path))
    if not (hinge.any() or sup.any()):
        return calibration
    sign = knee_sign(knee, offsets_mirrored(block, str(path)))
    return adjust_calibration(calibration, units.deg2rad(hinge), units.deg2rad(sup), sign)
