"""The estimator's parameters as one pytree.

Thresholds of the hinge criteria (Eqs. 10-13) with the paper's values as defaults, the gate
temperature that selects the hard (paper) or soft (differentiable) path, and the correction
variant. Every numeric field is a JAX leaf, so ``jit``, ``vmap`` and ``grad`` see through a
``Params``; the correction variant is a static field (changing it compiles a new function).
"""

from __future__ import annotations

import functools
import json
import math
import os
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import units
from .calibration import Calibration, adjust_calibration
from .corrections import CORRECTIONS, PRESETS

#: the stationary-case rate limit that ``correction="robust"`` uses where ``still_rate_max`` is
#: left at ``inf`` (rad/s; applied to the window-averaged rate, see :mod:`kneejax.criteria`)
ROBUST_STILL_RATE = float(units.deg2rad(8.0))
#: default of :attr:`Params.max_gap_s` (``--max-gap``), s
MAX_GAP_S = 30.0

#: the tilt-rate limit that ``correction="smoother"`` uses where ``still_tilt_rate_max`` is ``inf``
#: (rad/s, window-averaged): AA moved with the leg near the vertical turns at 3-7 deg/s there
#: (the ``vertical_aa`` scenario), a still knee at under 1 deg/s (docs/corrections.md)
ROBUST_TILT_RATE = float(units.deg2rad(2.0))
#: the quiet-standing limit of ``correction="standing"`` where ``still_gyr_max`` is ``inf`` (rad/s,
#: the faster segment's rate less the stand's bias, window-averaged): a person standing still turns at
#: under 3 deg/s, mid-stance of walking at 30-100 deg/s (10 and 20 deg/s measured alike)
STANDING_GYR = float(units.deg2rad(15.0))
#: corrections that update only in the stationary case, at quiet standing (no Case 1b)
STANDING_ONLY = ("standing", "tracked")
#: the tilt-rate limit of the corrections that update only at stands (:data:`STANDING_ONLY`): it
#: leaves room for a gyroscope's bias to drift from the one the still window measured (the
#: conditions subtract that, :mod:`kneejax.criteria`; 2 deg/s lost stand updates on simulated
#: consumer sensors), and still rejects ``vertical_aa``'s AA movement (slope 0.99; docs/corrections.md)
STAND_TILT_RATE = float(units.deg2rad(3.0))
#: variants that switch both stationary conditions (rate and tilt rate) on where they are ``inf``,
#: with the tilt-rate limit each uses
STATIONARY_RATE_ON = {"smoother": ROBUST_TILT_RATE, **{c: STAND_TILT_RATE for c in STANDING_ONLY}}
#: corrections that run the smoother (its noise and weight parameters in use, fitted by ``tune``)
SMOOTHED = ("smoother", "tracked")


#: the ``"smoother"`` correction's noise and weight parameters (SI units; PARAMS.json keys as named)
SMOOTHER_FIELDS = ("smoother_heading_rw", "smoother_tilt_rw", "smoother_update_sd", "smoother_hinge_sd",
                   "smoother_residual", "smoother_tilt_share")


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
        max_gap_s: longest stretch without an update (s) that the Case 2 interpolation is trusted
            to bridge; a longer one gives the result code ``RESULTS.long_gap``
            (:mod:`kneejax.estimator`; ``--max-gap``). The Case 2 interpolation bridges a linear
            heading drift exactly; what it misses grows with the gap (an Opal-like random walk of
            0.05 deg/sqrt(s): about 0.15 deg in the middle of a 30 s gap; a consumer-grade
            0.2 deg/sqrt(s): about 0.55 deg).
        still_tilt_rate_max: extension of Eqs. 10-11 (off by default, ``inf``): Case 1a also needs the
            relative turn about the axis perpendicular to the hinge and the superior axis (AA in the
            still pose), window-averaged as the rate condition's, at most this, rad/s
            (:mod:`kneejax.criteria`). ``correction="smoother"`` uses ``ROBUST_TILT_RATE`` while it
            is ``inf`` (and its rate condition ``ROBUST_STILL_RATE``, as ``"robust"``),
            ``"standing"`` and ``"tracked"`` ``STAND_TILT_RATE``.
        still_gyr_max: extension of Eqs. 10-11 (off by default, ``inf``): Case 1a also needs the
            faster segment's angular rate ``max(|w_T|, |w_S|)`` (less the stand's bias), averaged by the rate condition's
            window, at most this, rad/s: the person stands still (mid-stance of walking passes Eqs. 10-11 at moments while
            the knee is turned in IE). ``correction="standing"`` and ``"tracked"`` use
            :data:`STANDING_GYR` while it is ``inf``, and drop Case 1b.
        smoother_heading_rw: ``"smoother"`` and ``"tracked"``: random walk of the heading between the world frames,
            rad/sqrt(s) (its variance grows by the square per second).
        smoother_tilt_rw: ``"smoother"``: random walk of the tilt between the world frames, rad/sqrt(s).
        smoother_update_sd: ``"smoother"``: measurement noise at an update of Eqs. 10-13 (per
            sample), rad.
        smoother_hinge_sd: ``"smoother"``: measurement noise density of the heading between
            updates where the hinge holds well (quality 1), rad sqrt(s): one second of such samples
            measures the heading to this; the noise grows as the quality falls.
        smoother_residual: ``"smoother"``: scale of the relative hinge residual in the quality
            ``1 / (1 + (r / scale)^2)`` (dimensionless; ``r`` = Seel's residual over the rates).
        smoother_tilt_share: ``"smoother"``: share of the between-update information that the tilt
            receives (the heading receives all of it).
        correction: static; ``"paper"`` (Eqs. 6-8 after aligning the headings, with Case 2
            interpolation), ``"absolute"`` (Eqs. 6-8 literally), ``"heading"`` (heading only),
            ``"windowed"`` (heading and tilt fitted over a window of updates), ``"robust"``
            (the paper's correction plus the stationary rate condition), ``"standing"`` (``"robust"``
            updating only while the person stands still: gait), ``"smoother"``, ``"tracked"``
            (stand updates, the smoother's movement-only track between them) or ``"none"`` (Eq. 5). See
            :mod:`kneejax.corrections` and ``docs/corrections.md``.
    """

    acc_tol: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.02), converter=_f)
    tilt_max: Float[Array, ""] = eqx.field(default_factory=lambda: _f(units.deg2rad(3.0)), converter=_f)
    rate_min: Float[Array, ""] = eqx.field(default_factory=lambda: _f(units.deg2rad(30.0)), converter=_f)
    align_min: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.99), converter=_f)
    temperature: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.0), converter=_f)
    still_rate_max: Float[Array, ""] = eqx.field(default_factory=lambda: _f(float("inf")), converter=_f)
    window_s: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.5), converter=_f)
    max_gap_s: Float[Array, ""] = eqx.field(default_factory=lambda: _f(MAX_GAP_S), converter=_f)
    still_tilt_rate_max: Float[Array, ""] = eqx.field(default_factory=lambda: _f(float("inf")), converter=_f)
    still_gyr_max: Float[Array, ""] = eqx.field(default_factory=lambda: _f(float("inf")), converter=_f)
    smoother_heading_rw: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.1), converter=_f)
    smoother_tilt_rw: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.05), converter=_f)
    smoother_update_sd: Float[Array, ""] = eqx.field(default_factory=lambda: _f(units.deg2rad(0.5)), converter=_f)
    smoother_hinge_sd: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.35), converter=_f)
    smoother_residual: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.3), converter=_f)
    smoother_tilt_share: Float[Array, ""] = eqx.field(default_factory=lambda: _f(0.1), converter=_f)
    correction: str = eqx.field(default="paper", static=True)

    @property
    def still_rate_limit(self) -> Float[Array, ""]:
        """The stationary rate condition's limit, rad/s: ``still_rate_max``, or for a preset that
        switches the condition on (``"robust"``) :data:`ROBUST_STILL_RATE` where that is ``inf``."""
        if self.correction in PRESETS or self.correction in STATIONARY_RATE_ON:
            return jnp.where(jnp.isinf(self.still_rate_max), ROBUST_STILL_RATE, self.still_rate_max)
        return self.still_rate_max

    @property
    def still_tilt_rate_limit(self) -> Float[Array, ""]:
        """The tilt-rate condition's limit, rad/s: ``still_tilt_rate_max``, or for a variant that
        switches it on its limit (``"smoother"``: :data:`ROBUST_TILT_RATE`, ``"standing"`` and
        ``"tracked"``: :data:`STAND_TILT_RATE`) where that is ``inf``."""
        if self.correction in STATIONARY_RATE_ON:
            return jnp.where(jnp.isinf(self.still_tilt_rate_max), STATIONARY_RATE_ON[self.correction], self.still_tilt_rate_max)
        return self.still_tilt_rate_max

    @staticmethod
    @functools.cache
    def default() -> Params:
        """The paper's defaults, ``Params()``, built once per process and shared (an equinox
        module is immutable): each construction makes 15 device scalars, milliseconds per call."""
        return Params()

    @property
    def still_gyr_limit(self) -> Float[Array, ""]:
        """The quiet-standing condition's limit, rad/s: ``still_gyr_max``, or for ``"standing"`` and
        ``"tracked"`` :data:`STANDING_GYR` where that is ``inf``."""
        if self.correction in STANDING_ONLY:
            return jnp.where(jnp.isinf(self.still_gyr_max), STANDING_GYR, self.still_gyr_max)
        return self.still_gyr_max

    @property
    def rotating_case(self) -> bool:
        """Static: whether Case 1b (Eqs. 12-13) updates (not for ``"standing"`` and ``"tracked"``)."""
        return self.correction not in STANDING_ONLY

    def __check_init__(self):
        if self.correction not in CORRECTIONS:
            raise ValueError(f"Params.correction must be one of {CORRECTIONS}, got {self.correction!r}")

    # -- user-facing (degrees) serialisation -------------------------------------------------
    def to_json_dict(self) -> dict:
        """Human-readable form: angles in degrees, rates in deg/s (the tilt-rate limit and the
        smoother's parameters only where they are in use: the paper's files stay as they were)."""
        extra = {}
        if np.isfinite(float(self.still_tilt_rate_max)):
            extra["still_tilt_rate_max_dps"] = float(units.rad2deg(self.still_tilt_rate_max))
        if np.isfinite(float(self.still_gyr_max)):
            extra["still_gyr_max_dps"] = float(units.rad2deg(self.still_gyr_max))
        default = Params.default()
        if self.correction in SMOOTHED or any(float(getattr(self, k)) != float(getattr(default, k)) for k in SMOOTHER_FIELDS):
            extra.update({k: float(getattr(self, k)) for k in SMOOTHER_FIELDS})
        return {
            "acc_tol_g": float(self.acc_tol),
            "tilt_max_deg": float(units.rad2deg(self.tilt_max)),
            "rate_min_dps": float(units.rad2deg(self.rate_min)),
            "align_min": float(self.align_min),
            "temperature": float(self.temperature),
            "still_rate_max_dps": float(units.rad2deg(self.still_rate_max)),
            "window_s": float(self.window_s),
            "max_gap_s": float(self.max_gap_s),
            "correction": self.correction,
            **extra,
        }

    @classmethod
    def from_json_dict(cls, d: Any, source: str = "<dict>") -> Params:  # checked below: a clear error for a non-object
        """Inverse of :meth:`to_json_dict`; every problem is a ``ValueError`` naming ``source`` and the key."""
        known = {"acc_tol_g", "tilt_max_deg", "rate_min_dps", "align_min", "temperature", "correction",
                 "still_rate_max_dps", "window_s", "max_gap_s", "still_tilt_rate_max_dps", "still_gyr_max_dps",
                 *SMOOTHER_FIELDS}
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
            max_gap_s=num("max_gap_s", float(p.max_gap_s), allow_inf=True),
            still_tilt_rate_max=units.deg2rad(num("still_tilt_rate_max_dps", float("inf"), allow_inf=True)),
            still_gyr_max=units.deg2rad(num("still_gyr_max_dps", float("inf"), allow_inf=True)),
            **{k: num(k, float(getattr(p, k))) for k in SMOOTHER_FIELDS},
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


def names_correction(path: str | os.PathLike) -> bool:
    """Whether a ``PARAMS.json`` names its correction (``kneejax tune`` writes the one it tuned);
    a file of thresholds alone leaves the choice to :func:`kneejax.api.default_correction`."""
    d = _read_json(path)
    block = d.get("params", d)
    return isinstance(block, dict) and "correction" in block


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
