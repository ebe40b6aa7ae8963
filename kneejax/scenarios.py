"""Simulated sessions for the correction's failure modes (docs/corrections.md) and for the paper's own conditions.

Each scenario is a function ``(n_trials, seed) -> session dict`` built from
:func:`kneejax.sim.simulate_session` options only (nothing is added to the simulator); two of them
change the orientation afterwards (``heading_180`` turns the shank IMU's world frame, which the
truth does not see; ``noisy_filter`` replaces the vendor model by kneejax's own filter):

* ``paper_fe``, ``paper_ie``, ``paper_combined``: the paper's experiment (Opal-like sensors,
  vendor heading offsets over the full circle, drift 0.07-0.14 deg/s), pure FE, pure IE and
  combined 3D trials.
* ``long_gaps`` (failure 1): combined 3D trials of 40-60 s (the hand-held assembly turns all the
  time, so the hinge criteria hold rarely) with a 3-6x larger vendor heading drift (0.4-0.8 deg/s)
  and random walk: the correction is interpolated across long stretches of drift.
* ``vertical_ie`` (failure 2): the knee straight, both segments vertical, turned in IE: Eqs. 10-11
  pass ("stationary") while the knee rotates, so the correction swallows the IE rotation.
* ``heading_180`` (failure 3): pure FE trials with the shank IMU's world frame turned so that the two
  vendor headings differ by 178-180 deg at the start (and drift through 180 deg): the minimal
  rotation of Eqs. 6-8 (``correction="absolute"``) is ill-conditioned there and injects a turn about
  the (slightly tilted) hinge.
* ``noisy`` (failure 4): combined 3D trials with :meth:`SensorProfile.consumer` sensors (5x the
  gyro noise, 3x the accelerometer noise, 0.3-0.8 deg/s heading drift, 2 deg world tilt). The
  vendor orientation model is the truth with smooth errors only, so the sensors' noise reaches the
  hinge criteria and the calibration but not the quaternions the correction reads; its error is
  dominated by the calibration (accelerometer bias tilts the still-period superior axes,
  ``docs/corrections.md``).
* ``noisy_filter`` (failure 4): ``noisy``'s session with the orientation of each IMU estimated from
  its own noisy gyroscope, accelerometer and magnetometer by kneejax's filter
  (:func:`kneejax.orientation.estimate_pair`, 9D) instead of the vendor model, as an on-board fusion
  filter would: the sensors' noise and biases reach the quaternions, and so the hinge axes in the
  world frames that every per-sample correction reads.

``SCENARIOS`` maps each name to ``(builder, description, failure mode)``.
"""

from __future__ import annotations

import numpy as np

from . import rotations as rot
from . import sim, units
from .orientation import estimate_pair


def paper_fe(n_trials=4, seed=0):
    return sim.simulate_session("pure_fe", n_trials=n_trials, seed=seed)


def paper_ie(n_trials=4, seed=0):
    return sim.simulate_session("pure_ie", n_trials=n_trials, seed=seed)


def paper_combined(n_trials=4, seed=0):
    return sim.simulate_session("combined", n_trials=n_trials, seed=seed)


def long_gaps(n_trials=3, seed=0):
    d = units.deg2rad
    profile = sim.SensorProfile()._replace(vendor_heading_drift=(d(0.4), d(0.8)), vendor_heading_rw=d(0.15))
    return sim.simulate_session("combined", n_trials=n_trials, seed=seed, profile=profile, trial_s=(40.0, 60.0))


def vertical_ie(n_trials=4, seed=0):
    return sim.simulate_session("vertical_ie", n_trials=n_trials, seed=seed)


def _world_heading(q_vendor, q_true):
    """Heading (rad) of the vendor world frame relative to the true one, per sample."""
    e = np.asarray(rot.quat_mul(q_vendor, rot.quat_conj(q_true)), np.float64)
    x = np.asarray(rot.quat_rotate(e, np.array([1.0, 0.0, 0.0])), np.float64)
    return np.arctan2(x[:, 1], x[:, 0])


def heading_180(n_trials=4, seed=0):
    out = sim.simulate_session("pure_fe", n_trials=n_trials, seed=seed)
    psi_t = _world_heading(out["thigh_quat"], out["sim_true_thigh_quat"])
    psi_s = _world_heading(out["shank_quat"], out["sim_true_shank_quat"])
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x180]))
    target = np.pi - units.deg2rad(rng.uniform(0.0, 2.0)) * rng.choice([-1.0, 1.0])
    # turn the shank's world so that (thigh heading - shank heading) at t = 0 is ~180 deg
    delta = psi_t[0] - target - psi_s[0]
    qz = np.array([np.cos(delta / 2), 0.0, 0.0, np.sin(delta / 2)])
    out["shank_quat"] = np.asarray(rot.quat_mul(qz, out["shank_quat"]), np.float64)
    return out


def noisy(n_trials=4, seed=0):
    return sim.simulate_session("combined", n_trials=n_trials, seed=seed, profile=sim.SensorProfile.consumer())


def noisy_filter(n_trials=4, seed=0):
    """``noisy``, with ``thigh_quat`` / ``shank_quat`` from kneejax's 9D filter on the raw signals.

    The vendor model's quaternions are replaced (sensor -> each IMU's own world frame, as the
    filter defines it); ``sim_true_*_quat`` and the truth are unchanged.
    """
    out = noisy(n_trials=n_trials, seed=seed)
    out["thigh_quat"], out["shank_quat"] = estimate_pair(out)
    return out


#: name -> (builder, what it is, failure mode (docs/corrections.md) or "paper")
SCENARIOS = {
    "paper_fe": (paper_fe, "pure FE, Opal-like sensors", "paper"),
    "paper_ie": (paper_ie, "pure IE, Opal-like sensors", "paper"),
    "paper_combined": (paper_combined, "combined 3D, Opal-like sensors", "paper"),
    "long_gaps": (long_gaps, "combined 3D, 40-60 s trials, 0.4-0.8 deg/s drift", "1"),
    "vertical_ie": (vertical_ie, "IE about the vertical, knee straight", "2"),
    "heading_180": (heading_180, "pure FE, vendor headings ~180 deg apart", "3"),
    "noisy": (noisy, "combined 3D, consumer-grade sensors", "4"),
    "noisy_filter": (noisy_filter, "combined 3D, consumer-grade sensors, orientation from kneejax's filter", "4"),
}


def build(name: str, n_trials: int | None = None, seed: int = 0) -> dict:
    """The session dict of scenario ``name`` (``n_trials`` default: the builder's)."""
    fn = SCENARIOS[name][0]
    return fn(seed=seed) if n_trials is None else fn(n_trials=n_trials, seed=seed)
