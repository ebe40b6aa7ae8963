"""kneejax and the qmt toolbox's knee pipeline, side by side (optional benchmark; needs ``qmt``).

    .venv/bin/pip install qmt
    .venv/bin/python benchmarks/qmt_side_by_side.py [--sim-trials 3] [--seeds 1 2] [--json out.json] [--figures docs/img]

1. The real recording ``../shared/data/qmt/full_body_example_data.mat`` (qmt's full-body example,
   MIT), both knees. Orientation: the file's ``quat`` fields do not describe the IMU frames (their
   body-frame rates differ from the gyroscope by a rotation; see docs/real_data.md), so both
   pipelines get the same 6D orientation from ``kneejax.orientation.estimate_orientation``.
   kneejax: automatic calibration windows (``kneejax.windows``), ``calibrate``, ``estimate``.
   qmt: ``jointAxisEstHingeOlsson`` on the whole recording with the settings of qmt's
   full-body example for the knee (sample selection), segment frames ``z = hinge``,
   ``y = still-period gravity`` (``quatFrom2Axes``, as that example), ``headingCorrection`` with
   the 1D joint ``[0, 0, 1]``, then the shank-in-thigh rotation decomposed as intrinsic ``z-y-x``
   Euler angles. With ``(x', y', z') = (Y, Z, X)`` of kneejax's anatomical frames that is exactly
   kneejax's ``Rx(FE) Rz(IE) Ry(AA)``, so the angles compare one to one. The overall sign of each
   qmt angle set is fixed as kneejax fixes its own (mean FE over the hinge window positive).
   Reported: RMS difference and correlation of the FE curves, both knees.
2. Simulated sessions with truth (``kneejax.sim.simulate_session``): the same two pipelines on the
   vendor orientations of the simulation, with the session's true ``still`` / ``hinge_cal``
   windows given to both (Olsson's fit on ``hinge_cal``, qmt's segment frames from the still
   gravity), RMS error per axis over the trial windows.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings

import numpy as np

import kneejax
from kneejax import orientation, sim, windows
from kneejax import readers as io

QMT_DATA = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "qmt", "full_body_example_data.mat")
#: qmt's full-body example, settings of jointAxisEstHingeOlsson for the knee (lower_leg_*)
OLSSON_KNEE = dict(wa=10, wg=3, useSampleSelection=True, angRateEnergyThreshold=51, winSize=41, dataSize=7500, tol=1e-8, quiet=True)


def _axis_angle(u, v):
    """Angle (deg) between two axes, sign ignored."""
    u, v = np.asarray(u, np.float64), np.asarray(v, np.float64)
    return float(np.degrees(np.arccos(min(abs(u @ v) / (np.linalg.norm(u) * np.linalg.norm(v)), 1.0))))


def qmt_knee(qmt, d, still, hinge=None, olsson_settings=None, heading_settings=None):
    """qmt's knee pipeline on a session dict; returns (angles (N,3) deg [FE, IE, AA], info).

    ``heading_settings``: ``qmt.headingCorrection``'s ``estSettings`` (its defaults where ``None``;
    the data rate is lowered to 4 Hz where the sampling rate is no multiple of 5 Hz)."""
    fs = float(d["fs"])
    n = len(d["thigh_gyr"])
    t = np.arange(n) / fs
    sl = slice(None) if hinge is None else slice(*hinge)
    j1, j2 = qmt.jointAxisEstHingeOlsson(
        d["thigh_acc"][sl], d["shank_acc"][sl], d["thigh_gyr"][sl], d["shank_gyr"][sl],
        estSettings=dict(olsson_settings or {"quiet": True}),
    )
    j1, j2 = np.ravel(j1), np.ravel(j2)
    st = slice(*still)
    q_bs_t = qmt.quatFrom2Axes(z=j1, y=qmt.normalized(d["thigh_acc"][st].mean(axis=0)), exactAxis="y")
    q_bs_s = qmt.quatFrom2Axes(z=j2, y=qmt.normalized(d["shank_acc"][st].mean(axis=0)), exactAxis="y")
    seg_t = qmt.qmult(qmt.normalized(np.asarray(d["thigh_quat"], float)), q_bs_t)
    seg_s = qmt.qmult(qmt.normalized(np.asarray(d["shank_quat"], float)), q_bs_s)
    est = dict(heading_settings or {})
    if not np.isclose(fs % est.get("dataRate", 5.0), 0.0):  # qmt needs fs divisible by its data rate
        est["dataRate"] = 4.0
    est = est or None
    out = qmt.headingCorrection(d["thigh_gyr"], d["shank_gyr"], seg_t, seg_s, t, np.array([0.0, 0.0, 1.0]), {}, est)
    q_rel = qmt.qrel(seg_t, out[0])
    e = np.degrees(qmt.eulerAngles(q_rel, "zyx", True))  # [z, y, x] = [FE, IE, AA]
    h = slice(*(hinge if hinge is not None else (0, n)))
    if np.mean(e[h, 0]) < 0:  # both hinge axes flipped: FE and AA change sign, IE not
        e[:, 0] *= -1
        e[:, 2] *= -1
    return e, {"j_thigh": j1.tolist(), "j_shank": j2.tolist(), "delta_filt_deg_end": float(np.degrees(out[2][-1]))}


def kneejax_with_axes(s, cal, j_thigh, j_shank, window: slice):
    """kneejax with its hinge axes replaced by given ones (signs fixed by kneejax's own rules on
    ``window``: the hinge_cal window, or the walking where none was detected)."""
    import equinox as eqx
    import jax.numpy as jnp

    from kneejax.calibration import mean_flexion_sign, relative_sign

    h = window
    qt, qs = jnp.asarray(s.thigh_quat[h], jnp.float32), jnp.asarray(s.shank_quat[h], jnp.float32)
    nt, ns = jnp.asarray(j_thigh, jnp.float32), jnp.asarray(j_shank, jnp.float32)
    ns = ns * jnp.where(relative_sign(nt, ns, qt, qs) >= 0, 1.0, -1.0)
    c = eqx.tree_at(lambda c: (c.n_thigh, c.n_shank), cal, (nt, ns))
    f = mean_flexion_sign(c, qt, qs)
    c = eqx.tree_at(lambda c: (c.n_thigh, c.n_shank), c, (f * nt, f * ns))
    return np.asarray(kneejax.estimate(s, c).angles, np.float64)


def kneejax_knee(d):
    s = kneejax.validate_session(d, source="bench")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = kneejax.calibrate(s)
    r = kneejax.estimate(s, cal)
    return s, cal, r, np.asarray(r.angles, np.float64)


def with_filter_orientation(d):
    q = np.asarray(orientation.estimate_orientation(np.stack([d["thigh_gyr"], d["shank_gyr"]]), np.stack([d["thigh_acc"], d["shank_acc"]]), fs=float(d["fs"])), np.float64)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    out = dict(d)
    out["thigh_quat"], out["shank_quat"] = q[0], q[1]
    return out


def quat_gyro_mismatch(quat, gyr, fs, sl=slice(None)):
    """RMS (rad/s) of (body-frame rate from consecutive quaternions) - gyro, and the gyro's RMS."""
    from kneejax.rotations import quat_conj, quat_mul, quat_to_rotvec

    q = np.asarray(quat, np.float64)
    rv = np.asarray(quat_to_rotvec(quat_mul(quat_conj(q[:-1]), q[1:]))) * fs
    g = 0.5 * (gyr[:-1] + gyr[1:])
    e = (rv - g)[sl]
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1)))), float(np.sqrt(np.mean(np.sum(g[sl] ** 2, axis=1))))


def real_recording(qmt, figures):
    res = {}
    for side in ("left", "right"):
        raw = io.read_qmt_mat(QMT_DATA, side=side)
        n = len(raw["thigh_gyr"])
        walk = slice(int(55 * raw["fs"]), n)
        mism = {seg: quat_gyro_mismatch(raw[f"{seg}_quat"], raw[f"{seg}_gyr"], raw["fs"], walk) for seg in ("thigh", "shank")}
        d = with_filter_orientation(raw)
        d, rep = windows.fill_windows(d, source=f"qmt example, {side} knee")
        t0 = time.time()
        s, cal, r, kj = kneejax_knee(d)
        t_kj = time.time() - t0
        t0 = time.time()
        qa, info = qmt_knee(qmt, d, tuple(d["still"]), None, OLSSON_KNEE)
        t_q = time.time() - t0
        # qmt's overall sign with kneejax's rule, on kneejax's hinge window (the walking where the
        # recording has no flexion-only movement: kneejax then calibrates from the movement)
        h = slice(*d["hinge_cal"]) if "hinge_cal" in d else walk
        if np.mean(qa[h, 0]) < 0:
            qa[:, 0] *= -1
            qa[:, 2] *= -1
        diff = kj - qa
        rms = np.sqrt(np.mean(diff**2, axis=0))
        hyb = kneejax_with_axes(s, cal, info["j_thigh"], info["j_shank"], h)
        hyb_rms = float(np.sqrt(np.mean((hyb[:, 0] - qa[:, 0]) ** 2)))
        hyb_r = float(np.corrcoef(hyb[:, 0], qa[:, 0])[0, 1])
        r_fe = float(np.corrcoef(kj[:, 0], qa[:, 0])[0, 1])
        phases = {"standing 0-4 s": (0, 4), "sitting 15-38 s": (15, 38), "standing 45-48 s": (45, 48), "walking 55-100 s": (55, 100)}
        ph = {}
        for name, (a, b) in phases.items():
            sl = slice(int(a * s.fs), min(int(b * s.fs), s.n))
            ph[name] = {
                "kneejax_fe_p5_p50_p95": np.percentile(kj[sl, 0], [5, 50, 95]).round(1).tolist(),
                "qmt_fe_p5_p50_p95": np.percentile(qa[sl, 0], [5, 50, 95]).round(1).tolist(),
                "fe_rms_diff": float(np.sqrt(np.mean(diff[sl, 0] ** 2))),
                "fe_r": float(np.corrcoef(kj[sl, 0], qa[sl, 0])[0, 1]),
            }
        res[side] = {
            "windows": rep.describe(),
            "file_quat_vs_gyro_rms_rad_s_walking": mism,
            "kneejax": {
                "hinge_fit": "gravity-aided robust" if float(cal.hinge_aided) else "gyro only (Seel 2014)",
                "hinge_residual_deg_s": float(np.degrees(float(cal.residual_rms))),
                "gyro_only_relative_residual": float(cal.gyro_only_relative_residual),
                "vertical_rms": float(cal.vertical_rms),
                "axes_vs_olsson_deg": [_axis_angle(cal.n_thigh, info["j_thigh"]), _axis_angle(cal.n_shank, info["j_shank"])],
                "fe_p5_p50_p95_walking": np.percentile(kj[walk, 0], [5, 50, 95]).round(1).tolist(),
                "fe_p50_sitting": float(np.median(kj[int(15 * raw["fs"]):int(38 * raw["fs"]), 0])),
                "fe_p50_standing_45_48": float(np.median(kj[int(45 * raw["fs"]):int(48 * raw["fs"]), 0])),
                "identifiability": float(cal.identifiability),
                "sign_agreement": float(cal.sign_agreement),
                "update_share": float(r.update_share),
                "case1a_share": float(np.mean(np.asarray(r.case1a))),
                "case1b_share": float(np.mean(np.asarray(r.case1b))),
                "longest_gap_s": float(r.longest_gap_s),
                "seconds": t_kj,
            },
            "qmt": {**info, "seconds": t_q},
            "rms_diff_deg": dict(zip(("fe", "ie", "aa"), rms.round(2).tolist())),
            "fe_r": r_fe,
            "kneejax_with_olsson_axes_vs_qmt": {"fe_rms_diff": hyb_rms, "fe_r": hyb_r,
                                                "fe_p5_p50_p95_walking": np.percentile(hyb[walk, 0], [5, 50, 95]).round(1).tolist(),
                                                "fe_p50_sitting": float(np.median(hyb[int(15 * s.fs):int(38 * s.fs), 0]))},
            "phases": ph,
        }
        if figures:
            from kneejax import plots

            plots.plot_result(s, r, cal, os.path.join(figures, f"qmt_{side}_knee.png"), title=f"qmt full-body example, {side} knee (kneejax, automatic windows)")
            _overlay(s, kj, qa, os.path.join(figures, f"qmt_{side}_knee_vs_qmt.png"), f"{side} knee: FE, kneejax vs qmt")
    return res


def _overlay(s, kj, qa, path, title):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 3.2), constrained_layout=True)
    a = fig.subplots()
    a.axvspan(s.still[0] / s.fs, s.still[1] / s.fs, color="0.85", label="still window")
    if s.hinge_cal is not None:
        a.axvspan(s.hinge_cal[0] / s.fs, s.hinge_cal[1] / s.fs, color="#fde7c4", label="hinge_cal window")
    a.plot(s.t, kj[:, 0], lw=0.9, label="kneejax FE")
    a.plot(s.t, qa[:, 0], lw=0.9, label="qmt FE (Olsson + headingCorrection)")
    a.set_xlabel("time (s)")
    a.set_ylabel("FE (deg)")
    a.set_title(title, fontsize=10)
    a.legend(fontsize=8, loc="upper left")
    a.grid(alpha=0.3)
    fig.savefig(path, dpi=110)


def simulated(qmt, movements, seeds, n_trials):
    rows = []
    for movement in movements:
        for seed in seeds:
            d = sim.simulate_session(movement, n_trials=n_trials, seed=seed)
            mask = np.zeros(len(d["thigh_gyr"]), bool)
            for a, b in d["trials"]:
                mask[a:b] = True
            truth = d["truth_deg"]
            _, cal, _, kj = kneejax_knee(d)
            qa, _ = qmt_knee(qmt, d, tuple(d["still"]), tuple(d["hinge_cal"]), {"quiet": True})
            e_k = np.sqrt(np.mean((kj[mask] - truth[mask]) ** 2, axis=0))
            e_q = np.sqrt(np.mean((qa[mask] - truth[mask]) ** 2, axis=0))
            rows.append({"movement": movement, "seed": seed, "kneejax_rms": e_k.round(2).tolist(), "qmt_rms": e_q.round(2).tolist(),
                         "kneejax_hinge_fit": "aided" if float(cal.hinge_aided) else "gyro"})
            print(f"  {movement:9s} seed {seed}: kneejax FE/IE/AA {e_k[0]:6.2f} {e_k[1]:6.2f} {e_k[2]:6.2f} | qmt {e_q[0]:6.2f} {e_q[1]:6.2f} {e_q[2]:6.2f} deg"
                  f" (kneejax hinge fit: {rows[-1]['kneejax_hinge_fit']})", flush=True)
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sim-trials", type=int, default=3)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    p.add_argument("--movements", nargs="+", default=["pure_fe", "combined"])
    p.add_argument("--json", help="write the numbers here")
    p.add_argument("--figures", help="write PNGs here")
    p.add_argument("--skip-real", action="store_true")
    p.add_argument("--skip-sim", action="store_true")
    args = p.parse_args(argv)
    try:
        import qmt
    except ImportError:
        print("qmt is not installed (pip install qmt): nothing to compare with", file=sys.stderr)
        return 1
    if args.figures:
        os.makedirs(args.figures, exist_ok=True)
    out = {}
    if not args.skip_real:
        out["real"] = real_recording(qmt, args.figures)
        for side, r in out["real"].items():
            print(f"{side} knee: FE RMS difference {r['rms_diff_deg']['fe']:.1f} deg, r = {r['fe_r']:.3f}; "
                  f"IE {r['rms_diff_deg']['ie']:.1f}, AA {r['rms_diff_deg']['aa']:.1f}")
            print("  " + r["windows"].replace("\n", "\n  "))
            print("  kneejax:", json.dumps(r["kneejax"]))
            print("  kneejax with qmt's (Olsson) hinge axes vs qmt:", json.dumps(r["kneejax_with_olsson_axes_vs_qmt"]))
            for name, v in r["phases"].items():
                print(f"  {name:18s} kneejax FE p5/50/95 {v['kneejax_fe_p5_p50_p95']}  qmt {v['qmt_fe_p5_p50_p95']}  RMS diff {v['fe_rms_diff']:.1f}  r {v['fe_r']:.2f}")
    if not args.skip_sim:
        print("simulated sessions (RMS error vs truth over the trial windows, deg):")
        out["sim"] = simulated(qmt, args.movements, args.seeds, args.sim_trials)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
