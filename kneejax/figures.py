"""The paper's figures for the simulated knee analog (``reproduce --figures DIR``), as PNG.

* Fig. 3a / 3b: yaw angle of both IMUs (relative to their own world frames) over the first minutes
  of the pure-FE session, and the Case 1a / Case 1b booleans;
* Figs. 4, 5a, 5b, 7: differences between truth and estimate with (black) and without (red, Eq. 5)
  the correction, for one pure-FE, pure-IE, pure-AA and combined trial;
* Fig. 8: estimated versus true FE over all combined trials, with the least-squares line.

Needs matplotlib (``pip install kneejax[plot]``).
"""

from __future__ import annotations

import os

import numpy as np

from .api import estimate
from .estimator import Signals
from .metrics import AXES, angle_error
from .plots import yaw_of_hinge


def _plt():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ValueError("--figures needs matplotlib: pip install 'kneejax[plot]'") from e
    return plt


def yaw_deg(quat: np.ndarray) -> np.ndarray:
    """Fig. 2's yaw: the heading of the sensor's x axis projected on its world's horizontal plane, deg."""
    return yaw_of_hinge(quat, np.array([1.0, 0.0, 0.0]))


def _error_figure(plt, res, k, fs, title, path):
    tr = res["traces"]
    m = tr["mask"][k]
    idx = np.flatnonzero(m)
    t = idx / fs
    fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(t, -angle_error(tr["angles_eq5"][k, idx, i], tr["truth"][k, idx, i]), color="tab:red", lw=1, label="without correction (Eq. 5)")
        ax.plot(t, -angle_error(tr["angles"][k, idx, i], tr["truth"][k, idx, i]), color="black", lw=1, label="with correction (Eq. 9)")
        ax.set_ylabel(f"{AXES[i]} error (deg)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(title)
    axes[-1].set_xlabel("time in trial window (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figures(sessions: dict, results: dict, out_dir: str | os.PathLike) -> list[str]:
    """Write the figures listed in the module docstring; returns their paths."""
    plt = _plt()
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    if "pure_fe" in sessions:
        s = sessions["pure_fe"]
        cal = results["pure_fe"]["calibration"]
        stop = min(s.n, int(180 * s.fs))
        sig = Signals.from_session(s, 0, stop)
        out = estimate(sig, cal)
        t = np.arange(stop) / s.fs
        fig, (a, b) = plt.subplots(2, 1, figsize=(9, 5), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
        a.plot(t, yaw_deg(s.thigh_quat[:stop]), color="tab:green", label="thigh IMU")
        a.plot(t, yaw_deg(s.shank_quat[:stop]), color="tab:blue", label="shank IMU")
        a.set_ylabel("yaw (deg)")
        a.legend(fontsize=8)
        a.set_title("Fig. 3 (simulated): (a) yaw of both IMUs in their own world frames; (b) hinge criteria")
        for lo, hi in (s.still, s.hinge_cal):
            a.axvspan(lo / s.fs, hi / s.fs, color="0.9" if (lo, hi) == tuple(s.still) else "0.97")
        b.plot(t, np.asarray(out.case1a), color="black", lw=1, label="Case 1a (stationary)")
        b.plot(t, np.asarray(out.case1b) * 0.9, color="0.5", lw=1, ls="--", label="Case 1b (rotating)")
        b.set_ylabel("criteria")
        b.set_xlabel("time (s)")
        b.legend(fontsize=8, loc="right")
        fig.tight_layout()
        p = os.path.join(out_dir, "fig3_yaw_and_criteria.png")
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    for mv, name, title in (
        ("pure_fe", "fig4_errors_pure_fe.png", "Fig. 4 (simulated): pure FE trial, truth minus estimate"),
        ("pure_ie", "fig5a_errors_pure_ie.png", "Fig. 5a (simulated): pure IE trial, truth minus estimate"),
        ("pure_aa", "fig5b_errors_pure_aa.png", "Fig. 5b (simulated): pure AA trial, truth minus estimate"),
        ("combined", "fig7_errors_combined.png", "Fig. 7 (simulated): combined trial, truth minus estimate"),
    ):
        if mv in results:
            p = os.path.join(out_dir, name)
            _error_figure(plt, results[mv], 0, sessions[mv].fs, title, p)
            paths.append(p)
    if "combined" in results:
        tr = results["combined"]["traces"]
        m = tr["mask"]
        x, y = tr["truth"][..., 0][m], tr["angles"][..., 0][m]
        met = results["combined"]["corrected"].as_dict()["FE"]
        fig, ax = plt.subplots(figsize=(5, 5))
        ax.plot(x, y, ",", color="tab:blue", alpha=0.3)
        xs = np.array([x.min(), x.max()])
        ax.plot(xs, met["slope"] * xs + met["b"], color="tab:red", label=f"fit: slope {met['slope']:.3f}, b {met['b']:.2f}, r {met['r']:.3f}")
        ax.set_xlabel("true FE (deg)")
        ax.set_ylabel("IMU-estimated FE (deg)")
        ax.set_title("Fig. 8 (simulated): combined trials")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        p = os.path.join(out_dir, "fig8_fe_estimate_vs_truth.png")
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths
