"""Human-leg simulator: thigh and shank IMUs on a walking, squatting, landing person, with known truth.

Where :mod:`kneejax.sim` simulates the paper's knee analog (a hand-held serial chain), this module
moves a person's leg through everyday and sports movements, so that calibration from ordinary
movement and corrections that must hold through walking can be measured against a known truth.
Sensor errors (:class:`kneejax.sim.SensorProfile`, ``_imu_errors``), the vendor orientation model
(:func:`kneejax.sim.vendor_orientation`), the gyro from consecutive quaternions
(:func:`kneejax.sim.gyro_from_quat`) and :func:`kneejax.sim.save_session` are kneejax.sim's own.

The body (world: ``z`` up, ``x`` magnetic north; segment frames as ``docs/CONVENTIONS.md``)
--------------------------------------------------------------------------------------------
Every segment frame has ``X`` to the body's left, ``Y`` posterior, ``Z`` up in the standing pose::

    R_W/pelvis = Rz(psi) Rz(rot) Ry(obliquity) Rx(tilt)                 (heading psi: walking path)
    R_W/thigh  = R_W/pelvis Rz(hip_rot) Ry(hip_abd) Rx(-hip_flex) Rz(k) Ry(e)  (e: hinge frontal tilt,
                                                                    k: the knee's turn, ``knee_turn``;
                                                                    in squats and sit-to-stand a hip
                                                                    rotation: KNEE_PLANE_MOVEMENTS)
    R_W/shank  = R_W/thigh  Rx(FE) Rz(IE) Ry(AA)                        (the knee, Eqs. 1-4 frames)

The thigh and shank frames are the *functional* anatomical frames of Eqs. 1-4: ``X`` the true
hinge (flexion) axis, ``Z`` the still-pose vertical made orthogonal to it (a hinge tilted by
``e`` in the frontal plane is exactly what Eqs. 1-4 build from a vertical and a hinge), so
``R_AT/AS = R_W/thigh^T R_W/shank = Rx(FE) Rz(IE) Ry(AA)`` decomposes back into the truth exactly.
The standing pose is FE = IE = AA = 0 with both segments vertical (up to ``e``).

Angles are generated as clinical right-knee angles (positive IE internal, AA abduction, hip
internal rotation and abduction); a ``side="left"`` leg is the mirror image (``M R M`` with
``M = diag(-1, 1, 1)``: the ``y`` and ``z`` rotations and the ``x`` offsets change sign), so that
``truth_deg`` is always in kneejax's computed convention (right-knee angles: on a left knee
positive IE is external rotation; ``kneejax.angles.knee_signs("left")`` turns it clinical).

The pelvis follows a path (walking, stairs, the flight of a drop landing) or, in closed-chain
movements (squats, sit-to-stand, the landing itself), is placed so that the ankle stays fixed on
the ground. IMU positions are differentiated twice numerically on a 4x finer grid (5-point
stencil, after a 4 ms Gaussian smoothing that stands for the foot's compliance at impacts), so
specific force and orientation agree to well below sensor noise; each IMU's gyro is
``2 log(q_k* ⊗ q_k+1) fs`` of its own orientation (exact by construction).

The knee (per subject, drawn from the seed; :class:`Subject`)
-------------------------------------------------------------
* FE: gait curves with a stance flexion of 12-22 deg and a swing peak of 55-68 deg, stride time,
  peaks and timing varying from cycle to cycle (2% / 6% / 1%); squats to 80-110 deg, etc.
* IE, coupled to FE (:func:`knee_coupling`): screw-home ``IE = s 20deg (1 - exp(-FE / 20deg)) + c FE``
  (s 0.3-0.55, c 0.03-0.07: internal with flexion, most of it in the first 20-30 deg, so 4.4-8.4
  deg of external rotation over the last 20 deg of extension), plus a stance-phase rotation and
  load-dependent laxity; about 10-15 deg of IE range in gait.
* AA, coupled to FE (``c_aa FE``, c_aa 0.04-0.10, random sign: varus or valgus coupling), a stance
  "thrust" and laxity: about 5-10 deg of AA range in gait. In landings a valgus that grows with
  the flexion since contact (``landing_valgus`` 0.06-0.14 deg per deg, +-30% per landing).
* ``beyond_fe="gait_lab"`` (:data:`BEYOND_FE`) adds IE and AA that do not come with FE: each
  person's waves through the gait cycle (:func:`_beyond_fe`), a bump at each landing
  (:func:`_landing_beyond_fe`) and the IE of a turn over the planted foot (:func:`_turn_ie`).
* Soft tissue: each IMU rotates relative to its bone, a damped oscillation excited at each heel
  strike / landing (thigh 8-14 Hz, 0.5-2 deg; shank 12-20 Hz, about half), about a random axis.
* ``loose_strap`` (deg): a persistent oscillation of one IMU (``strap_segment``) about one axis
  fixed in the sensor frame (the segment's long axis as the strap lets the IMU roll about it) at
  ``strap_hz``, during every movement bout (not in the still stand).
* IMUs on the lateral thigh (40-60% down) and lateral shank (20-40% down), 4-8 cm off the bone
  axis; the sensor's ``z`` within 15 deg of the skin's outward normal and turned about it
  uniformly at random (``mount="lateral"``) or uniformly random (``mount="random"``).

The truth
---------
``truth="functional"``: the bone angles in the functional frames above. The two other truths are a
lab's: its segment frames are constant rotations ``O_thigh``, ``O_shank`` of the functional ones
(``O``'s columns are the lab's ``X``, ``Y``, ``Z`` in functional coordinates; right-knee form,
mirrored for a left knee as ``M O M``), and its knee angles are those of
``O_thigh^T R_AT/AS O_shank`` in the same ``Rx(FE) Rz(IE) Ry(AA)`` decomposition.

* ``truth="lab"``: frames from anatomical landmarks as labs build them (Grood & Suntay 1983; Wu et
  al. 2002): femur ``Z`` from the knee centre (mid-epicondyles) to the hip joint centre, ``X``
  the epicondylar line made orthogonal to it; tibia ``Z`` from the mid-malleoli to the knee centre,
  ``X`` the knee's medio-lateral line made orthogonal to it. Per person and segment
  (:func:`landmark_frame`, drawn in :func:`draw_subject`): the lab's ``X`` 6-17 deg from the
  functional flexion axis (:data:`LAB_X_OFFSET_DEG`; palpated epicondyles vs the functional axis),
  2.8-4.0 deg above the horizontal at the stand (:data:`LAB_X_ELEVATION_DEG`; the coronal
  inclination of the mechanical axis in stance), ``Z`` 2.8-4.5 deg from gravity there
  (:data:`LAB_Z_TILT_DEG`: that coronal tilt and a sagittal lean). The misplacement turns both
  segments' ``X`` the same way about the vertical, and both ``Z`` lean alike (the same knee
  landmarks; a knee the lab sees straight at the stand). By default that way is each person's
  own, drawn at random (people from many labs); ``lab_turn=+1`` or ``-1`` makes it one lab's,
  the same for all its people (:data:`LAB_TURNS`; mirrored on a left knee), so that a convention
  learned on some of them carries to the rest, as it does on real recordings. Not zeroed at the
  stand: a lab reports its static trial's angles as they come.
* ``truth="mocap"``: the earlier, smaller marker-model convention: ``O = exp(r)`` (thigh),
  ``exp(r + d)`` (shank), ``r`` a population offset (``mocap_offset_deg``, right knee) plus
  per-subject scatter (``mocap_scatter_deg`` per axis), ``d`` a small per-segment difference,
  angles zeroed at the standing pose.

All three are always stored (``sim_truth_functional_deg``, ``sim_truth_lab_deg``,
``sim_truth_mocap_deg``); ``truth`` picks the one in ``truth_deg``.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import jax
import numpy as np

from . import rotations as rot
from . import sim, units

#: a scalar option: an int is as good as a float (the checks of the test run are strict)
Number = float | int
#: movements :func:`simulate_human` knows
HUMAN_MOVEMENTS = ("walking", "squats", "sit_to_stand", "stairs", "drop_landing", "cutting")
#: default duration (s) of the movement part of each protocol
DEFAULT_DURATION_S = {"walking": 60.0, "squats": 40.0, "sit_to_stand": 40.0, "stairs": 60.0, "drop_landing": 45.0, "cutting": 50.0}
#: the shortest ``duration_s`` that holds one bout of each movement, s
MIN_DURATION_S = {"walking": 4.0, "squats": 3.0, "sit_to_stand": 8.0, "stairs": 16.0, "drop_landing": 8.0, "cutting": 14.0}
#: sensor profiles by name (``sensors=``)
SENSORS = ("consumer", "opal", "ideal")
#: oversampling of the kinematics grid for the numerical accelerations
OVERSAMPLE = 4
#: population offset of a lab's marker-model knee frames from the functional ones, right knee,
#: rotation vector in deg (thigh frame): a few degrees, mostly about the vertical and AP axes
MOCAP_OFFSET_DEG = (0.5, 2.5, 4.0)
#: the landmark frames of ``truth="lab"``, (low, high) deg, drawn uniformly per person and segment:
#: the angle between the lab's X and the functional flexion axis,
LAB_X_OFFSET_DEG = (6.0, 17.0)
#: at most this far apart between a person's thigh and shank (the same knee's landmarks serve both),
LAB_X_OFFSET_SPREAD_DEG = 5.0
#: turned about the vertical each person's own way (``lab_turn=None``) or, for every person of one
#: lab, one way (``lab_turn``, right knee, +1: counter-clockwise seen from above, the medial end
#: posterior; -1 the medial end anterior): one protocol, palpated the same way by the same
#: examiners, misplaces the landmarks alike; by name, for command lines,
LAB_TURNS = {"person": None, "medial-posterior": 1.0, "medial-anterior": -1.0}
#: the lab's X above the horizontal at the stand (the coronal tilt its Z gives it),
LAB_X_ELEVATION_DEG = (2.8, 4.0)
#: and the lab's Z from gravity at the stand: its coronal tilt (the X's elevation) and a sagittal
#: lean common to both segments, up to the largest that keeps Z within the range at every elevation
LAB_Z_TILT_DEG = (2.8, 4.5)
_LAB_LEAN_MAX = np.arccos(np.cos(np.radians(LAB_Z_TILT_DEG[1])) / np.cos(np.radians(LAB_X_ELEVATION_DEG[1])))
#: the scale of the screw-home coupling, rad: most of it within the first 20 deg of flexion
SCREW_HOME_SCALE = 20 * (np.pi / 180.0)
#: the events :func:`simulate_human` returns (``sim_<name>``, sample indices): heel strikes and
#: toe-offs of the gait strides (walking, stairs, the runs of cutting), landing contacts (the drop
#: landing's touch-down, the cut's plant)
EVENTS = ("initial_contact", "toe_off", "landing_contact")
#: the toe-off's phase in the gait cycle (heel strike at 0): walking 62% (Perry & Burnfield 2010),
#: where the simulated knee has flexed to about 37 deg, as a knee does at toe-off
TOE_OFF_PHASE = 0.62
#: and a run's (stance about 38% of the stride at 3 m/s; Novacheck 1998)
RUN_TOE_OFF_PHASE = 0.38
#: a cut's plant: the foot on the ground this long (s) from its contact (Besier et al. 2001: 0.2-0.3 s)
PLANT_S = 0.25
#: when a foot leaves the ground, the pelvis's velocity blends from the closed chain's into the
#: movement's over this long (s), smoothly (C2), so that the release is no impact
RELEASE_S = 0.15
#: truths :func:`simulate_human` writes (``truth=``)
TRUTHS = ("functional", "lab", "mocap")
#: the heading of each IMU's vendor world (``vendor_heading=``): ``"own"``, each filter's own (a
#: 6D filter's, or a 9D one's away from any common north: an offset, a drift and a random walk,
#: :func:`kneejax.sim.vendor_orientation`); ``"field"``, a 9D filter's that takes north from the
#: local magnetic field, so both worlds share the earth's north up to what the field's disturbance
#: turns it by at each IMU (as the vendor's 9D orientations of a lab recording share one world)
VENDOR_HEADINGS = ("own", "field")
#: the frontal plane of gait (``frontal=``), each a person's hip adduction in loading response, hip
#: abduction in swing and pelvic obliquity: ``"small"``, :data:`FRONTAL_SMALL_DEG` for everyone,
#: which nearly cancel in the thigh's frontal angle in the world (its hinge then tilts by under
#: 0.6 deg RMS beyond its own swing, docs/human.md); ``"gait_lab"``, each person's own, drawn at
#: the amplitudes gait labs report (hip adduction up to about 10 deg in loading response,
#: abduction about 5 in swing, pelvic obliquity about +-4: Kadaba et al. 1990, Perry & Burnfield
#: 2010; :func:`draw_subject`)
FRONTALS = ("small", "gait_lab")
#: the ``"small"`` frontal plane, deg: hip adduction, hip abduction, pelvic obliquity
FRONTAL_SMALL_DEG = (4.0, 3.0, 3.0)
#: the knee's IE and AA beyond flexion (``beyond_fe=``): ``"small"``, what the gait adds to the
#: couplings with FE (a stance IE wave, load-dependent laxity): 7-52% of the truth's SD lies beyond
#: a cubic in FE on simulated walking, where a lab's truth on real walking has 69-99% (docs/human.md,
#: "IE and AA beyond flexion"); ``"gait_lab"``, each person's own IE and AA waves through the gait
#: cycle and at each landing, not locked to FE (:func:`_beyond_fe`), at :data:`BEYOND_FE_SD_DEG`
BEYOND_FE = ("small", "gait_lab")
#: their SD over a gait cycle, (low, high) deg, drawn per person: IE, AA. What a lab's truth shows
#: on real walking beyond FE (gaittoolbox, Vicon: IE 3.3-4.0, AA 3.0-3.4), which skin-marker and
#: bone-pin studies put at the size of the IE / AA motion itself (Reinschmidt et al. 1997; Benoit
#: et al. 2006); the IMUs see it as the lab does (on the held-back sports recordings constant frames
#: fit the lab's truth to 0.5-0.8 deg)
BEYOND_FE_SD_DEG = ((2.0, 4.5), (1.5, 3.5))
#: the harmonics of the gait cycle the waves are made of, and their relative weights
BEYOND_FE_HARMONICS = (1.0, 0.7, 0.4)
#: the share of the pelvis's turn over a stance that the knee takes as IE (the foot stays planted),
#: (low, high) per person: a 180 deg turn in 2-3 s then gives 8-17 deg; the real walking's 180 deg
#: turn in about 2 s gives both knees about 20 deg, internal on the knee inside the turn, external
#: outside it, in the Vicon truth and the IMUs alike (docs/human.md)
BEYOND_FE_TURN = (0.2, 0.4)
#: and at most about this much, rad (a soft limit, ``L tanh(x / L)``): beyond it the foot pivots
#: rather than the knee (a cut's 45-90 deg change of direction over one stance)
TURN_IE_LIMIT = 20 * (np.pi / 180.0)
#: the knee's flexion axis against the hip's (``knee_turn=``): ``"none"``, the thigh swings about
#: the knee's own flexion axis, as the functional frames were built; ``"gait_lab"``, each person's
#: femur turned about its long axis from the hip's flexion axis by :data:`KNEE_TURN_DEG` (the mean
#: transverse hip angle of their gait, femoral anteversion: the thigh swings in the plane of
#: progression while the knee's axis points its own way, the feet in or out with it), so that the
#: thigh's swing plane is not across the knee's axis
KNEE_TURNS = ("none", "gait_lab")
#: that turn, (low, high) deg, internal positive, drawn uniformly per person (both knees alike,
#: mirrored): normative gait data put the mean transverse hip angle within about +-10 deg and its
#: spread between people at several degrees (Kadaba et al. 1990)
KNEE_TURN_DEG = (-12.0, 12.0)
#: the movements whose thigh flexes in the knee's plane, whatever the knee's turn: with the feet
#: planted and the knees over the toes (a squat, rising from a chair) hip, knee and ankle flex
#: about parallel axes, so the turn is the whole leg's plane (``k`` added to the hip's rotation; the
#: standing pose is the femur's turn's). In gait, landings and cuts the thigh swings in the plane of
#: progression
KNEE_PLANE_MOVEMENTS = frozenset({"squats", "sit_to_stand"})
#: a 9D filter's magnetic time constant, s: the heading follows the local field's through a
#: low-pass this long (Gaussian, this standard deviation)
VENDOR_MAG_TAU_S = 1.0

_D = np.pi / 180.0
_G = units.G


class Subject(NamedTuple):
    """One person, drawn from a seed (:func:`draw_subject`); lengths m, angles rad, times s."""

    thigh_len: float
    shank_len: float
    hip_half_width: float
    stride_s: float
    speed: float
    fe_stance: float
    fe_swing: float
    fe_heel: float
    screw_home: float
    ie_per_fe: float
    aa_per_fe: float
    ie_stance: float
    aa_thrust: float
    laxity_ie: float
    laxity_aa: float
    hinge_tilt: float
    squat_depth: float
    wobble_thigh: tuple  # (amplitude rad, frequency Hz, damping ratio)
    wobble_shank: tuple
    mocap_rotvec: np.ndarray  # (2, 3) rad: thigh, shank marker-model offsets, right-knee form
    lab_frames: np.ndarray  # (2, 3, 3): thigh, shank landmark frames in functional coordinates, right knee
    landing_valgus: float  # valgus per flexion since contact in landings, rad/rad
    frontal_deg: tuple  # (hip adduction in loading response, hip abduction in swing, pelvic obliquity), deg
    beyond_fe_sd: tuple  # (IE, AA) SD over a gait cycle of their waves beyond FE, rad (0: ``beyond_fe="small"``)
    beyond_fe_wave: np.ndarray  # (2, harmonics, 2): IE, AA waves' cosine and sine weights (:func:`_beyond_fe`)
    beyond_fe_turn: float  # the share of a turn over a stance the knee takes as IE (:func:`_turn_ie`; 0: ``"small"``)
    knee_turn: float  # the femur's turn from the hip's flexion axis, rad, internal + (``knee_turn="gait_lab"``; else 0)


def draw_subject(seed: int, mocap_offset_deg=MOCAP_OFFSET_DEG, mocap_scatter_deg: Number = 1.5, lab_turn: float | None = None,
                 lab_x_offset_deg=LAB_X_OFFSET_DEG) -> Subject:
    """A subject from ``seed`` (the same person whichever ``side`` is simulated), measured by a lab
    whose landmark frames turn ``lab_turn`` about the vertical (:data:`LAB_TURNS`), their ``X``
    ``lab_x_offset_deg`` (low, high) from the flexion axis (:func:`_draw_lab_frames`)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5B1EC7]))
    height = rng.uniform(1.55, 1.95)
    r = rng.uniform
    pop = np.asarray(mocap_offset_deg, float) * _D
    off = pop + mocap_scatter_deg * _D * rng.standard_normal(3)
    diff = 0.5 * _D * rng.standard_normal(3)
    # keyword order is draw order; later draws go after these, so that a seed keeps its person
    base = dict(
        thigh_len=0.245 * height * r(0.95, 1.05),
        shank_len=0.246 * height * r(0.95, 1.05),
        hip_half_width=0.09 * height / 1.75,
        stride_s=r(0.98, 1.2),
        speed=r(1.1, 1.5) * height / 1.75,
        fe_stance=r(12, 22) * _D,
        fe_swing=r(55, 68) * _D,
        fe_heel=r(2, 6) * _D,
        screw_home=r(0.3, 0.55),
        ie_per_fe=r(0.03, 0.07),
        aa_per_fe=rng.choice([-1.0, 1.0]) * r(0.04, 0.10),
        ie_stance=r(2, 4) * _D,
        aa_thrust=r(0.5, 2.0) * _D,
        laxity_ie=r(1.0, 2.5) * _D,
        laxity_aa=r(0.5, 1.2) * _D,
        hinge_tilt=r(-3, 3) * _D,
        squat_depth=r(80, 110) * _D,
        wobble_thigh=(r(0.5, 2.0) * _D, r(8, 14), r(0.15, 0.3)),
        wobble_shank=(r(0.25, 1.0) * _D, r(12, 20), r(0.15, 0.3)),
        mocap_rotvec=np.stack([off, off + diff]),
    )
    lab = _draw_lab_frames(rng, base["hinge_tilt"], lab_turn, lab_x_offset_deg)
    later = dict(landing_valgus=r(0.06, 0.14), frontal_deg=(r(7, 11), r(4, 7), r(3, 5)))
    beyond_sd = tuple(r(lo, hi) * _D for lo, hi in BEYOND_FE_SD_DEG)
    wave = rng.standard_normal((2, len(BEYOND_FE_HARMONICS), 2)) * np.asarray(BEYOND_FE_HARMONICS)[:, None]
    return Subject(**base, lab_frames=lab, **later, beyond_fe_sd=beyond_sd, beyond_fe_wave=wave, beyond_fe_turn=r(*BEYOND_FE_TURN), knee_turn=r(*KNEE_TURN_DEG) * _D)


def _draw_lab_frames(rng, hinge_tilt: float, lab_turn: float | None = None, x_offset_deg=LAB_X_OFFSET_DEG) -> np.ndarray:
    """A person's thigh and shank landmark frames, (2, 3, 3), right knee (:func:`landmark_frame`).

    The offset of ``X`` from the flexion axis uniform in ``x_offset_deg`` (low, high; by default
    :data:`LAB_X_OFFSET_DEG`) for the thigh, the
    shank's uniform within :data:`LAB_X_OFFSET_SPREAD_DEG` of it (and in the range), both turned the
    same way about the vertical: the same knee's landmarks serve both, so the lab's standing knee
    has a few degrees of IE, not tens. That way is the person's own, drawn +-1 at random (``None``:
    people measured by many labs), or one lab's, ``lab_turn`` (+1 or -1, the sense of
    :func:`landmark_frame`'s ``turn``). The person's draw is made either way, so that a seed keeps
    its person. ``X``'s elevation at the stand uniform in
    :data:`LAB_X_ELEVATION_DEG` per segment; one sagittal lean of both ``Z`` (uniform within
    +-``_LAB_LEAN_MAX``): the lab sees the standing knee straight, as the functional frames do, so
    that its FE differs from theirs by cross-talk only.
    """
    own_turn = rng.choice([-1.0, 1.0])
    if lab_turn not in LAB_TURNS.values():
        raise ValueError(f"lab_turn must be one of {sorted(LAB_TURNS.values(), key=str)} (sim_human.LAB_TURNS), got {lab_turn!r}")
    turn = own_turn if lab_turn is None else float(lab_turn)
    lean = rng.uniform(-_LAB_LEAN_MAX, _LAB_LEAN_MAX)
    lo, hi = (float(v) for v in x_offset_deg)
    if not 0.0 <= lo <= hi <= 45.0:
        raise ValueError(f"lab_x_offset_deg must be (low, high) with 0 <= low <= high <= 45 deg, got {tuple(x_offset_deg)!r}")
    x_thigh = rng.uniform(lo, hi)
    x_shank = rng.uniform(max(lo, x_thigh - LAB_X_OFFSET_SPREAD_DEG), min(hi, x_thigh + LAB_X_OFFSET_SPREAD_DEG))
    frames = [landmark_frame(x * _D, rng.uniform(*LAB_X_ELEVATION_DEG) * _D, lean, hinge_tilt, turn) for x in (x_thigh, x_shank)]
    return np.stack(frames)


def landmark_frame(x_offset, x_elevation, z_lean, hinge_tilt, turn=1.0) -> np.ndarray:
    """A lab's landmark segment frame as a rotation of the functional frame (right leg).

    Built in the standing pose, where the functional frame is ``Ry(hinge_tilt)`` in a world with
    ``z`` up and the body's left along ``x``: the lab's ``X`` is ``x_elevation`` above the
    horizontal (its medial end up: the mechanical axis in stance leans with its top lateral,
    Moreland et al. 1987) and ``x_offset`` from the functional flexion axis, turned about the
    vertical counter-clockwise seen from above for ``turn=+1`` (its medial end posterior), clockwise
    for -1; ``Z`` is orthogonal to it, the vertical made orthogonal to ``X`` then leant forward
    about ``X`` by ``z_lean`` (anterior at the top for ``z_lean > 0``), so that it is
    ``arccos(cos z_lean cos x_elevation)`` from gravity; ``Y = Z x X``.

    Args:
        x_offset, x_elevation, z_lean, hinge_tilt: rad; ``x_offset >= |x_elevation + hinge_tilt|``
            (else the closest such ``X``).
        turn: +1 or -1.

    Returns:
        ``O`` (3, 3): the lab's ``X``, ``Y``, ``Z`` as columns in functional coordinates
        (``R_functional/lab``): ``R_W/lab = R_W/functional O``.
    """
    e, el = hinge_tilt, x_elevation
    c_turn = (np.cos(x_offset) + np.sin(el) * np.sin(e)) / (np.cos(el) * np.cos(e))
    phi = turn * np.arccos(np.clip(c_turn, -1.0, 1.0))
    x = np.array([np.cos(el) * np.cos(phi), np.cos(el) * np.sin(phi), np.sin(el)])
    up = np.array([0.0, 0.0, 1.0])
    u = (up - np.sin(el) * x) / np.cos(el)  # the vertical made orthogonal to X
    w = np.cross(x, u)  # anterior (-Y) for an X along the body's left
    z = np.cos(z_lean) * u + np.sin(z_lean) * w
    lab_world = np.stack([x, np.cross(z, x), z], axis=1)
    return _ry(np.asarray(e)).T @ lab_world


def knee_coupling(fe, screw_home: float, ie_per_fe: float, aa_per_fe: float):
    """IE and AA (rad) that come with flexion ``fe`` (rad), clinical right-knee sense.

    Screw-home (Hallen & Lindahl 1966; Freeman & Pinskerova 2005): the tibia rotates internally as
    the knee leaves full extension, most of it within the first 20 deg (:data:`SCREW_HOME_SCALE`),
    so that it turns externally over the last ~20 deg of extension; ``ie_per_fe`` a slower
    internal rotation through the rest of the range, ``aa_per_fe`` a linear varus (< 0) or valgus
    (> 0) coupling.

    Returns:
        ``(ie, aa)``, rad, shaped as ``fe``.
    """
    fe = np.asarray(fe, np.float64)
    ie = screw_home * SCREW_HOME_SCALE * (1 - np.exp(-fe / SCREW_HOME_SCALE)) + ie_per_fe * fe
    return ie, aa_per_fe * fe


def mirror_rotvec(rv):
    """The rotation vector of the mirror image (sagittal plane, ``x -> -x``): ``(x, -y, -z)``."""
    return np.asarray(rv) * np.array([1.0, -1.0, -1.0])


def mirror_matrix(R):
    """The rotation matrices (..., 3, 3) of the mirror image: ``M R M``, ``M = diag(-1, 1, 1)``
    (as :func:`mirror_rotvec` does to their rotation vectors)."""
    m = np.array([-1.0, 1.0, 1.0])
    return np.asarray(R) * m[:, None] * m[None, :]


def lab_angles(R_ts, o_thigh, o_shank, zero_at_stand: bool = False):
    """FE, IE, AA (rad) in a lab's segment frames: the decomposition of ``o_thigh^T R_ts o_shank``.

    Args:
        R_ts: (..., 3, 3) the knee's rotation in the functional frames (``R_AT/AS``).
        o_thigh, o_shank: (3, 3) the lab's frames in functional coordinates (columns X, Y, Z).
        zero_at_stand: subtract the angles of the standing pose (``R_ts = I``), as a lab that zeroes
            its angles at a static trial does.
    """
    out = decompose(_mm(o_thigh.T[None], R_ts, o_shank[None]))
    return out - decompose(o_thigh.T @ o_shank) if zero_at_stand else out


# --------------------------------------------------------------------------- the track
class _Track:
    """Per-sample kinematic inputs on the fine grid (angles rad, clinical right-leg sense)."""

    def __init__(self, n_fine, dt, r_beyond):
        self.n, self.dt = n_fine, dt
        self.r_beyond = r_beyond  # the generator of the IE / AA beyond FE (:func:`_beyond_fe`), the run's own
        self.t = np.arange(n_fine) * dt
        def z(*s):
            return np.zeros((n_fine, *s))

        self.psi = z()           # heading, rad
        self.pelvis = z(3)       # tilt (anterior +), obliquity, rotation
        self.hip = z(3)          # flexion, abduction, internal rotation
        self.knee = z(3)         # FE, IE (internal +), AA (abduction +)
        self.turn_ie = z()       # IE from turns over a planted foot, kneejax's computed sense (:func:`_turn_ie`)
        self.vel = z(3)          # pelvis velocity (world), m/s, where the pelvis leads
        self.offset = z(3)       # pelvis position offsets (bob, sway), m, world
        self.ankle_fixed = np.zeros(n_fine, bool)  # closed chain: the ankle stays where it is
        self.coupling = np.ones(n_fine)            # 0 where the knee is driven as a pure hinge
        self.active = z()        # movement envelope 0..1 with smooth ramps (the loose strap follows it)
        self.impacts = []        # (time s, scale) heel strikes / landings
        self.events = {k: [] for k in EVENTS}  # times s of the events the movement makes

    def idx(self, t0, t1):
        return slice(round(t0 / self.dt), round(t1 / self.dt))


def _vm(phase, centre, width):
    """Periodic bump ``exp((cos 2pi(phase - centre) - 1) / (2 pi width)^2)``, 1 at ``centre``."""
    return np.exp((np.cos(2 * np.pi * (phase - centre)) - 1.0) / (2 * np.pi * width) ** 2)


def _smoothstep(x):
    """C2 ramp 0 -> 1 on [0, 1] (``6x^5 - 15x^4 + 10x^3``)."""
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10 - 15 * x + 6 * x * x)


def _window(t, t0, t1, ramp):
    """1 inside [t0, t1], smooth ramps of ``ramp`` s inside the edges, 0 outside."""
    return _smoothstep((t - t0) / ramp) * _smoothstep((t1 - t) / ramp)


def _phase(rng, t, t0, t1, stride_s, cv=0.02):
    """Gait phase over [t0, t1] (cycles from 0), stride times varying by ``cv``; and heel-strike times."""
    n = int(np.ceil((t1 - t0) / stride_s)) + 2
    durs = stride_s * (1 + cv * rng.standard_normal(n))
    edges = t0 + np.concatenate([[0.0], np.cumsum(durs)])
    ph = np.interp(t, edges, np.arange(n + 1.0))
    return ph, edges[edges < t1]


def _blend(f, phase):
    """Per-cycle values ``f[k]`` (cycle ``k = floor(phase)``) blended smoothly (C2) into the next
    cycle's over each cycle: at the integer phases the blend is ``f[k]`` with zero slope."""
    k = np.clip(np.floor(phase).astype(int), 0, len(f) - 2)
    w = _smoothstep(phase - np.floor(phase))
    return f[k] * (1 - w) + f[k + 1] * w


def _per_cycle(rng, phase, cv, n_cycles):
    """A factor ``1 + cv N(0, 1)`` per cycle, blended smoothly (C2) from one cycle to the next."""
    return _blend(1 + cv * rng.standard_normal(n_cycles + 3), phase)


def _hermite_cycles(phase, knots, values, slopes_out, slopes_in):
    """Piecewise cubic Hermite curve over gait cycles: cycle ``k`` (``k = floor(phase)``) passes
    through ``values[k, j]`` at the cycle fraction ``knots[j]`` (``knots[0] = 0``, ``knots[-1] = 1``),
    leaving knot ``j`` with slope ``slopes_out[k, j]`` and reaching it with ``slopes_in[k, j]``
    (per cycle, value units per cycle)."""
    knots = np.asarray(knots)
    k = np.clip(np.floor(phase).astype(int), 0, values.shape[0] - 1)
    u = phase - np.floor(phase)
    j = np.clip(np.searchsorted(knots, u, side="right") - 1, 0, len(knots) - 2)
    h = knots[j + 1] - knots[j]
    x = (u - knots[j]) / h
    v0, v1 = values[k, j], values[k, j + 1]
    m0, m1 = slopes_out[k, j] * h, slopes_in[k, j + 1] * h
    x2, x3 = x * x, x * x * x
    return (2 * x3 - 3 * x2 + 1) * v0 + (x3 - 2 * x2 + x) * m0 + (-2 * x3 + 3 * x2) * v1 + (x3 - x2) * m1


#: the hip's sagittal swing peaks at this phase (Perry & Burnfield 2010: 85-90%), and retracts a few
#: degrees until the heel strikes
HIP_PEAK_PHASE = 0.9


def _hip_shape(phase):
    """The hip's flexion over a gait cycle in units of its amplitude about its mean: a cosine that
    peaks at :data:`HIP_PEAK_PHASE` (its trough half a cycle away)."""
    return np.cos(2 * np.pi * (phase - HIP_PEAK_PHASE))


def _hip_slope(phase):
    """:func:`_hip_shape`'s rate, per cycle."""
    return -2 * np.pi * np.sin(2 * np.pi * (phase - HIP_PEAK_PHASE))


def _gait(tr, rng, subj, t0, t1, *, stride_s, speed, fe_ic, knee, hip_amp=20 * _D, hip_mean=10 * _D, bob=0.02,
          turn=None, rise=0.0, ramp=1.2, impact=1.0, ie_extra=0.0, to_c=TOE_OFF_PHASE):
    """Gait cycles over [t0, t1] (walking, running, stairs): knee, hip, pelvis and path.

    The knee's FE is ``fe_ic`` (rad) at each heel strike (the integer phases) and passes through
    the key frames ``knee``, ``(phase, FE rad, slope rad/cycle, cv)`` in between, each key's
    excursion from ``fe_ic`` varying by ``cv`` from cycle to cycle (:func:`_hermite_cycles`). At a
    heel strike the knee turns at the rate the thigh does (it retracts from
    :data:`HIP_PEAK_PHASE` on): the shank's forward rotation ends at the contact, as a real
    shank's does, and turns back from there. ``turn``: (time, angle, duration) heading changes;
    ``rise``: vertical climb per stride (stairs), m. Toe-offs are at ``to_c`` after the heel
    strikes; both are recorded in ``tr.events`` where the bout's envelope is above one half (the
    strides of its ramps in and out are too small to be a stride).
    """
    sl = tr.idx(t0, t1)
    t = tr.t[sl]
    ph, strikes = _phase(rng, t, t0, t1, stride_s)
    nc = int(np.ceil(ph.max())) + 1
    env = _window(t, t0, t1, ramp)
    f_hip = 1 + 0.04 * rng.standard_normal(nc + 4)
    hip = hip_mean + hip_amp * _hip_shape(ph) * _blend(f_hip, ph)
    # the key frames per cycle, from one heel strike to the next; there the knee turns with the thigh
    kph = np.array([0.0] + [p for p, *_ in knee] + [1.0])
    excursion = [(v - fe_ic) * (1 + cv * rng.standard_normal(nc + 3)) for _, v, _, cv in knee]
    vals = fe_ic + np.stack([np.zeros(nc + 3), *excursion, np.zeros(nc + 3)], -1)
    s_out = np.tile([0.0] + [s for _, _, s, _ in knee] + [0.0], (nc + 3, 1))
    s_in = s_out.copy()
    at_strike = hip_amp * _hip_slope(1.0) * f_hip  # the thigh's rate at each heel strike, rad/cycle
    s_out[:, 0], s_in[:, -1] = at_strike[:-1], at_strike[1:]
    fe = _hermite_cycles(ph, kph, vals, s_out, s_in)
    tr.knee[sl, 0] += env * fe
    load = _vm(ph, 0.12, 0.06) + 0.8 * _vm(ph, 0.45, 0.06)  # double-hump vertical load in stance
    lax = _per_cycle(rng, ph, 1.0, nc) - 1.0
    lax2 = _per_cycle(rng, ph, 1.0, nc) - 1.0
    ie_free, aa_free = _beyond_fe(tr, subj, ph, nc)
    tr.knee[sl, 1] += env * (subj.ie_stance * np.sin(2 * np.pi * (ph - 0.1)) * _vm(ph, 0.3, 0.12) + subj.laxity_ie * lax * load + ie_extra
                             + ie_free)
    tr.knee[sl, 2] += env * (subj.aa_thrust * _vm(ph, 0.2, 0.07) + subj.laxity_aa * lax2 * load + aa_free)
    tr.hip[sl, 0] += env * hip
    adduction, abduction, obliquity = subj.frontal_deg
    tr.hip[sl, 1] += env * (-adduction * _D * _vm(ph, 0.25, 0.12) + abduction * _D * _vm(ph, 0.7, 0.1))
    tr.hip[sl, 2] += env * 4 * _D * np.cos(2 * np.pi * (ph - 0.2))
    tr.pelvis[sl, 0] += env * 2 * _D * np.cos(4 * np.pi * ph)
    tr.pelvis[sl, 1] += env * obliquity * _D * np.sin(2 * np.pi * ph)
    tr.pelvis[sl, 2] += env * 4 * _D * np.cos(2 * np.pi * ph)
    psi = tr.psi[sl]
    if turn:
        for tt, ang, dur in turn:
            psi = psi + ang * _smoothstep((t - tt) / dur)
    tr.psi[sl] = psi
    tr.psi[sl.stop:] = psi[-1]
    tr.turn_ie[sl] += env * _turn_ie(subj, t, ph, psi, to_c)
    v = speed * env
    fwd = np.stack([np.sin(psi), -np.cos(psi), np.zeros_like(psi)], -1)  # body -Y: Rz(psi) (0, -1, 0)
    tr.vel[sl] += v[:, None] * fwd
    tr.vel[sl, 2] += env * rise / stride_s
    lat = np.stack([np.cos(psi), np.sin(psi), 0 * psi], -1)  # body +X (left) in the world
    tr.offset[sl] += (env * bob * np.cos(4 * np.pi * (ph - 0.3)))[:, None] * np.array([0, 0, 1.0])
    tr.offset[sl] += (env * 0.02 * np.sin(2 * np.pi * ph))[:, None] * lat
    tr.active[sl] = np.maximum(tr.active[sl], env)
    for s in strikes:
        if t0 + 0.5 * ramp < s < t1 - 0.5 * ramp:
            tr.impacts.append((s, impact))
    toe_offs = np.interp(np.arange(len(strikes)) + to_c, ph, t, right=np.inf)  # the phase increases: invert it
    for name, at in (("initial_contact", strikes), ("toe_off", toe_offs)):
        inside = (at > t0) & (at < t1)
        strong = np.interp(at[inside], t, env) > 0.5
        tr.events[name].extend(at[inside][strong])
    return strikes


def _beyond_fe(tr, subj, ph, n_cycles):
    """IE and AA (rad, clinical right-knee sense) of a gait bout at phases ``ph`` that do not come with
    FE (``beyond_fe="gait_lab"``): each person's wave over the cycle, a sum of the cycle's first
    harmonics (:attr:`Subject.beyond_fe_wave`, scaled to the SD :attr:`Subject.beyond_fe_sd`), its
    amplitude varying by 25% from cycle to cycle, on a level that wanders by 40% of that SD (the
    foot's placement, laxity). Drawn from the track's own generator, so that the rest of the run
    keeps its draws; zeros where the person's SD is 0 (``"small"``)."""
    if not any(subj.beyond_fe_sd):
        return [np.zeros_like(ph)] * 2
    h = 2 * np.pi * np.arange(1, len(BEYOND_FE_HARMONICS) + 1)[:, None] * ph
    out = []
    for sd, w in zip(subj.beyond_fe_sd, subj.beyond_fe_wave):
        shape = (w[:, :1] * np.cos(h) + w[:, 1:] * np.sin(h)).sum(0) / np.sqrt(0.5 * np.sum(w**2))
        level = _per_cycle(tr.r_beyond, ph, 0.4, n_cycles) - 1.0
        out.append(sd * (shape * _per_cycle(tr.r_beyond, ph, 0.25, n_cycles) + level))
    return out


def _turn_ie(subj, t, ph, psi, to_c):
    """The knee's IE (rad, kneejax's computed sense: the same sign on either side) as the body turns
    over a planted foot (``beyond_fe="gait_lab"``): the tibia stays with the foot while the femur
    turns with the pelvis, so the knee takes :attr:`Subject.beyond_fe_turn` of the heading's change
    ``psi`` (rad, counter-clockwise seen from above) since each heel strike, with the opposite sign;
    it blends in over the first 10% of the cycle and out over the swing's first quarter cycle (the
    foot in the air lets the shank turn back), so that it is smooth (C1), and saturates softly at
    :data:`TURN_IE_LIMIT`."""
    if subj.beyond_fe_turn == 0:
        return np.zeros_like(t)
    k = np.floor(ph)
    u = ph - k
    since_strike = psi - np.interp(np.interp(k, ph, t), t, psi)
    w = _smoothstep(u / 0.1) * (1 - _smoothstep((u - to_c) / 0.25))
    return TURN_IE_LIMIT * np.tanh(-subj.beyond_fe_turn * since_strike * w / TURN_IE_LIMIT)


def _landing_beyond_fe(tr, subj, t, t_contact):
    """IE and AA (rad) of one landing that do not follow its flexion (``beyond_fe="gait_lab"``): a
    bump of each person's SD times 1-2, either sign, peaking 30-300 ms after the contact (the foot's
    pronation and the knee's laxity under load, not the flexion's course), 50-200 ms wide."""
    if not any(subj.beyond_fe_sd):
        return [np.zeros_like(t)] * 2
    r, out = tr.r_beyond, []
    for sd in subj.beyond_fe_sd:
        amp = sd * r.uniform(1.0, 2.0) * r.choice([-1.0, 1.0])
        out.append(amp * np.exp(-0.5 * ((t - t_contact - r.uniform(0.03, 0.3)) / r.uniform(0.05, 0.2)) ** 2))
    return out


def _walking_knee(subj):
    """A walking knee's ``fe_ic`` and key frames for :func:`_gait` (Perry & Burnfield 2010): the heel
    strike at the subject's ``fe_heel``, the loading response's flexion to ``fe_stance`` at 14%,
    extension to near ``fe_heel`` at 40%, the fast flexion through toe-off (:func:`_flexing`), the
    swing's peak ``fe_swing`` at 71%, and extension to the next heel strike."""
    fe_st, fe_sw, heel = subj.fe_stance, subj.fe_swing, subj.fe_heel
    mid = heel + 0.15 * (fe_st - heel)
    return dict(fe_ic=heel, knee=[(0.14, fe_st, 0.0, 0.06), (0.40, mid, 0.0, 0.06), _flexing(0.40, mid, 0.71, fe_sw, 0.04),
                                  (0.71, fe_sw, 0.0, 0.04)])


def _flexing(p0, fe0, p1, fe1, cv, at=TOE_OFF_PHASE):
    """The toe-off's key frame (at phase ``at``) between the key frames ``(p0, fe0)`` and ``(p1, fe1)``
    around it: the knee flexes fastest at the toe-off, as the foot leaves the ground (the shank's
    rate has its minimum there, the feature gait events take), at twice its mean rate from ``p0``
    to ``p1``: sharp enough that the thigh's swing does not move the minimum, under the 3 times
    that keeps a cubic Hermite monotone on both sides."""
    w = (at - p0) / (p1 - p0)
    return (at, fe0 + w * (fe1 - fe0), 2.0 * (fe1 - fe0) / (p1 - p0), cv)


def _with_hip(at, fe_ic, fe_low, low=HIP_PEAK_PHASE - 0.5, cv=0.05):
    """A key frame (at phase ``at``) of a knee that extends from ``fe_ic`` at the heel strike to
    ``fe_low`` at phase ``low`` as the hip does (its cosine from :data:`HIP_PEAK_PHASE` falls to its
    trough at ``HIP_PEAK_PHASE - 0.5``): climbing a stair, the shank keeps its lean while the body
    rises, and turns forward only in the swing."""
    fall = _hip_shape(0.0) - _hip_shape(low)
    share = (_hip_shape(0.0) - _hip_shape(at)) / fall
    slope = _hip_slope(at) / fall
    return (at, fe_ic - share * (fe_ic - fe_low), slope * (fe_ic - fe_low), cv)


def _flexion_only(tr, rng, t0, t1):
    """The flexion-only calibration movement (``hinge_cal``): the knee a pure hinge (IE = AA = 0).

    Standing on the other leg: 8 flexions to 70-100 deg with the hip flexing 10-40 deg, while over
    the first 60% the hip abducts / rotates (+-8-15 deg) and the body turns (+-15-30 deg), so the
    thigh also turns about axes other than the hinge (Seel et al. 2014) and the hinge leaves the
    horizontal (its vertical component changes sign: the relative sign is observable).
    """
    sl = tr.idx(t0, t1)
    t = tr.t[sl]
    k = 8
    w = rng.uniform(0.8, 1.2, k)
    edges = t0 + (t1 - t0) * np.concatenate([[0], np.cumsum(w) / w.sum()])
    for a, b in itertools.pairwise(edges):
        x = np.clip((t - a) / (b - a), 0, 1)
        bump = np.sin(np.pi * x) ** 4
        tr.knee[sl, 0] += rng.uniform(70, 100) * _D * bump
        tr.hip[sl, 0] += rng.uniform(10, 40) * _D * bump
    tm = t0 + 0.6 * (t1 - t0)
    for col, lo, hi, target in ((1, 8, 15, tr.hip), (2, 8, 15, tr.hip), (None, 15, 30, None)):
        n = 3
        e = t0 + (tm - t0) * np.arange(n + 1) / n
        sgn = rng.choice([-1.0, 1.0])
        for i, (a, b) in enumerate(itertools.pairwise(e)):
            x = np.clip((t - a) / (b - a), 0, 1)
            amp = sgn * (-1) ** i * rng.uniform(lo, hi) * _D * np.sin(np.pi * x) ** 4
            if target is None:
                tr.psi[sl] += amp
            else:
                target[sl, col] += amp
    tr.coupling[sl] = 0.0
    tr.active[sl] = np.maximum(tr.active[sl], _window(t, t0, t1, 0.5))


def _squats(tr, rng, subj, t0, t1):
    """Squats: 2.5-4 s each, FE to the subject's depth (+-10%), shank leaning forward by 25-35% of FE."""
    sl = tr.idx(t0, t1)
    t = tr.t[sl]
    n = max(int((t1 - t0) / rng.uniform(2.5, 4.0)), 1)
    w = rng.uniform(0.85, 1.15, n)
    edges = t0 + (t1 - t0) * np.concatenate([[0], np.cumsum(w) / w.sum()])
    lean = rng.uniform(0.25, 0.35)
    valgus = rng.uniform(0, 4) * _D
    for a, b in itertools.pairwise(edges):
        x = np.clip((t - a) / (b - a), 0, 1)
        bump = np.sin(np.pi * x) ** 2 * (x > 0) * (x < 1)
        bump = _smoothstep(np.sin(np.pi * x) ** 2)
        fe = subj.squat_depth * rng.uniform(0.9, 1.1) * bump
        thigh_pitch = fe * (1 - lean)
        tilt = 0.3 * thigh_pitch
        tr.knee[sl, 0] += fe
        tr.knee[sl, 2] += valgus * bump * rng.uniform(0.7, 1.3)
        tr.pelvis[sl, 0] += tilt
        tr.hip[sl, 0] += thigh_pitch + tilt
        tr.hip[sl, 1] += 6 * _D * bump  # feet apart, knees out
    tr.ankle_fixed[sl] = True
    tr.active[sl] = np.maximum(tr.active[sl], _window(t, t0, t1, 0.5))


def _sit_to_stand(tr, rng, subj, t0, t1):
    """Sit-to-stand: sit down (1.5-2.5 s), sit (1.5-3 s), stand up (1.2-2 s), stand (1-2 s), repeated.

    Sitting: FE 90-100 deg, the shank 5-12 deg forward, the thigh horizontal-ish; the trunk leans
    forward (pelvis anterior tilt up to 25-35 deg) around seat-off.
    """
    sl = tr.idx(t0, t1)
    t = tr.t[sl]
    a = t0
    while True:
        down, sit, up, stand = rng.uniform(1.5, 2.5), rng.uniform(1.5, 3), rng.uniform(1.2, 2.0), rng.uniform(1.0, 2.0)
        if a + down + sit + up > t1:
            break
        fe_sit = rng.uniform(90, 100) * _D
        shank = rng.uniform(5, 12) * _D
        lean = rng.uniform(25, 35) * _D
        prof = _smoothstep((t - a) / down) * _smoothstep((a + down + sit + up - t) / up)
        seat = np.exp(-0.5 * ((t - (a + down)) / 0.4) ** 2) + np.exp(-0.5 * ((t - (a + down + sit)) / 0.4) ** 2)
        fe = fe_sit * prof
        tr.knee[sl, 0] += fe
        tp = fe * (fe_sit - shank) / fe_sit
        tilt = lean * seat + 0.1 * tp
        tr.pelvis[sl, 0] += tilt
        tr.hip[sl, 0] += tp + tilt
        a += down + sit + up + stand
    tr.ankle_fixed[sl] = True
    tr.active[sl] = np.maximum(tr.active[sl], _window(t, t0, t1, 0.5))


def _stairs(tr, rng, subj, t0, t1):
    """Stair ascent, a turn, descent (0.17 m rise, 2 steps per stride), repeated over [t0, t1]."""
    a = t0
    while True:
        stride, turn_s = rng.uniform(1.1, 1.4), rng.uniform(1.5, 2.5)
        fit = int((t1 - a - 2 * turn_s - 4.5) // (2 * stride))  # strides per flight that still fit
        if fit < 2:
            break
        n = min(int(rng.integers(4, 7)), fit)  # strides per flight
        up = n * stride + 1.0
        fe_ic, fe_sw = rng.uniform(55, 65) * _D, rng.uniform(90, 100) * _D
        ascent = [_with_hip(0.15, fe_ic, 10 * _D), (0.40, 10 * _D, 0.0, 0.1), _flexing(0.40, 10 * _D, 0.72, fe_sw, 0.06),
                  (0.72, fe_sw, 0.0, 0.04)]
        _gait(tr, rng, subj, a, a + up, stride_s=stride, speed=0.45, fe_ic=fe_ic, knee=ascent, hip_amp=36 * _D, hip_mean=26 * _D,
              rise=0.34, bob=0.01, ramp=0.8)
        a += up + 0.5
        sl = tr.idx(a, tr.t[-1] + tr.dt)
        tr.psi[sl] += np.pi * _smoothstep((tr.t[sl] - a) / turn_s)
        a += turn_s + 0.5
        fe_ic, fe_sw = subj.fe_heel + 8 * _D, rng.uniform(88, 98) * _D
        descent = [(0.35, 40 * _D, (fe_sw - fe_ic) / 0.78, 0.08), _flexing(0.35, 40 * _D, 0.78, fe_sw, 0.05), (0.78, fe_sw, 0.0, 0.04)]
        _gait(tr, rng, subj, a, a + up, stride_s=stride, speed=0.45, fe_ic=fe_ic, knee=descent, hip_amp=12 * _D, hip_mean=20 * _D,
              rise=-0.34, bob=0.01, ramp=0.8, impact=1.5)
        a += up + 0.5
        sl = tr.idx(a, tr.t[-1] + tr.dt)
        tr.psi[sl] += np.pi * _smoothstep((tr.t[sl] - a) / turn_s)
        a += turn_s + 1.0


def _drop_landing(tr, rng, subj, t0, t1):
    """Drop landings from a 0.3 m box: step off, fall, land (knee to 60-90 deg, valgus, IE), recover,
    step back up onto the box; 8-10 s each."""
    a = t0
    while a + 8 <= t1:
        h = rng.uniform(0.25, 0.35)
        t_off = a + 0.6
        t_fall = np.sqrt(2 * h / _G)
        t_land = t_off + t_fall
        fe_max = rng.uniform(60, 90) * _D
        sl = tr.idx(a, a + 8)
        t = tr.t[sl]
        # pre-landing: leg lifted and flexing slightly, then extending to ~15 deg at contact
        pre = np.exp(-0.5 * ((t - (t_off - 0.05)) / 0.15) ** 2)
        tr.knee[sl, 0] += 25 * _D * pre
        tr.hip[sl, 0] += 20 * _D * pre
        # landing: fast flexion (peak after 0.2-0.3 s), held, back up over ~1 s
        x = (t - t_land)
        land = np.where(x > 0, 1 - np.exp(-np.maximum(x, 0) / 0.08), 0.0) * _smoothstep((t_land + 1.6 - t) / 1.0)
        land = _gauss_smooth(land, 0.004 / tr.dt)
        tr.knee[sl, 0] += (fe_max - 15 * _D) * land + 15 * _D * np.clip(_smoothstep((t - (t_off - 0.1)) / 0.2) * _smoothstep((t_land + 1.6 - t) / 1.0), 0, 1)
        tr.hip[sl, 0] += 0.8 * fe_max * land
        tr.pelvis[sl, 0] += 0.3 * fe_max * land
        # valgus collapse, growing with the flexion since contact (Ford et al. 2003; Hewett et al. 2005)
        tr.knee[sl, 2] += subj.landing_valgus * rng.uniform(0.7, 1.3) * (fe_max - 15 * _D) * land
        tr.knee[sl, 1] += rng.uniform(3, 8) * _D * land * rng.choice([-1.0, 1.0])
        ie_free, aa_free = _landing_beyond_fe(tr, subj, t, t_land)
        tr.knee[sl, 1] += ie_free
        tr.knee[sl, 2] += aa_free
        # flight: free fall while the pelvis leads; after contact the foot is on the ground
        fall = (t > t_off) & (t < t_land)
        tr.vel[sl, 2] += np.where(fall, -_G * (t - t_off), 0.0)
        tr.vel[sl, 1] += np.where(fall, -0.8, 0.0)
        grounded = (t >= t_land) & (t < t_land + 2.6)
        tr.ankle_fixed[sl] |= grounded
        tr.impacts.append((t_land, 4.0))
        tr.events["landing_contact"].append(t_land)
        # step back up: walk back onto the box
        tb = t_land + 3.0
        up = _smoothstep((t - tb) / 1.6)
        bump = np.sin(np.pi * np.clip((t - tb) / 1.6, 0, 1)) ** 2
        tr.knee[sl, 0] += 60 * _D * bump
        tr.hip[sl, 0] += 55 * _D * bump
        tr.vel[sl, 2] += np.gradient(h * up, tr.dt)
        tr.vel[sl, 1] += np.gradient(0.8 * t_fall * up, tr.dt)
        tr.impacts.append((tb + 1.0, 1.0))
        tr.active[sl] = np.maximum(tr.active[sl], _window(t, a, a + 6.0, 0.4))
        a += rng.uniform(8, 10)


def _cutting(tr, rng, subj, t0, t1):
    """Cutting: a 3-stride run-up (stride 0.7 s, 3 m/s), a plant with a 45-90 deg change of direction
    (knee to 45-60 deg, valgus and IE), two strides away, decelerate, walk back; 10-14 s each."""
    a = t0
    while True:
        stride, walk, pause = rng.uniform(0.65, 0.75), rng.uniform(5, 7), rng.uniform(1.0, 2.0)
        run = 3 * stride
        if a + run + 2 * stride + 0.8 + walk + pause > t1:
            break
        cut = rng.choice([-1.0, 1.0]) * rng.uniform(45, 90) * _D
        speed, fe_st, fe_sw = rng.uniform(2.5, 3.5), rng.uniform(35, 45) * _D, rng.uniform(80, 95) * _D
        running = [(0.18, fe_st, 0.0, 0.06), _flexing(0.18, fe_st, 0.66, fe_sw, 0.05, at=RUN_TOE_OFF_PHASE), (0.66, fe_sw, 0.0, 0.04)]
        strikes = _gait(tr, rng, subj, a, a + run + 2 * stride + 0.4, stride_s=stride, speed=speed, fe_ic=20 * _D, knee=running,
                        hip_amp=25 * _D, hip_mean=15 * _D, bob=0.04, ramp=0.6, impact=2.5, to_c=RUN_TOE_OFF_PHASE,
                        turn=[(a + run + 0.02, cut, 0.35)])
        # the plant: the run's fourth heel strike; the foot stays where it lands through the stance
        contact = strikes[np.argmin(np.abs(strikes - (a + run)))]
        tc = contact + 0.08
        sl = tr.idx(a, a + run + 2 * stride + 0.4)
        t = tr.t[sl]
        tr.ankle_fixed[sl] |= (t >= contact) & (t < contact + PLANT_S)
        plant = np.exp(-0.5 * ((t - tc) / 0.09) ** 2)
        tr.knee[sl, 0] += rng.uniform(10, 20) * _D * plant
        tr.knee[sl, 2] += rng.uniform(3, 8) * _D * plant
        tr.knee[sl, 1] += rng.uniform(5, 10) * _D * plant * np.sign(cut) + rng.uniform(-5, 5) * _D * np.exp(-0.5 * ((t - tc - 0.15) / 0.08) ** 2)
        tr.hip[sl, 2] += 10 * _D * plant * np.sign(cut)
        ie_free, aa_free = _landing_beyond_fe(tr, subj, t, contact)
        tr.knee[sl, 1] += ie_free
        tr.knee[sl, 2] += aa_free
        tr.impacts.append((contact, 3.0))
        tr.events["landing_contact"].append(contact)
        a += run + 2 * stride + 0.8
        _gait(tr, rng, subj, a, a + walk, stride_s=subj.stride_s, speed=subj.speed, **_walking_knee(subj),
              turn=[(a + 0.3, np.pi - cut, 2.0)])
        a += walk + pause


def _walking(tr, rng, subj, t0, t1):
    """Walking bouts of 15-25 s (straight, gentle curves and 180 deg turns), 2-3 s stands between."""
    a = t0
    while a + 4 <= t1:
        dur = min(rng.uniform(15, 25), t1 - a)
        turns = []
        tt = a + rng.uniform(4, 7)
        while tt < a + dur - 4:
            big = rng.uniform() < 0.5
            ang = rng.choice([-1.0, 1.0]) * (np.pi if big else rng.uniform(20, 60) * _D)
            turns.append((tt, ang, rng.uniform(2.0, 3.0) if big else rng.uniform(2, 4)))
            tt += rng.uniform(5, 9)
        _gait(tr, rng, subj, a, a + dur, stride_s=subj.stride_s, speed=subj.speed, **_walking_knee(subj), turn=turns)
        a += dur + rng.uniform(2, 3)


_BUILDERS = {"walking": _walking, "squats": _squats, "sit_to_stand": _sit_to_stand, "stairs": _stairs,
             "drop_landing": _drop_landing, "cutting": _cutting}


# --------------------------------------------------------------------------- rotations (NumPy, float64)
def _rx(a):
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _ry(a):
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rz(a):
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _mm(*ms):
    out = ms[0]
    for m in ms[1:]:
        out = np.einsum("...ij,...jk->...ik", out, m)
    return out


def _mv(m, v):
    return np.einsum("...ij,...j->...i", m, v)


# jitted: run eagerly, each of their dozens of operations compiles again for every new session
# length; jitted, each function compiles once per length (timings: docs/human.md)
_matrix_to_quat = jax.jit(rot.matrix_to_quat)
_gyro_from_quat = jax.jit(sim.gyro_from_quat)
_dipole_field = jax.jit(sim.dipole_field)


def _quat(R):
    """Scalar-first quaternions of rotation matrices, sign-continuous along the first axis."""
    with jax.enable_x64(True):
        q = np.array(_matrix_to_quat(np.asarray(R, np.float64)))
    if q.ndim == 2:
        flip = np.cumprod(np.where(np.sum(q[1:] * q[:-1], -1) < 0, -1.0, 1.0))
        q[1:] *= flip[:, None]
    return q


def _rotvec_matrix(rv):
    """Rodrigues' formula for (..., 3) rotation vectors (rad), exact at zero."""
    rv = np.asarray(rv, np.float64)
    th = np.linalg.norm(rv, axis=-1)[..., None, None]
    k = np.zeros(rv.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -rv[..., 2], rv[..., 1], -rv[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = rv[..., 2], -rv[..., 1], rv[..., 0]
    small = th < 1e-8
    a = np.where(small, 1 - th**2 / 6, np.sin(th) / np.where(small, 1.0, th))
    b = np.where(small, 0.5 - th**2 / 24, (1 - np.cos(th)) / np.where(small, 1.0, th) ** 2)
    return np.eye(3) + a * k + b * (k @ k)


def _gauss_smooth(x, sigma, axis=0):
    """Gaussian smoothing along ``axis`` (std ``sigma`` samples, edges held), as ``scipy.ndimage``'s."""
    r = int(4.0 * sigma + 0.5)
    w = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    w /= w.sum()
    x = np.moveaxis(np.asarray(x, np.float64), axis, -1)
    xp = np.concatenate([np.repeat(x[..., :1], r, -1), x, np.repeat(x[..., -1:], r, -1)], -1)
    out = np.apply_along_axis(lambda v: np.convolve(v, w, mode="valid"), -1, xp)
    return np.moveaxis(out, -1, axis)


def decompose(R):
    """FE, IE, AA (rad) of ``R = Rx(FE) Rz(IE) Ry(AA)`` (as :func:`kneejax.angles.decompose_xzy`)."""
    fe = np.arctan2(R[..., 2, 1], R[..., 1, 1])
    ie = np.arctan2(-R[..., 0, 1], np.hypot(R[..., 1, 1], R[..., 2, 1]))
    aa = np.arctan2(R[..., 0, 2], R[..., 0, 0])
    return np.stack([fe, ie, aa], -1)


def _mount(rng, kind, side_sign):
    """Sensor -> segment rotation matrix: lateral skin (z outward, random turn about it) or random."""
    if kind == "random":
        with jax.enable_x64(True):
            return np.asarray(rot.quat_to_matrix(sim._random_quat(rng)))
    if kind != "lateral":
        raise ValueError(f"mount must be 'lateral' or 'random', got {kind!r}")
    tilt = _rotvec_matrix(rng.uniform(0, 15) * _D * np.array([0, *_unit2(rng)]))
    about = _rotvec_matrix(rng.uniform(0, 2 * np.pi) * np.array([0, 0, 1.0]))
    base = _ry(np.array(-side_sign * np.pi / 2))  # sensor z onto the lateral normal (-X on a right leg)
    return tilt @ base @ about


def _unit2(rng):
    a = rng.uniform(0, 2 * np.pi)
    return np.cos(a), np.sin(a)


def _unit3(rng):
    u = rng.standard_normal(3)
    return u / np.linalg.norm(u)


def _profile(sensors):
    if isinstance(sensors, sim.SensorProfile):
        return sensors
    if sensors == "consumer":
        return sim.SensorProfile.consumer()
    if sensors == "opal":
        return sim.SensorProfile()
    if sensors == "ideal":
        return sim.SensorProfile.ideal()
    raise ValueError(f"sensors must be one of {SENSORS} or a SensorProfile, got {sensors!r}")


def _wobble(t, impacts, amp, freq, zeta):
    """Damped oscillation (rad) after each impact: ``A s exp(-zeta w t) sin(w_d t)``, onset smoothed."""
    out = np.zeros_like(t)
    w = 2 * np.pi * freq
    wd = w * np.sqrt(1 - zeta**2)
    for ti, scale in impacts:
        x = t - ti
        m = (x > 0) & (x < 8 / (zeta * w))
        xm = x[m]
        out[m] += amp * scale * (1 - np.exp(-(xm / 0.008) ** 2)) * np.exp(-zeta * w * xm) * np.sin(wd * xm)
    return out


# --------------------------------------------------------------------------- session
def simulate_human(
    movement: str,
    seed: int = 0,
    *,
    fs: Number = 100.0,
    duration_s: Number | None = None,
    still_s: Number = 5.0,
    calibration_movement: bool = False,
    cal_s: Number = 20.0,
    side: str = "right",
    sensors="consumer",
    loose_strap: Number = 0.0,
    strap_hz: Number = 10.0,
    strap_segment: str = "thigh",
    truth: str = "functional",
    tissue: bool = True,
    knee3d: bool = True,
    mount: str = "lateral",
    mocap_offset_deg=MOCAP_OFFSET_DEG,
    mocap_scatter_deg: Number = 1.5,
    lab_turn: float | None = None,
    lab_x_offset_deg=LAB_X_OFFSET_DEG,
    sway: bool = True,
    acc_range: Number | None = None,
    vendor_heading: str = "own",
    frontal: str = "small",
    beyond_fe: str = "small",
    knee_turn: str = "none",
) -> dict:
    """Simulate one recording of a person's leg, deterministic from ``seed`` (the subject and the run).

    Protocol: ``still_s`` of quiet standing (0: none), then optionally ``cal_s`` of the flexion-only
    calibration movement (``hinge_cal``), then ``duration_s`` (default per movement,
    :data:`DEFAULT_DURATION_S`) of ``movement`` (one of :data:`HUMAN_MOVEMENTS`) in bouts, each
    bout a ``trials`` window. With ``calibration_movement=False`` no ``hinge_cal`` key is written:
    the recording holds only the stand and the movement.

    Args:
        movement: one of :data:`HUMAN_MOVEMENTS`.
        seed: the subject (:func:`draw_subject`: lengths, speed, ranges, couplings, axis offsets)
            and everything random in the run (mounting, sensor errors, cycle-to-cycle variation).
            The same seed on ``side="left"`` is the same person's mirror-image leg.
        fs: sample rate, Hz.
        duration_s: seconds of movement after the stand and calibration movement.
        still_s: quiet stand at the start, s (kept still, with 0.2 deg of postural sway if
            ``sway``), ``still`` key when > 0.
        calibration_movement: include the flexion-only movement (``hinge_cal``).
        cal_s: its duration, s.
        side: ``"right"`` or ``"left"`` leg.
        sensors: ``"consumer"`` (:meth:`SensorProfile.consumer`), ``"opal"`` (``SensorProfile()``),
            ``"ideal"`` (no errors; ``thigh_quat`` is then the truth) or a ``SensorProfile``.
        loose_strap: amplitude (deg) of a loose strap's oscillation; 0 = off.
        strap_hz: its frequency, Hz.
        strap_segment: ``"thigh"`` or ``"shank"``.
        truth: one of :data:`TRUTHS`: which angles ``truth_deg`` holds (the module's "The truth").
        tissue: soft-tissue wobble at impacts.
        knee3d: ``False`` makes the knee a pure hinge (IE = AA = 0 throughout): for exactness tests.
        mount: ``"lateral"`` (on the skin, random turn about its normal) or ``"random"``.
        mocap_offset_deg: the population's marker-model offset (right knee, rotation vector, deg).
        mocap_scatter_deg: per-subject scatter of it, deg per axis.
        lab_turn: the way the lab's landmark ``X`` turns from the flexion axis about the vertical:
            ``None``, each person's own (:func:`draw_subject`), or +1 / -1 (right-knee sense,
            :data:`LAB_TURNS`) for everyone: one lab's convention.
        lab_x_offset_deg: (low, high) deg: the range the lab's landmark ``X`` is drawn in, from
            the flexion axis (:data:`LAB_X_OFFSET_DEG`; docs/human.md, "The knee's axis against
            the thigh's swing" for a lab whose ``X`` is nearer the knee's axis).
        sway: postural sway in the still stand.
        acc_range: accelerometer full scale, m/s^2 per axis; ``None``: 16 g, unlimited for
            ``sensors="ideal"``; ``inf``: unlimited.
        vendor_heading: one of :data:`VENDOR_HEADINGS`: each vendor world's own heading
            (``"own"``, the profile's offset and drift), or north from the local magnetic field
            (``"field"``: both worlds share the earth's north, each turned by the field's
            disturbance at its IMU, low-passed over :data:`VENDOR_MAG_TAU_S`).
        frontal: one of :data:`FRONTALS`: the frontal plane of the gait (walking, stairs, the
            cutting's run-up and walk back), the same for everyone (``"small"``) or each
            person's at gait-lab amplitudes (``"gait_lab"``).
        beyond_fe: one of :data:`BEYOND_FE`: the knee's IE and AA that do not come with FE, the
            gait's small stance wave and laxity (``"small"``) or, on top of them, each person's
            waves through the gait cycle and at each landing at the share a lab's truth shows on
            real walking (``"gait_lab"``, :data:`BEYOND_FE_SD_DEG`). The rest of the person and
            the run are the same draws either way.
        knee_turn: one of :data:`KNEE_TURNS`: the thigh swings about the knee's flexion axis
            (``"none"``) or about the hip's, the femur turned from it by the person's
            :data:`KNEE_TURN_DEG` (``"gait_lab"``; in :data:`KNEE_PLANE_MOVEMENTS` the leg's plane
            turned by it instead); the same draws either way.

    Returns:
        A session dict in the NPZ contract (``fs``, ``{thigh,shank}_{gyr,acc,mag,quat}``, ``still``,
        ``hinge_cal`` when there is one, ``trials``, ``truth_deg`` [FE, IE, AA] deg in kneejax's
        computed convention), and the truth: ``true_n_thigh``, ``true_n_shank`` (unit hinge axes,
        sensor frames, signed as kneejax's: flexion positive), ``true_z_thigh``, ``true_z_shank``
        (unit superior axes ``Z`` of Eqs. 1-4, sensor frames), ``true_lab_n_*``/``true_lab_z_*``
        and ``true_mocap_n_*``/``true_mocap_z_*`` (the lab's axes, sensor frames),
        ``sim_true_{thigh,shank}_quat`` (sensor -> true world), ``sim_truth_functional_deg``,
        ``sim_truth_lab_deg``, ``sim_truth_mocap_deg``, ``sim_lab_frames`` (2, 3, 3: the landmark
        frames in functional coordinates, this side's), ``sim_mocap_rotvec`` (2, 3) rad,
        ``sim_strap_axis`` (sensor frame), ``sim_side``, ``sim_movement``, ``sim_seed``,
        ``sim_subject_*`` (the drawn :class:`Subject` scalars), and the events (:data:`EVENTS`;
        sample indices, sorted, empty where the movement has none): ``sim_initial_contact`` and
        ``sim_toe_off`` (heel strikes and toe-offs of the gait strides: walking, stairs, the runs of
        cutting; a toe-off at :data:`TOE_OFF_PHASE` of its cycle), ``sim_landing_contact`` (a drop
        landing's touch-down, a cut's plant).
    """
    if movement not in HUMAN_MOVEMENTS:
        raise ValueError(f"movement must be one of {HUMAN_MOVEMENTS}, got {movement!r}")
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    if truth not in TRUTHS:
        raise ValueError(f"truth must be one of {TRUTHS}, got {truth!r}")
    if strap_segment not in ("thigh", "shank"):
        raise ValueError(f"strap_segment must be 'thigh' or 'shank', got {strap_segment!r}")
    if vendor_heading not in VENDOR_HEADINGS:
        raise ValueError(f"vendor_heading must be one of {VENDOR_HEADINGS}, got {vendor_heading!r}")
    profile = _profile(sensors)
    if acc_range is None:
        acc_range = np.inf if (isinstance(sensors, str) and sensors == "ideal") else 16 * units.G
    duration_s = DEFAULT_DURATION_S[movement] if duration_s is None else float(duration_s)
    if not duration_s >= MIN_DURATION_S[movement]:
        raise ValueError(f"duration_s={duration_s:g} is too short for {movement!r}: one bout needs at least {MIN_DURATION_S[movement]:g} s")
    if frontal not in FRONTALS:
        raise ValueError(f"frontal must be one of {FRONTALS}, got {frontal!r}")
    if beyond_fe not in BEYOND_FE:
        raise ValueError(f"beyond_fe must be one of {BEYOND_FE}, got {beyond_fe!r}")
    if knee_turn not in KNEE_TURNS:
        raise ValueError(f"knee_turn must be one of {KNEE_TURNS}, got {knee_turn!r}")
    subj = draw_subject(seed, mocap_offset_deg, mocap_scatter_deg, lab_turn, lab_x_offset_deg)
    if frontal == "small":
        subj = subj._replace(frontal_deg=FRONTAL_SMALL_DEG)
    if beyond_fe == "small":
        subj = subj._replace(beyond_fe_sd=(0.0, 0.0), beyond_fe_turn=0.0)
    if knee_turn == "none":
        subj = subj._replace(knee_turn=0.0)
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence([int(seed), 0x40A1]).spawn(9)]
    r_motion, r_mount, r_env, r_imu, r_ven, r_cal = rngs[0], rngs[1], rngs[2], rngs[3:5], rngs[5:7], rngs[7]
    sgn = 1.0 if side == "right" else -1.0

    # ---- timeline: the stand, the calibration movement, the movement, a short stand at the end
    k_still = round(still_s * fs)
    k_cal = round(cal_s * fs) if calibration_movement else 0
    gap = round(1.0 * fs)  # standing still between the parts
    k_cal0 = k_still + (gap if k_still else 0)
    k_move0 = k_cal0 + (k_cal + gap if k_cal else 0)
    n = k_move0 + round(duration_s * fs) + round(1.0 * fs)
    K = OVERSAMPLE
    dt = 1.0 / (fs * K)
    pad = 8 * K
    m = K * (n + 1) + 2 * pad
    tr = _Track(m, dt, rngs[8])
    t_off = pad * dt  # sample k of the output is fine index pad + K k
    if k_cal:
        _flexion_only(tr, r_cal, t_off + k_cal0 / fs, t_off + (k_cal0 + k_cal) / fs)
    t0, t1 = t_off + k_move0 / fs, t_off + (n - round(1.0 * fs)) / fs
    _BUILDERS[movement](tr, r_motion, subj, t0, t1)
    if sway and k_still:
        ts = tr.t
        s_env = _window(ts, t_off, t_off + k_still / fs, 0.5)
        for col in (0, 1):
            f = r_env.uniform(0.2, 0.5)
            tr.pelvis[:, col] += s_env * 0.2 * _D * np.sin(2 * np.pi * f * ts + r_env.uniform(0, 2 * np.pi))

    # ---- the knee's coupling (screw-home, varus/valgus coupling) on every FE but the pure hinge's
    fe = tr.knee[:, 0]
    ie_c, aa_c = knee_coupling(fe, subj.screw_home, subj.ie_per_fe, subj.aa_per_fe)
    ie = tr.knee[:, 1] + tr.coupling * ie_c
    aa = tr.knee[:, 2] + tr.coupling * aa_c
    turn = tr.turn_ie  # in the computed sense already: a turn over the planted foot reads the same on either side
    if not knee3d:
        ie, aa, turn = 0 * ie, 0 * aa, 0 * turn
    # mirror for a left leg: y/z rotations and x offsets change sign
    knee = np.stack([fe, sgn * ie + turn, sgn * aa], -1)
    hip = tr.hip * np.array([1.0, sgn, sgn])
    pel = tr.pelvis * np.array([1.0, sgn, sgn])
    e_tilt = sgn * subj.hinge_tilt

    R_wp = _mm(_rz(tr.psi), _rz(pel[:, 2]), _ry(pel[:, 1]), _rx(pel[:, 0]))
    # the knee's turn: the femur's about its long axis after the hip's flexion, or the whole leg's
    # (a constant hip rotation) where the thigh flexes in the knee's plane
    plane = movement in KNEE_PLANE_MOVEMENTS
    k_femur, k_leg = (0.0, sgn * subj.knee_turn) if plane else (sgn * subj.knee_turn, 0.0)
    R_wt = _mm(R_wp, _rz(hip[:, 2] + k_leg), _ry(hip[:, 1]), _rx(-hip[:, 0]), _rz(np.full(m, k_femur)), _ry(np.full(m, e_tilt)))
    R_ts = _mm(_rx(knee[:, 0]), _rz(knee[:, 1]), _ry(knee[:, 2]))
    R_ws = _mm(R_wt, R_ts)

    # ---- positions: the pelvis leads, or the ankle stays on the ground (closed chain)
    hip_off = _mv(R_wp, np.array([-sgn * subj.hip_half_width, 0.0, 0.0]))
    hip_to_ankle = _mv(R_wt, np.array([0, 0, -subj.thigh_len])) + _mv(R_ws, np.array([0, 0, -subj.shank_len]))
    pelvis = np.zeros((m, 3))
    pelvis[0] = [0.0, 0.0, subj.thigh_len + subj.shank_len + 0.1]
    base = pelvis[0] - tr.offset[0]
    ankle, excess, released = None, np.zeros(3), -np.inf
    for i in range(1, m):
        if tr.ankle_fixed[i]:
            if ankle is None:
                ankle = pelvis[i - 1] + hip_off[i - 1] + hip_to_ankle[i - 1]
            pelvis[i] = ankle - hip_off[i] - hip_to_ankle[i]
            base = pelvis[i] - tr.offset[i]
        else:
            if ankle is not None:  # the foot leaves the ground: the pelvis goes on at the velocity the leg gave it
                excess = (base - (pelvis[i - 2] - tr.offset[i - 2])) / dt - tr.vel[i]
                released = tr.t[i]
            ankle = None
            after = tr.t[i] - released
            base = base + (tr.vel[i] + (excess * (1 - _smoothstep(after / RELEASE_S)) if after < RELEASE_S else 0.0)) * dt
            pelvis[i] = base + tr.offset[i]
    hip_c = pelvis + hip_off
    knee_c = hip_c + _mv(R_wt, np.array([0, 0, -subj.thigh_len]))

    # ---- IMUs: lateral, with soft-tissue wobble and the loose strap (sensor-frame rotations)
    mounts = np.stack([_mount(r_mount, mount, sgn), _mount(r_mount, mount, sgn)])  # sensor -> segment
    lever = np.array([
        [-sgn * r_mount.uniform(0.06, 0.09), r_mount.uniform(-0.03, 0.03), -r_mount.uniform(0.4, 0.6) * subj.thigh_len],
        [-sgn * r_mount.uniform(0.04, 0.07), r_mount.uniform(-0.03, 0.03), -r_mount.uniform(0.2, 0.4) * subj.shank_len],
    ])
    pos = np.stack([hip_c + _mv(R_wt, lever[0]), knee_c + _mv(R_ws, lever[1])])
    pos = _gauss_smooth(pos, 0.004 / dt, axis=1)
    acc = (-pos[:, 4:] + 16 * pos[:, 3:-1] - 30 * pos[:, 2:-2] + 16 * pos[:, 1:-3] - pos[:, :-4]) / (12 * dt * dt)
    acc = np.pad(acc, ((0, 0), (2, 2), (0, 0)), mode="edge")
    strap_axis = mounts[0 if strap_segment == "thigh" else 1].T @ np.array([0, 0, 1.0])  # segment long axis, sensor frame
    active = tr.active  # smooth ramps in and out of every bout
    R_seg = (R_wt, R_ws)
    wob = (subj.wobble_thigh, subj.wobble_shank)
    idx = pad + K * np.arange(n + 1)
    out = {"fs": np.float64(fs)}
    dip = profile.earth_dip
    b_earth = profile.earth_field * np.array([np.cos(dip), 0.0, -np.sin(dip)])
    dipole_pos = np.array([r_env.uniform(-2, 2), r_env.uniform(-2, 2), -r_env.uniform(0.3, 0.6)])
    dipole_m = profile.dipole_moment * _unit3(r_env)
    imus = []
    for i, seg in enumerate(("thigh", "shank")):
        rv = np.zeros((m, 3))
        if tissue:
            amp, f, z = wob[i]
            rv += _wobble(tr.t, tr.impacts, amp, f, z)[:, None] * _unit3(r_mount)
        if loose_strap and seg == strap_segment:
            rv += (loose_strap * _D * active * np.sin(2 * np.pi * strap_hz * tr.t))[:, None] * strap_axis
        R_sensor = _mm(R_seg[i], mounts[i][None], _rotvec_matrix(rv))  # sensor -> world
        Rk = R_sensor[idx]
        q = _quat(Rk)
        with jax.enable_x64(True):
            gyr = np.asarray(_gyro_from_quat(q, fs))
        f_w = acc[i][idx[:-1]] + np.array([0.0, 0.0, _G])
        b_w = b_earth + np.asarray(_dipole_field(pos[i][idx[:-1]], dipole_pos, dipole_m))
        Rt = np.swapaxes(Rk[:-1], -1, -2)
        imus.append({"quat": q[:-1], "gyr": gyr, "acc": _mv(Rt, f_w), "mag": _mv(Rt, b_w),
                     "heading": _field_heading(b_w, fs) if vendor_heading == "field" else None})
    p = profile
    errors = {
        "gyr": (p.gyr_noise, p.gyr_bias, p.gyr_bias_rw, p.gyr_scale, p.gyr_misalign),
        "acc": (p.acc_noise, p.acc_bias, 0.0, p.acc_scale, p.acc_misalign),
        "mag": (p.mag_noise, p.mag_hard_iron, 0.0, 0.0, 0.0),
    }
    for i, seg in enumerate(("thigh", "shank")):
        for kind, err in errors.items():
            out[f"{seg}_{kind}"] = sim._imu_errors(imus[i][kind], r_imu[i], fs, *err)
        if np.isfinite(acc_range):  # the accelerometer saturates (landings reach 10-20 g at the shank)
            out[f"{seg}_acc"] = np.clip(out[f"{seg}_acc"], -acc_range, acc_range)
        out[f"{seg}_quat"] = sim.vendor_orientation(imus[i]["quat"], fs, r_ven[i], profile, heading=imus[i]["heading"])
        out[f"sim_true_{seg}_quat"] = imus[i]["quat"]
        out[f"true_n_{seg}"] = mounts[i].T @ np.array([1.0, 0, 0])
        out[f"true_z_{seg}"] = mounts[i].T @ np.array([0, 0, 1.0])
        out[f"sim_pos_{seg}"] = pos[i][idx[:-1]]

    # ---- truth: functional angles, and the lab's (landmark frames; the older marker model)
    sk = idx[:-1]
    out["sim_truth_functional_deg"] = np.degrees(decompose(R_ts[sk]))
    rvec = subj.mocap_rotvec if side == "right" else mirror_rotvec(subj.mocap_rotvec)
    lab = subj.lab_frames if side == "right" else mirror_matrix(subj.lab_frames)
    frames = {"mocap": (_rotvec_matrix(rvec[0]), _rotvec_matrix(rvec[1])), "lab": (lab[0], lab[1])}
    for name, (o_t, o_s) in frames.items():
        out[f"sim_truth_{name}_deg"] = np.degrees(lab_angles(R_ts[sk], o_t, o_s, zero_at_stand=(name == "mocap")))
        for i, (seg, o) in enumerate((("thigh", o_t), ("shank", o_s))):
            out[f"true_{name}_n_{seg}"] = mounts[i].T @ o[:, 0]
            out[f"true_{name}_z_{seg}"] = mounts[i].T @ o[:, 2]
    out["truth_deg"] = out[f"sim_truth_{truth}_deg"].copy()
    if k_still:
        out["still"] = np.array([0, k_still], np.int64)
    if k_cal:
        out["hinge_cal"] = np.array([k_cal0, k_cal0 + k_cal], np.int64)
    out["trials"] = _bouts(active[sk], k_move0)
    for name, times in tr.events.items():
        out[f"sim_{name}"] = np.unique(np.round((np.asarray(times, np.float64) - t_off) * fs).astype(np.int64))
    out["sim_mocap_rotvec"] = rvec
    out["sim_lab_frames"] = lab
    out["sim_strap_axis"] = strap_axis
    out["sim_strap_hz"] = np.float64(strap_hz if loose_strap else 0.0)
    out["sim_lever_thigh"], out["sim_lever_shank"] = lever
    out["sim_side"], out["sim_movement"], out["sim_seed"] = np.array(side), np.array(movement), np.array(int(seed))
    out["sim_vendor_heading"] = np.array(vendor_heading)
    out["sim_frontal"] = np.array(frontal)
    out["sim_subject_frontal_deg"] = np.asarray(subj.frontal_deg, np.float64)
    out["sim_beyond_fe"] = np.array(beyond_fe)
    out["sim_knee_turn"] = np.array(knee_turn)
    out["sim_lab_x_offset_deg"] = np.asarray(lab_x_offset_deg, np.float64)
    out["sim_subject_beyond_fe_sd_deg"] = np.degrees(np.asarray(subj.beyond_fe_sd, np.float64))
    out["sim_truth"] = np.array(truth)
    for k, v in subj._asdict().items():
        if np.ndim(v) == 0:
            out[f"sim_subject_{k}"] = np.float64(v)
    return out


def add_person_arguments(p, lead: str = "") -> None:
    """The simulated person's options that :func:`person_options` reads, and how the person is
    recorded (sensor grade, vendor worlds), on an argparse parser (``kneejax simulate --human`` and
    the benchmarks share them); ``lead`` starts each help."""
    p.add_argument("--sensors", choices=SENSORS, default="consumer", help=f"{lead}sensor grade (kneejax.sim_human.SENSORS)")
    p.add_argument("--vendor-heading", choices=VENDOR_HEADINGS, default="own",
                   help=f"{lead}each vendor orientation world's own heading (offset, drift), or north from the local magnetic "
                   "field, shared by both IMUs up to its disturbance (9D; kneejax.sim_human.VENDOR_HEADINGS)")
    p.add_argument("--frontal", choices=FRONTALS, default="small",
                   help=f"{lead}the gait's frontal plane (hip adduction / abduction, pelvic obliquity), the same small one for "
                   "everyone or each person's at gait-lab amplitudes (kneejax.sim_human.FRONTALS)")
    p.add_argument("--lab-x-offset", type=float, nargs=2, default=list(LAB_X_OFFSET_DEG), metavar=("LOW", "HIGH"),
                   help=f"{lead}the range (deg) the landmark X of a lab's truth is drawn in from the flexion axis "
                   "(kneejax.sim_human.LAB_X_OFFSET_DEG)")
    p.add_argument("--beyond-fe", choices=BEYOND_FE, default=BEYOND_FE[0],
                   help=f"{lead}the knee's IE / AA that do not come with FE, the gait's small stance wave or each person's "
                   "waves through the gait cycle, at each landing and in turns (kneejax.sim_human.BEYOND_FE)")
    p.add_argument("--knee-turn", choices=KNEE_TURNS, default=KNEE_TURNS[0],
                   help=f"{lead}the thigh swings about the knee's flexion axis, or about the hip's with each person's femur "
                   "turned from it (kneejax.sim_human.KNEE_TURNS)")


def person_options(args) -> dict:
    """The :func:`simulate_human` keywords of :func:`add_person_arguments`' parsed options."""
    return dict(sensors=args.sensors, vendor_heading=args.vendor_heading, frontal=args.frontal,
                lab_x_offset_deg=tuple(args.lab_x_offset), beyond_fe=args.beyond_fe, knee_turn=args.knee_turn)


def person_description(args) -> str:
    """The options of :func:`add_person_arguments` that are not the defaults, in words, each after a
    comma (``""`` for the default person and recording; the sensor grade is left to the caller)."""
    lo, hi = args.lab_x_offset
    return (("" if args.vendor_heading == "own" else ", vendor worlds north from the local field (9D)")
            + ("" if args.frontal == "small" else ", the gait's frontal plane at gait-lab amplitudes")
            + ("" if args.beyond_fe == "small" else ", IE / AA beyond FE at gait-lab amplitudes")
            + ("" if args.knee_turn == "none" else ", each femur turned from the hip's flexion axis")
            + ("" if (lo, hi) == LAB_X_OFFSET_DEG else f", landmark X {lo:g}-{hi:g} deg off"))


def _field_heading(b_w, fs):
    """The heading (rad, about the true vertical) of the world a 9D filter builds on the field
    ``b_w`` (N, 3) (true world, any unit) that its IMU measures: the filter's ``x`` points along the
    field's horizontal part, so its world is the true one turned by minus that part's direction,
    followed through the filter's low-pass (:data:`VENDOR_MAG_TAU_S`)."""
    h = _gauss_smooth(b_w[:, :2], VENDOR_MAG_TAU_S * fs)
    return -np.arctan2(h[:, 1], h[:, 0])


def _bouts(active, k0, level=0.5, min_len=20):
    """``[start, stop)`` windows where the movement envelope exceeds ``level`` (after ``k0``)."""
    a = np.asarray(active) > level
    a[:k0] = False
    d = np.diff(np.concatenate([[0], a.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    keep = (stops - starts) >= min_len
    return np.stack([starts[keep], stops[keep]], -1).astype(np.int64).reshape(-1, 2)
