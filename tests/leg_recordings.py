"""Test helper: small recordings shaped like real ones (a stand, then movement), with known axes.

A kinematic model of one leg, cheap enough for unit tests: the thigh turns in 3D (hip flexion,
abduction, the walking turn), the knee turns by ``Rx(FE) Rz(IE) Ry(AA)`` about the thigh's hinge
``x`` (docs/CONVENTIONS.md), each IMU sits on its segment at a random mounting. The gyroscopes are
the exact rates of the sampled orientations, the accelerometers see gravity (no linear
acceleration) plus noise, the quaternions map sensor -> world (z up). Each part starts and ends
in the zero pose (1 s ramps). Movements:

* ``"stand"``: quiet standing (the zero pose) with gyro noise;
* ``"flexion"``: the flexion-only calibration movement: knee flexions to 60-90 deg with the hip
  flexing and abducting (IE = AA = 0), so the thigh turns about more than the hinge;
* ``"walk"``: gait-like cycles (1.1 s): FE 5-60 deg, hip flexion +-20 deg, IE +-8 deg and AA
  +-4 deg *not* proportional to FE (their own phases and harmonics: real knees in gait), a slow turn;
* ``"land"``: drop-landing-like bouts: fast flexion to 70 deg and back with IE/AA excursions
  of their own timing, standing in between.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

G = 9.81


def _rot(axis: str, angle: np.ndarray) -> Rotation:
    return Rotation.from_euler(axis, np.asarray(angle)[:, None])


def _movement(kind: str, t: np.ndarray, rng) -> dict[str, np.ndarray]:
    """Joint angles (rad) over ``t`` (s from the part's start): hip flex/abd, turn psi, knee FE/IE/AA."""
    z = np.zeros_like(t)
    d = np.radians
    if kind == "stand":
        return dict(hip=z, abd=z, psi=z, fe=z, ie=z, aa=z)
    if kind == "flexion":
        period = rng.uniform(2.2, 2.8)
        ph = 2 * np.pi * t / period
        bump = 0.5 * (1 - np.cos(ph))
        return dict(hip=d(25) * bump, abd=d(10) * np.sin(0.37 * ph), psi=d(20) * np.sin(0.21 * ph),
                    fe=d(rng.uniform(60, 90)) * bump, ie=z, aa=z)
    if kind == "walk":
        ph = 2 * np.pi * t / 1.1
        fe = d(32) - d(27) * np.cos(ph) + d(6) * np.sin(2 * ph)
        return dict(hip=d(20) * np.sin(ph + 0.8), abd=d(4) * np.sin(ph), psi=d(40) * np.sin(2 * np.pi * t / 25.0),
                    fe=fe, ie=d(8) * np.sin(ph + 1.9) + d(3) * np.sin(3 * ph), aa=d(4) * np.sin(2 * ph + 0.7))
    if kind == "land":
        period = 4.0
        u = np.mod(t, period) / 1.2  # 1.2 s landing, then standing
        bump = np.where(u < 1, np.sin(np.pi * np.clip(u, 0, 1)) ** 2, 0.0)
        k = np.floor(t / period)
        return dict(hip=d(35) * bump, abd=d(5) * bump * np.cos(k), psi=z,
                    fe=d(70) * bump, ie=d(10) * np.sin(2 * np.pi * np.clip(u, 0, 1)) * (u < 1) * np.cos(1.7 * k),
                    aa=d(6) * np.sin(4 * np.pi * np.clip(u, 0, 1)) * (u < 1))
    raise ValueError(kind)


def leg_recording(parts, fs: float = 100.0, seed: int = 0, gyr_noise: float = 0.01, acc_noise: float = 0.03, wobble=None) -> dict:
    """A session dictionary for ``parts`` = ``[(movement, seconds), ...]`` (see the module docstring).

    ``wobble``: ``(segment, amplitude deg, frequency Hz, axis)``: that IMU oscillates on its strap
    about ``axis`` (sensor frame) by ``amplitude * sin(2 pi f t)`` during the movement parts (a
    loose strap), in its orientation, so gyro and quaternions agree.

    Extra keys: ``sim_hinge_thigh`` / ``sim_hinge_shank`` (the hinge in each sensor frame) and
    ``sim_parts`` (``[start, stop)`` samples of each part).
    """
    rng = np.random.default_rng(seed)
    angles: dict[str, list] = {k: [] for k in ("hip", "abd", "psi", "fe", "ie", "aa")}
    spans = []
    moving = []
    k = 0
    for kind, seconds in parts:
        n = int(round(seconds * fs))
        t = np.arange(n) / fs
        a = _movement(kind, t, rng)
        ramp = np.clip(np.minimum(t, t[-1] - t) / 1.0, 0.0, 1.0) if n > 1 else np.zeros(n)
        env = 0.5 - 0.5 * np.cos(np.pi * ramp)  # each part starts and ends in the zero pose
        for key in angles:
            angles[key].append(env * a[key])
        moving.append(env * (kind != "stand"))
        spans.append((k, k + n))
        k += n
    a = {key: np.concatenate(v) for key, v in angles.items()}
    n = k + 1  # one more orientation than rates
    a = {key: np.concatenate([v, v[-1:]]) for key, v in a.items()}
    active = np.concatenate(moving + [np.zeros(1)])
    thigh = _rot("z", a["psi"]) * _rot("y", a["abd"]) * _rot("x", -a["hip"])
    shank = thigh * _rot("x", a["fe"]) * _rot("z", a["ie"]) * _rot("y", a["aa"])
    mounts = Rotation.random(2, random_state=rng.integers(1 << 31))
    out: dict = {"fs": float(fs)}
    for i, (seg, body) in enumerate((("thigh", thigh), ("shank", shank))):
        q = body * mounts[i]  # sensor -> world
        if wobble is not None and wobble[0] == seg:
            _, amp, hz, axis = wobble
            u = np.asarray(axis, np.float64) / np.linalg.norm(axis)
            phase = np.sin(2 * np.pi * hz * np.arange(n) / fs)
            q = q * Rotation.from_rotvec((np.radians(amp) * active * phase)[:, None] * u)
        rel = q[:-1].inv() * q[1:]
        gyr = rel.as_rotvec() * fs
        acc = q[:-1].inv().apply([0.0, 0.0, G])
        out[f"{seg}_gyr"] = gyr + gyr_noise * rng.standard_normal(gyr.shape)
        out[f"{seg}_acc"] = acc + acc_noise * rng.standard_normal(acc.shape)
        quat = q[:-1].as_quat()  # scalar last
        out[f"{seg}_quat"] = quat[:, [3, 0, 1, 2]]
        out[f"sim_hinge_{seg}"] = mounts[i].inv().apply([1.0, 0.0, 0.0])
    out["truth_deg"] = np.degrees(np.column_stack([a["fe"], a["ie"], a["aa"]]))[: n - 1]
    out["sim_parts"] = np.array(spans, dtype=np.int64)
    return out
