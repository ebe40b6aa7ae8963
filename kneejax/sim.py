"""Knee-analog (CMM) simulator: Section 2.1's experiment with known truth, deterministic from a seed.

The apparatus
-------------
A serial chain stands for the CMM of Fig. 1a. The *assembly* is held by hand: it turns about the
vertical base axis through the world origin (heading ``psi``) and tilts (``tilt_x`` about the
hinge, then ``tilt_y`` about the anterior-posterior axis). It carries the *thigh link*, whose
origin is the knee centre, ``KNEE_OFFSET_M`` from the base pivot in assembly coordinates. The knee
joins the *shank link* to it by FE about thigh ``x``, IE about ``z`` and AA about ``y``::

    R_W/thigh = Rz(psi) Rx(tilt_x) Ry(tilt_y)          R_thigh/shank = Rx(FE) Rz(IE) Ry(AA)

so the link frames are the anatomical frames of Eqs. 1-4 (``x`` hinge, ``z`` superior, both
vertical at the zero pose) and the truth angles decompose back exactly (``docs/CONVENTIONS.md``).
True world: ``z`` up, ``x`` magnetic north. Each IMU is mounted at a uniformly random orientation
``q_L/S`` (sensor -> link) with a lever arm of 5-20 cm from the knee (thigh IMU above it, shank IMU
below it). All six chain angles are sums of smooth primitives (``sin^4`` bumps and their
integrals, C^3) with analytic first and second derivatives, so angular velocity and acceleration,
and with them the linear acceleration of each sensor (tangential + centripetal), are exact.

The protocol (one session)
--------------------------
1. ``still``: ``still_s`` (10 s) at the zero pose, at rest (segments vertical, knee straight).
2. ``hinge_cal``: ``cal_s`` (25 s) of flexion only (IE = AA = 0), nine flexions 0 -> 70..95 deg
   with the thigh swinging 20-45 deg the same way about the hinge; over the first 60% the assembly
   also turns about the vertical (+-15..30 deg) and tilts about the anterior-posterior axis
   (+-10..20 deg: the hinge leaves the horizontal, its vertical component changing sign).
3. ``n_trials`` trials of ``trial_s`` (10.5-13.5 s) of movement, each preceded and followed by a rest
   of ``rest_s`` (3-5 s) at the zero pose; the heading changes by 5-20 deg during each trial, so
   each rest has its own heading. ``trials`` holds the movement windows ``[start, stop)``.

   * ``pure_fe``: 4-6 flexions to 50..160 deg; the thigh swings the same way about the hinge by
     20-45 deg (a hand moves both links), so both segments often turn faster than 30 deg/s about
     the hinge (Case 1b, Fig. 3b).
   * ``pure_ie`` / ``pure_aa``: the knee flexes to 20-60 deg and stays (the shank is tilted, so
     Eqs. 10-11 do not hold), 3-5 alternating IE (+-22..36.5 deg, ROM ~73) or AA (+-5..8.5 deg,
     ROM ~17) excursions, then the knee returns to 0; the thigh tilts +-2..5 deg about the hinge.
   * ``combined``: 2-3 flexions (to 47..117 deg), each with 1-2 IE (+-20..49 deg) and 1-2 AA
     (+-12..29 deg) excursions inside its middle half, so that the knee is flexed whenever it turns
     in IE or AA (a knee turned in IE but straight and still would pass Eqs. 10-11).

With the defaults a 50-trial ``pure_fe`` session lasts about 14 min (the paper's: about 15 min).

Sensors (sampled at ``fs``, errors drawn per IMU from a :class:`SensorProfile`)
-------------------------------------------------------------------------------
* gyroscope, rad/s: ``(I + S + M) w + b0 + b_rw(t) + n``. The noise-free ``w_k`` is the constant
  rate that carries ``q_k`` to ``q_k+1``: ``w_k = 2 log(q_k* ⊗ q_k+1) fs``, sensor frame.
* accelerometer, m/s^2: ``(I + S + M) R_S/W (p'' + g e_z) + b + n`` (specific force, +9.81 up).
* magnetometer, uT: ``R_S/W (B_earth + B_dipole(p)) + h + n``: the earth field (50 uT, dip 60 deg)
  plus a magnetic dipole (10 A m^2, random direction) 0.5-0.7 m below the knee, as of a steel
  table under the apparatus, which the two IMUs, at different places, see differently (a few uT),
  and a hard-iron offset ``h`` per IMU.

``S`` is a diagonal scale-factor error, ``M`` an off-diagonal axis misalignment, ``b`` biases,
``n`` white noise of the given density (per-sample std ``density * sqrt(fs)``).

Orientation as a vendor delivers it (:func:`vendor_orientation`)
----------------------------------------------------------------
``thigh_quat`` / ``shank_quat`` model the output of a vendor's filter (APDM's, Section 2.2) as a
documented error model, so that the world-frame misalignment the correction must remove is known
exactly; ``kneejax reproduce --orientation filter`` (or :func:`kneejax.with_orientation` with
``recompute=True``) instead runs kneejax's own filter (:mod:`kneejax.orientation`) on each IMU's
simulated raw data. The model: ``q_vendor(t) = q_err(t) ⊗ q_true(t)``, each IMU with its own *world*
frame, rotated from the true world by ``q_err(t) = q_tilt(t) ⊗ q_z(psi_err(t))``:

* ``psi_err(t) = psi_0 + s r t + heading random walk``: ``psi_0`` uniform on the full circle (so
  heading differences near 180 deg occur), a drift ``r`` of 0.07-0.14 deg/s with random sign ``s``
  (Section 3: -0.07, -0.11, 0.14, -0.08 deg/s), and a random walk (0.05 deg/sqrt(s));
* ``q_tilt(t)``: a slowly varying (periods 1-10 min) tilt of the world vertical of at most
  0.7 deg, so the two world frames differ slightly off the vertical too ("the drift is not
  exclusively about the vertical axis").

The true correction of Eq. 9 is then ``C_WT/WS = q_err,T ⊗ q_err,S*``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import rotations as rot
from . import units
from .files import atomic_write

#: movements of Section 2.1's four testing sessions
MOVEMENTS = ("pure_fe", "pure_ie", "pure_aa", "combined")
#: movements beyond the paper's protocol (see :func:`_extra_trial`): ``gait``, slow gait-like knee
#: cycles of a person (segment rates mostly under 30 deg/s), ``vertical_ie``, the knee analog
#: turned in IE with the knee straight and both segments vertical (accelerometers cannot see IE),
#: and ``vertical_aa``, moved in small AA there (the tilt stays within Eq. 11's 3 deg)
EXTRA_MOVEMENTS = ("gait", "vertical_ie", "vertical_aa")
#: encoder resolution of the CMM (Section 2), deg; ``truth_deg`` is quantised to it
ENCODER_RESOLUTION_DEG = 0.0003
#: knee centre in assembly coordinates, m, from the pivot on the vertical base axis
KNEE_OFFSET_M = (0.05, 0.25, 0.0)
#: lever arm of each IMU from the knee centre, m
LEVER_ARM_M = (0.05, 0.20)

# chain angles, in the order of the chain, and the axis of each in its parent frame
_PSI, _TILT_X, _TILT_Y, _FE, _IE, _AA = range(6)
_AXES = np.eye(3)[[2, 0, 1, 0, 2, 1]]
_EX, _EZ = np.eye(3)[0], np.eye(3)[2]


class SensorProfile(NamedTuple):
    """Sensor and environment error parameters, SI units (magnetic field in uT).

    Defaults are Opal-like (MEMS IMU at about 128 Hz). Per IMU, constant errors are drawn as
    zero-mean normals with the given standard deviations (per axis or per element).
    :meth:`ideal` gives a profile with every error zero, for exactness tests.

    Attributes:
        gyr_noise: gyro white-noise density, rad/s/sqrt(Hz).
        gyr_bias: constant gyro bias std, rad/s.
        gyr_bias_rw: gyro bias random walk, rad/s/sqrt(s).
        gyr_scale: gyro scale-factor error std (fraction).
        gyr_misalign: gyro axis-misalignment std (off-diagonal elements), rad.
        acc_noise: accelerometer white-noise density, m/s^2/sqrt(Hz).
        acc_bias: constant accelerometer bias std, m/s^2.
        acc_scale: accelerometer scale-factor error std (fraction).
        acc_misalign: accelerometer axis-misalignment std, rad.
        mag_noise: magnetometer white-noise density, uT/sqrt(Hz).
        mag_hard_iron: hard-iron offset std, uT.
        earth_field: magnitude of the earth's field, uT.
        earth_dip: dip (inclination) of the earth's field below the horizontal, rad.
        dipole_moment: moment of the ferromagnetic disturbance (a magnetic dipole), A m^2.
        dipole_depth: range of the dipole's depth below the knee, m (e.g. a steel table under the
            apparatus; horizontally it lies within 0.3 m of the base axis).
        vendor_heading_offset: half-width of the uniform initial heading error, rad (pi: full circle).
        vendor_heading_drift: range of the heading drift rate magnitude, rad/s.
        vendor_heading_rw: heading random walk, rad/sqrt(s).
        vendor_tilt: largest tilt error of the vendor's world vertical, rad.
    """

    gyr_noise: float = units.deg2rad(0.025)
    gyr_bias: float = units.deg2rad(0.2)
    gyr_bias_rw: float = units.deg2rad(0.001)
    gyr_scale: float = 0.003
    gyr_misalign: float = 0.002
    acc_noise: float = 0.0012
    acc_bias: float = 0.02
    acc_scale: float = 0.002
    acc_misalign: float = 0.001
    mag_noise: float = 0.02
    mag_hard_iron: float = 3.0
    earth_field: float = 50.0
    earth_dip: float = units.deg2rad(60.0)
    dipole_moment: float = 10.0
    dipole_depth: tuple[float, float] = (0.5, 0.7)
    vendor_heading_offset: float = np.pi
    vendor_heading_drift: tuple[float, float] = (units.deg2rad(0.07), units.deg2rad(0.14))
    vendor_heading_rw: float = units.deg2rad(0.05)
    vendor_tilt: float = units.deg2rad(0.7)

    @classmethod
    def ideal(cls) -> SensorProfile:
        """Error-free sensors in the undisturbed earth field; ``thigh_quat`` is then the truth."""
        zero = {f: 0.0 for f in cls._fields if f not in ("earth_field", "earth_dip", "dipole_depth")}
        return cls(**{**zero, "vendor_heading_drift": (0.0, 0.0)})

    @classmethod
    def consumer(cls) -> SensorProfile:
        """Consumer-grade MEMS IMUs (phone / wearable class) with an on-board fusion filter.

        Noisier, worse-calibrated sensors than the default Opal-like profile: gyro noise
        0.1 deg/s/sqrt(Hz), bias 1 deg/s, 1% scale errors; accelerometer noise 0.004 m/s^2/sqrt(Hz),
        bias 0.15 m/s^2 (about 0.015 g) and 1% scale errors, so ``| |a| - g |`` at rest is often
        comparable to Eq. 10's 0.02 g; heading drift 0.3-0.8 deg/s and world tilt up to 2 deg.
        """
        d = units.deg2rad
        return cls(
            gyr_noise=d(0.1), gyr_bias=d(1.0), gyr_bias_rw=d(0.01), gyr_scale=0.01, gyr_misalign=0.01,
            acc_noise=0.004, acc_bias=0.15, acc_scale=0.01, acc_misalign=0.005,
            mag_noise=0.1, mag_hard_iron=10.0,
            vendor_heading_drift=(d(0.3), d(0.8)), vendor_heading_rw=d(0.2), vendor_tilt=d(2.0),
        )


class BodyProfile(NamedTuple):
    """A human knee and skin-mounted IMUs (``simulate_session(..., body=BodyProfile())``).

    Each session draws its own coefficients from the ranges (a person and a mounting):

    Attributes:
        screw_home: IE per unit of FE (rad/rad), internal with flexion: 0.03-0.08 gives 3-7 deg of
            IE at 90 deg of flexion (screw-home coupling; also during the calibration movement, so
            the "flexion-only" movement is not a pure hinge).
        varus_valgus: AA per unit of FE (rad/rad), random sign per session.
        laxity: largest random IE / AA excursion (rad) laid over each trial (joint laxity).
        tissue_rotation: rotation of the thigh IMU relative to the bone per unit of FE (rad/rad),
            about a random axis (soft tissue sliding with the quadriceps); the shank IMU moves
            by half as much.
        tissue_lag: rotation of each IMU relative to the bone per unit of knee angular rate (s),
            about another random axis (the mass of the IMU on soft tissue lags the bone).
    """

    screw_home: tuple[float, float] = (0.03, 0.08)
    varus_valgus: tuple[float, float] = (0.0, 0.04)
    laxity: float = units.deg2rad(2.0)
    tissue_rotation: tuple[float, float] = (0.02, 0.06)
    tissue_lag: tuple[float, float] = (0.005, 0.015)


# --------------------------------------------------------------------------- motion primitives
def _bump(tau):
    """``sin^4(pi tau)`` on [0, 1] (0 -> 1 -> 0, C^3 at the ends) and its 1st/2nd tau-derivatives."""
    s, c = np.sin(np.pi * tau), np.cos(np.pi * tau)
    return s**4, 4 * np.pi * s**3 * c, 4 * np.pi**2 * s**2 * (3 * c**2 - s**2)


def _step(tau):
    """The normalised integral of :func:`_bump` (0 -> 1, C^4 at the ends) and its derivatives."""
    b, db, _ = _bump(tau)
    x = tau - np.sin(2 * np.pi * tau) / (1.5 * np.pi) + np.sin(4 * np.pi * tau) / (12 * np.pi)
    return x, 8 / 3 * b, 8 / 3 * db


class _Motion:
    """The six chain angles as sums of smooth primitives; evaluated analytically on a time grid."""

    def __init__(self):
        self.terms = []  # (angle index, primitive, start s, duration s, amplitude rad)

    def bump(self, dof, t0, dur, amp):
        """Excursion by ``amp`` and back over ``[t0, t0 + dur]``."""
        self.terms.append((dof, _bump, t0, dur, amp))

    def step(self, dof, t0, dur, amp):
        """Smooth change by ``amp`` over ``[t0, t0 + dur]``, held afterwards."""
        self.terms.append((dof, _step, t0, dur, amp))

    def tile(self, rng, dof, t0, t1, amps):
        """Back-to-back bumps of amplitudes ``amps`` filling ``[t0, t1]`` (durations +-25%)."""
        edges = _edges(rng, t0, t1, len(amps))
        for a, b, amp in zip(edges[:-1], edges[1:], amps):
            self.bump(dof, a, b - a, amp)

    def evaluate(self, n, fs):
        """Angles, rates and accelerations (each (6, n); rad, rad/s, rad/s^2) at ``t = k / fs``."""
        t = np.arange(n) / fs
        out = np.zeros((3, 6, n))
        for dof, prim, t0, dur, amp in self.terms:
            i0 = max(int(np.ceil(t0 * fs - 1e-9)), 0)
            i1 = min(int(np.floor((t0 + dur) * fs + 1e-9)) + 1, n)
            x, dx, ddx = prim(np.clip((t[i0:i1] - t0) / dur, 0.0, 1.0))
            out[0, dof, i0:i1] += amp * x
            out[1, dof, i0:i1] += amp * dx / dur
            out[2, dof, i0:i1] += amp * ddx / dur**2
            if prim is _step:
                out[0, dof, i1:] += amp
        return out


def _edges(rng, t0, t1, n):
    """``n + 1`` boundaries splitting ``[t0, t1]`` into intervals of random length (+-25%)."""
    w = rng.uniform(0.75, 1.25, n)
    return t0 + (t1 - t0) * np.concatenate([[0.0], np.cumsum(w) / w.sum()])


def _signs(rng, n):
    """Alternating signs with a random first sign."""
    return rng.choice([-1.0, 1.0]) * (-1.0) ** np.arange(n)


def _flexions(m, rng, t0, t1, fe):
    """Flexions 0 -> ``fe`` -> 0 filling ``[t0, t1]``, the thigh swinging the same way about the hinge.

    The swing (30-50% of the flexion, 20-45 deg) is what a hand moving both links does; it makes
    both segments turn fast about the hinge (Eqs. 12-13, Case 1b).
    """
    edges = _edges(rng, t0, t1, len(fe))
    swing = np.clip(rng.uniform(0.3, 0.5, len(fe)) * fe, units.deg2rad(20), units.deg2rad(45))
    for a, b, f, s in zip(edges[:-1], edges[1:], fe, swing):
        m.bump(_FE, a, b - a, f)
        m.bump(_TILT_X, a, b - a, s)


def _calibration(m, rng, t0, t1):
    """Flexion-only movement (IE = AA = 0) for the hinge axes (hinge_cal).

    Nine flexions to 70-95 deg with the thigh swinging about the hinge; over the first 60% the
    assembly also turns about the vertical (+-15-30 deg) and tilts about the anterior-posterior axis
    (+-10-20 deg, the hinge leaves the horizontal), so the thigh's angular velocity is not only
    along the hinge (Seel et al. 2014) and the hinge's vertical component changes sign.
    """
    d = units.deg2rad
    _flexions(m, rng, t0, t1, d(rng.uniform(70, 95, 9)))
    t_mid = t0 + 0.6 * (t1 - t0)
    m.tile(rng, _PSI, t0, t_mid, _signs(rng, 3) * d(rng.uniform(15, 30, 3)))
    m.tile(rng, _TILT_Y, t0, t_mid, _signs(rng, 4) * d(rng.uniform(10, 20, 4)))


def _trial(m, rng, movement, t0, t1):
    """One trial's movement over ``[t0, t1]``, from and back to the zero pose."""
    if movement in EXTRA_MOVEMENTS:
        return _extra_trial(m, rng, movement, t0, t1)
    d = units.deg2rad
    m.step(_PSI, t0, t1 - t0, rng.choice([-1.0, 1.0]) * d(rng.uniform(5, 20)))
    m.bump(_TILT_Y, t0, t1 - t0, d(rng.uniform(-2, 2)))
    if movement == "pure_fe":
        _flexions(m, rng, t0, t1, d(rng.uniform(50, 160, rng.integers(4, 7))))
        return
    m.bump(_TILT_X, t0, t1 - t0, rng.choice([-1.0, 1.0]) * d(rng.uniform(2, 5)))
    if movement == "combined":
        # 2-3 flexions, IE and AA excursions inside the middle half of each: the knee is always
        # flexed (>= 25% of the flexion) while it turns in IE / AA, as a hand moves a 3D knee
        n = rng.integers(2, 4)
        edges = _edges(rng, t0, t1, n)
        for a, b, fe in zip(edges[:-1], edges[1:], d(rng.uniform(0.4, 1.0, n) * 117)):
            m.bump(_FE, a, b - a, fe)
            for dof, half_rom, k in ((_IE, 49, rng.integers(1, 3)), (_AA, 29, rng.integers(1, 3))):
                amps = _signs(rng, k) * d(rng.uniform(0.4, 1.0, k) * half_rom)
                m.tile(rng, dof, a + 0.25 * (b - a), b - 0.25 * (b - a), amps)
        return
    # pure_ie / pure_aa: flex to a locked angle, rotate, return
    up, down, flex = rng.uniform(1.2, 2.0), rng.uniform(1.2, 2.0), d(rng.uniform(20, 60))
    m.step(_FE, t0, up, flex)
    m.step(_FE, t1 - down, down, -flex)
    dof, half_rom = (_IE, 36.5) if movement == "pure_ie" else (_AA, 8.5)
    n = rng.integers(3, 6)
    m.tile(rng, dof, t0 + up, t1 - down, _signs(rng, n) * d(rng.uniform(0.6, 1.0, n) * half_rom))


def _extra_trial(m, rng, movement, t0, t1):
    """Trials of :data:`EXTRA_MOVEMENTS` over ``[t0, t1]``, from and back to the zero pose.

    * ``gait``: slow gait-like knee cycles (2.5-6 s each, flexion 20-65 deg, the thigh swinging
      forward by 30-60% of it), a walking turn of 10-90 deg over the trial and a frontal-plane
      sway of +-2-5 deg. Peak knee rates 15-100 deg/s; the thigh's rate mostly stays under
      30 deg/s, so Eq. 12 at the paper's threshold rarely holds.
    * ``vertical_ie``: the knee analog near the vertical pose. A quick flexion (with thigh swing)
      opens and closes the trial; in between the knee stays straight, both segments vertical, and
      turns in IE by +-15-35 deg (3-5 excursions). The accelerometers see no change (gravity is
      along the IE axis), so Eqs. 10-11 hold and Case 1a "updates" while the knee rotates.
    * ``vertical_aa``: as ``vertical_ie``, with 3-5 AA excursions of +-2.5-5 deg instead: the thigh
      stays vertical and the shank tilts by the AA angle, so Eq. 11's mean tilt of the two IMUs
      stays under 3 deg and Case 1a "updates" while the knee moves in AA.
    """
    d = units.deg2rad
    dur = t1 - t0
    if movement == "gait":
        m.step(_PSI, t0, dur, rng.choice([-1.0, 1.0]) * d(rng.uniform(10, 90)))
        m.bump(_TILT_Y, t0, dur, rng.choice([-1.0, 1.0]) * d(rng.uniform(2, 5)))
        n = max(int(round(dur / rng.uniform(2.5, 6.0))), 1)
        edges = _edges(rng, t0, t1, n)
        fe = d(rng.uniform(20, 65, n))
        swing = rng.uniform(0.3, 0.6, n) * fe
        for a, b, f, s in zip(edges[:-1], edges[1:], fe, swing):
            m.bump(_FE, a, b - a, f)
            m.bump(_TILT_X, a, b - a, s)
        return
    # vertical_ie, vertical_aa
    t_in, t_out = t0 + rng.uniform(1.5, 2.5), t1 - rng.uniform(1.5, 2.5)
    _flexions(m, rng, t0, t_in, d(rng.uniform(50, 90, 1)))
    _flexions(m, rng, t_out, t1, d(rng.uniform(50, 90, 1)))
    k = rng.integers(3, 6)
    if movement == "vertical_aa":
        m.tile(rng, _AA, t_in, t_out, _signs(rng, k) * d(rng.uniform(2.5, 5.0, k)))
        return
    m.tile(rng, _IE, t_in, t_out, _signs(rng, k) * d(rng.uniform(15, 35, k)))


def _couple_body(m, rng, body):
    """Add a :class:`BodyProfile`'s knee coupling and laxity to a protocol's motion (in place).

    Screw-home and varus/valgus coupling: each FE primitive gets IE and AA twins with amplitudes
    proportional to its own (same primitive and timing, so derivatives stay analytic). Laxity:
    one random IE and one AA bump per FE primitive of the trials. Returns the drawn coefficients.
    """
    c_ie = rng.uniform(*body.screw_home)
    c_aa = rng.choice([-1.0, 1.0]) * rng.uniform(*body.varus_valgus)
    for _dof, prim, t0, dur, amp in [t for t in m.terms if t[0] == _FE]:
        m.terms.append((_IE, prim, t0, dur, c_ie * amp))
        m.terms.append((_AA, prim, t0, dur, c_aa * amp))
        if prim is _bump and body.laxity > 0:
            m.bump(_IE, t0, dur, rng.uniform(-1, 1) * body.laxity)
            m.bump(_AA, t0, dur, rng.uniform(-1, 1) * 0.5 * body.laxity)
    return c_ie, c_aa


def _tissue_motion(rng, body, theta, dtheta):
    """Per-sample rotations (link frame, sensor -> link before the mounting) of both IMUs on soft tissue.

    ``q_sta(t) = exp(u k FE(t) + v c FE'(t))`` with random unit axes ``u``, ``v`` per IMU; the
    shank's coefficients are half the thigh's. Returns (2, M, 4) quaternions.
    """
    out = []
    for scale in (1.0, 0.5):
        u = rng.standard_normal(3)
        v = rng.standard_normal(3)
        k = scale * rng.uniform(*body.tissue_rotation)
        c = scale * rng.uniform(*body.tissue_lag)
        rv = (k * theta[_FE])[:, None] * (u / np.linalg.norm(u)) + (c * dtheta[_FE])[:, None] * (v / np.linalg.norm(v))
        with jax.enable_x64(True):
            out.append(np.asarray(rot.quat_from_rotvec(rv)))
    return np.stack(out)


def _protocol(movement, n_trials, rng, fs, still_s, cal_s, trial_s, rest_s):
    """Motion and sample windows of a session: (motion, n_samples, still, hinge_cal, trials)."""
    m = _Motion()
    k_cal = int(round(still_s * fs))
    k = k_cal + int(round(cal_s * fs))
    _calibration(m, rng, k_cal / fs, k / fs)
    trials = []
    for _ in range(n_trials):
        k0 = k + int(round(rng.uniform(*rest_s) * fs))
        k = k0 + int(round(rng.uniform(*trial_s) * fs))
        _trial(m, rng, movement, k0 / fs, k / fs)
        trials.append((k0, k))
    n = k + int(round(rng.uniform(*rest_s) * fs))
    windows = np.array([0, k_cal]), np.array([k_cal, k_cal + int(round(cal_s * fs))])
    return m, n, *windows, np.array(trials, dtype=np.int64).reshape(-1, 2)


# --------------------------------------------------------------------------- kinematics
def _bucket(n, size=4096):
    """``n`` rounded up to a multiple of ``size``: the jitted stages see few distinct shapes."""
    return -(-n // size) * size


def _pad(x, m, axis=-1):
    """``x`` extended to length ``m`` along ``axis`` by repeating its last element."""
    width = [(0, 0)] * np.ndim(x)
    width[axis] = (0, m - np.shape(x)[axis])
    return np.pad(x, width, mode="edge")


@jax.jit
def _joint(q, w, dw, axis, th, dth, ddth):
    """Append joint ``R(axis, th)`` to a chain with orientation ``q`` and world rates ``w``, ``dw``.

    With the joint's world axis ``a = q axis``: ``w += th' a`` and ``dw += th'' a + th' (w x a)``
    (the axis turns with the chain before it), so for ``R_1(th_1) ... R_n(th_n)``
    ``w = sum th_i' a_i`` and ``w' = sum (th_i'' a_i + th_i' (w_i-1 x a_i))``, exactly.
    """
    a = rot.quat_rotate(q, axis)
    dw = dw + ddth[:, None] * a + dth[:, None] * rot.cross(w, a)
    w = w + dth[:, None] * a
    return rot.quat_mul(q, rot.quat_from_axis_angle(axis, th)), w, dw


def _chain(theta, dtheta, ddtheta):
    """Thigh and shank link orientations (link -> world) with world angular velocity and acceleration.

    Args:
        theta, dtheta, ddtheta: (6, N) chain angles (rad) and their time derivatives.

    Returns:
        ``[(q, w, w'), (q, w, w')]`` for the thigh link (after three angles) and the shank link.
    """
    n = theta.shape[1]
    state = (np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), np.zeros((n, 3)), np.zeros((n, 3)))
    links = []
    for i, axis in enumerate(_AXES):
        state = _joint(*state, axis, theta[i], dtheta[i], ddtheta[i])
        if i in (_TILT_Y, _AA):
            links.append(state)
    return links


@jax.jit
def _body_point(q, w, dw, r_body):
    """World offset ``r = q r_body`` of a point fixed in a rotating body, and ``w' x r + w x (w x r)``."""
    r = rot.quat_rotate(q, r_body)
    return r, rot.cross(dw, r) + rot.cross(w, rot.cross(w, r))


def gyro_from_quat(q, fs):
    """Constant sensor-frame rates carrying ``q_k`` to ``q_k+1``: ``2 log(q_k* ⊗ q_k+1) fs``, rad/s.

    Args:
        q: (N + 1, 4) sensor -> world quaternions.
        fs: sampling rate, Hz.

    Returns:
        (N, 3) angular rate in the sensor frame; ``q_k+1 = q_k ⊗ exp(w_k / fs)`` exactly.
    """
    return rot.quat_to_rotvec(rot.quat_mul(rot.quat_conj(q[:-1]), q[1:])) * fs


def dipole_field(p, position, moment):
    """Field of a magnetic dipole, uT: ``mu0/(4 pi) (3 r (m . r) / |r|^5 - m / |r|^3)``.

    Args:
        p: (..., 3) field points, m.
        position: (3,) dipole position, m.
        moment: (3,) dipole moment, A m^2.
    """
    r = p - position
    d = rot.safe_norm(r, keepdims=True)
    return 0.1 * (3 * r * rot.dot(r, moment)[..., None] / d**5 - moment / d**3)  # mu0/4pi = 1e-7 T m/A


@jax.jit
def _readings(q_link, mount, pos, acc, b_earth, dipole_pos, dipole_m, fs):
    """Error-free readings of one IMU, sensor frame, from its link's motion ((N + 1)-long inputs).

    Args:
        q_link: (N + 1, 4) link -> world; mount: (4,) sensor -> link.
        pos, acc: (N + 1, 3) IMU position (m) and acceleration (m/s^2), world.
        b_earth: (3,) uT; dipole_pos: (3,) m; dipole_m: (3,) A m^2; fs: Hz.

    Returns:
        ``quat`` (N + 1, 4) sensor -> world, and over the first N samples ``gyr`` (rad/s),
        ``acc`` (specific force, m/s^2) and ``mag`` (uT).
    """
    q = rot.quat_mul(q_link, mount)
    qs = rot.quat_conj(q[:-1])
    f = acc[:-1] + jnp.array([0.0, 0.0, units.G])
    b = b_earth + dipole_field(pos[:-1], dipole_pos, dipole_m)
    return {
        "quat": q,
        "gyr": gyro_from_quat(q, fs),
        "acc": rot.quat_rotate(qs, f),
        "mag": rot.quat_rotate(qs, b),
    }


def _true_imus(theta, dtheta, ddtheta, mount, lever, b_earth, dipole_pos, dipole_m, fs):
    """Error-free readings of both IMUs (see :func:`_readings`) from (6, N + 1) chain angles."""
    (q_t, w_t, dw_t), (q_s, w_s, dw_s) = _chain(theta, dtheta, ddtheta)
    r_knee, acc_knee = _body_point(q_t, w_t, dw_t, np.asarray(KNEE_OFFSET_M))  # about the base pivot
    arm_t, acc_t = _body_point(q_t, w_t, dw_t, lever[0])
    arm_s, acc_s = _body_point(q_s, w_s, dw_s, lever[1])
    field = (b_earth, dipole_pos, dipole_m, fs)
    return (
        _readings(q_t, mount[0], r_knee + arm_t, acc_knee + acc_t, *field),
        _readings(q_s, mount[1], r_knee + arm_s, acc_knee + acc_s, *field),
    )


def _random_quat(rng):
    """Uniformly distributed random rotation."""
    u = rng.standard_normal(4)
    return u / np.linalg.norm(u)


def _lever(rng, up):
    """Random IMU position on a link (m, link frame), above (``up``) or below the knee."""
    u = rng.standard_normal(3)
    u /= np.linalg.norm(u)
    u[2] = abs(u[2]) if up else -abs(u[2])
    return rng.uniform(*LEVER_ARM_M) * u


# --------------------------------------------------------------------------- sensor errors
def _imu_errors(x, rng, fs, noise, bias, bias_rw, scale, misalign):
    """``(I + S + M) x + b0 + b_rw(t) + n`` for (N, 3) true readings ``x``."""
    n = len(x)
    gain = np.eye(3) + np.diag(scale * rng.standard_normal(3))
    gain += misalign * rng.standard_normal((3, 3)) * (1 - np.eye(3))
    b0 = bias * rng.standard_normal(3)
    walk = np.cumsum(bias_rw / np.sqrt(fs) * rng.standard_normal((n, 3)), axis=0)
    return x @ gain.T + b0 + walk + noise * np.sqrt(fs) * rng.standard_normal((n, 3))


def vendor_orientation(q_true, fs, rng, profile, heading=None):
    """Orientation as the vendor's filter delivers it: ``q_err(t) ⊗ q_true(t)`` (see module doc).

    Args:
        q_true: (N, 4) true sensor -> world quaternions.
        fs: sampling rate, Hz.
        rng: ``numpy.random.Generator`` for this IMU's errors.
        profile: :class:`SensorProfile` (``vendor_*`` fields).
        heading: optional (N,) heading of the vendor's world about the true vertical, rad, in
            place of the profile's drawn offset, drift and random walk (a 9D filter's, which takes
            its north from the local magnetic field). The draws are made all the same, so the
            tilt errors are the same with or without it.

    Returns:
        (N, 4) sensor -> vendor-world quaternions, the vendor world being the true world rotated
        by a heading offset and drift about the vertical and a small, slowly varying tilt.
    """
    n = len(q_true)
    t = np.arange(n) / fs
    psi = (
        rng.uniform(-1.0, 1.0) * profile.vendor_heading_offset
        + rng.choice([-1.0, 1.0]) * rng.uniform(*profile.vendor_heading_drift) * t
        + np.cumsum(profile.vendor_heading_rw / np.sqrt(fs) * rng.standard_normal(n))
    )
    if heading is not None:
        psi = np.broadcast_to(np.asarray(heading, np.float64), (n,))
    amp = rng.uniform(0.5, 1.0, (2, 3)) * profile.vendor_tilt / (3 * np.sqrt(2))  # |tilt| <= vendor_tilt
    freq = rng.uniform(1 / 600, 1 / 60, (2, 3))
    phase = rng.uniform(0, 2 * np.pi, (2, 3))
    tilt = np.einsum("ij,ijn->ni", amp, np.sin(2 * np.pi * freq[..., None] * t + phase[..., None]))
    m = _bucket(n)
    padded = (_pad(x, m, axis=0) for x in (q_true, psi, np.pad(tilt, ((0, 0), (0, 1)))))
    with jax.enable_x64(True):
        return np.asarray(_rotate_world(*padded))[:n]


@jax.jit
def _rotate_world(q, psi, tilt):
    """``q_tilt ⊗ q_z(psi) ⊗ q``: ``q``'s world frame turned by ``psi`` about z, then tilted (rotvec)."""
    return rot.quat_mul(rot.quat_mul(rot.quat_from_rotvec(tilt), rot.quat_from_axis_angle(_EZ, psi)), q)


# --------------------------------------------------------------------------- session
def simulate_session(
    movement,
    n_trials=50,
    seed=0,
    fs=128.0,
    profile=None,
    *,
    still_s=10.0,
    cal_s=25.0,
    trial_s=(10.5, 13.5),
    rest_s=(3.0, 5.0),
    body=None,
):
    """Simulate one testing session of the knee analog (Section 2.1), deterministic from ``seed``.

    Args:
        movement: one of :data:`MOVEMENTS`.
        n_trials: number of trials after the functional alignment movements.
        seed: int; seeds independent streams for the motion, the mounting, the environment and
            each IMU's errors, so e.g. :meth:`SensorProfile.ideal` and the default see the same
            motion and mounting, and the motion of the first trials does not depend on ``n_trials``.
        fs: sampling rate, Hz.
        profile: :class:`SensorProfile`; default ``SensorProfile()``.
        still_s: still period, s.
        cal_s: flexion-only calibration movement, s.
        trial_s: range of trial durations, s.
        rest_s: range of the rests before and after each trial, s.
        body: :class:`BodyProfile` for a human knee with skin-mounted IMUs (screw-home coupling,
            laxity, soft-tissue motion), drawn from its own random stream; ``None`` (default) is
            the rigid knee analog. Then ``truth_deg`` is the bone's motion and the extra keys
            ``sim_screw_home``, ``sim_varus_valgus`` hold the coupling drawn.

    Returns:
        The session as a dict of NumPy arrays in the NPZ contract of ``docs/CONVENTIONS.md``
        (gyro rad/s, acc m/s^2, mag uT, quaternions sensor -> own world, windows ``[start, stop)``
        in samples, ``truth_deg`` [FE, IE, AA] quantised to the encoder resolution), plus truth:

        * ``sim_true_thigh_quat``, ``sim_true_shank_quat`` (N, 4): sensor -> true world;
        * ``sim_mount_thigh_quat``, ``sim_mount_shank_quat`` (4,): sensor -> link (anatomical);
        * ``sim_hinge_thigh``, ``sim_hinge_shank`` (3,): the FE axis (link ``x``), sensor frame;
        * ``sim_superior_thigh``, ``sim_superior_shank`` (3,): link ``z``, sensor frame;
        * ``sim_lever_thigh``, ``sim_lever_shank`` (3,): IMU position from the knee, m, link frame;
        * ``sim_dipole_position`` (3,) m, ``sim_dipole_moment`` (3,) A m^2;
        * ``sim_movement``, ``sim_seed``.
    """
    if movement not in MOVEMENTS + EXTRA_MOVEMENTS:
        raise ValueError(f"movement must be one of {MOVEMENTS + EXTRA_MOVEMENTS}, got {movement!r}")
    profile = SensorProfile() if profile is None else profile
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(7)]
    r_motion, r_mount, r_env, r_imu, r_ven = rngs[0], rngs[1], rngs[2], rngs[3:5], rngs[5:7]
    motion, n, still, hinge_cal, trials = _protocol(
        movement, n_trials, r_motion, fs, still_s, cal_s, trial_s, rest_s
    )
    r_body = np.random.default_rng(np.random.SeedSequence([int(seed), 0xB0D7]))
    coupling = _couple_body(motion, r_body, body) if body is not None else None
    # one more sample for the gyro; padded (at rest) to a bucket so that jit compilations are reused
    theta, dtheta, ddtheta = _pad(motion.evaluate(n + 1, fs), _bucket(n + 1))

    mount = np.stack([_random_quat(r_mount), _random_quat(r_mount)])
    lever = np.stack([_lever(r_mount, up=True), _lever(r_mount, up=False)])
    # skin-mounted IMUs: a per-sample rotation relative to the bone before the mounting
    mount_t = mount
    if body is not None:
        sta = _tissue_motion(r_body, body, theta, dtheta)
        with jax.enable_x64(True):
            mount_t = np.asarray(rot.quat_mul(sta, mount[:, None]))
    azimuth, rho = r_env.uniform(0, 2 * np.pi), 0.3 * np.sqrt(r_env.uniform())  # in a 0.3 m disc
    depth = r_env.uniform(*profile.dipole_depth)
    dipole_pos = np.array([rho * np.cos(azimuth), rho * np.sin(azimuth), -depth])
    u = r_env.standard_normal(3)
    dipole_m = profile.dipole_moment * u / np.linalg.norm(u)
    dip = profile.earth_dip
    b_earth = profile.earth_field * np.array([np.cos(dip), 0.0, -np.sin(dip)])
    with jax.enable_x64(True):  # float64 throughout: the gyro must integrate back exactly
        imus = _true_imus(theta, dtheta, ddtheta, np.asarray(mount_t), lever, b_earth, dipole_pos, dipole_m, fs)
        imus = jax.tree.map(lambda x: np.asarray(x)[:n], imus)
        axes = np.asarray(rot.quat_rotate(rot.quat_conj(mount[:, None]), np.stack([_EX, _EZ])))
    p = profile
    errors = {  # (noise density, constant bias, bias random walk, scale, misalignment) per sensor
        "gyr": (p.gyr_noise, p.gyr_bias, p.gyr_bias_rw, p.gyr_scale, p.gyr_misalign),
        "acc": (p.acc_noise, p.acc_bias, 0.0, p.acc_scale, p.acc_misalign),
        "mag": (p.mag_noise, p.mag_hard_iron, 0.0, 0.0, 0.0),
    }
    out = {"fs": np.float64(fs)}
    for i, seg in enumerate(("thigh", "shank")):
        for kind, err in errors.items():
            out[f"{seg}_{kind}"] = _imu_errors(imus[i][kind], r_imu[i], fs, *err)
        out[f"{seg}_quat"] = vendor_orientation(imus[i]["quat"], fs, r_ven[i], profile)
        out[f"sim_true_{seg}_quat"] = imus[i]["quat"]
        out[f"sim_mount_{seg}_quat"] = mount[i]
        out[f"sim_hinge_{seg}"], out[f"sim_superior_{seg}"] = axes[i]
        out[f"sim_lever_{seg}"] = lever[i]

    res = ENCODER_RESOLUTION_DEG
    out["still"], out["hinge_cal"], out["trials"] = still, hinge_cal, trials
    out["truth_deg"] = np.round(units.rad2deg(theta[_FE:, :n].T) / res) * res
    out["sim_dipole_position"], out["sim_dipole_moment"] = dipole_pos, dipole_m
    out["sim_movement"], out["sim_seed"] = np.array(movement), np.array(int(seed))
    if coupling is not None:
        out["sim_screw_home"], out["sim_varus_valgus"] = np.float64(coupling[0]), np.float64(coupling[1])
    return out


def _stored(key, value):
    """``value`` in its NPZ dtype: ``fs`` float64, other floats float32, integers int64."""
    v = np.asarray(value)
    if key == "fs":
        return v.astype(np.float64)
    if v.dtype.kind == "f":
        return v.astype(np.float32)
    return v.astype(np.int64) if v.dtype.kind in "iu" else v


def save_session(path, session):
    """Write ``session`` to ``path`` as a compressed NPZ, atomically (temp file + ``os.replace``).

    Floating-point arrays are stored as float32 (signals and truth alike; ``truth_deg`` keeps its
    0.0003 deg grid to within 1e-5 deg), ``fs`` as float64, integers as int64.
    """
    atomic_write(path, lambda fh: np.savez_compressed(fh, **{k: _stored(k, v) for k, v in session.items()}), binary=True)
