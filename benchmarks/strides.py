"""Strides on the real walking recordings: events from the shank (kneejax.events), the stride table (kneejax.strides).

    PYTHONPATH=. .venv/bin/python benchmarks/strides.py [--pairs 4] [--no-qmt-recording]
        [--ic-feature minimum|zero_crossing] [--write-docs] [--figures DIR] [--landings] [--json OUT]

Recordings (../shared/data/README.md): the gaittoolbox trial ``S02-Trial-Walk-1`` (Sy et al. 2019;
its four thigh-shank pairs, two per knee, read and estimated as benchmarks/real_walking.py does:
``kneejax estimate --thigh T.txt --shank S.txt`` with the default settings) and the qmt example
recording's two knees (orientations from kneejax's filter, windows detected, as
benchmarks/qmt_walking.py; walking 55-100 s). Angles are signed for each knee (``for_knee``).

Per recording: mid-swings, strides, whether the strides between the first and the last found
in the walking part follow one another without a gap (each stride's next IC is the following
stride's IC), stride time and the stride table's means and SDs. On the gaittoolbox trial also the
events against the optical markers of the whole trial (``rawvicon``): heel strike and toe-off as
Zeni et al. (2008) define them from the heel and toe markers relative to the sacrum (the
posterior iliac spines' midpoint) along the pelvis's forward direction; IC - heel strike and TO -
toe-off, ms (median and range over the strides).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import kneejax
from kneejax import events, readers, strides, windows
from kneejax.readers.xsens import read_xsens_file

DOC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "docs", "real_data.md")
BEGIN, END = "<!-- strides.py: begin -->", "<!-- strides.py: end -->"
#: the stride-table columns summarised per recording (mean +- SD)
SUMMARY = ("stride_time_s", "stance_pct", "peak_flexion_stance_deg", "peak_flexion_swing_deg", "fe_range_deg", "ie_range_deg", "aa_range_deg")


@dataclasses.dataclass
class Recording:
    """One knee of one recording: its angles (deg, signed for the knee), shank rate (rad/s) and walking part."""

    name: str
    knee: str
    fs: float
    angles: np.ndarray
    rate: np.ndarray
    walk: tuple[int, int]  # [start, stop) samples of the walking part
    markers: tuple[np.ndarray, np.ndarray] | None = None  # (heel strikes, toe-offs) in the session's samples


def _estimate(session, knee: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the calibration's warnings are the CLI's summary, not this table's
        cal = kneejax.calibrate(session)
    angles = np.asarray(kneejax.for_knee(kneejax.estimate_default(session, cal).result, knee).angles, np.float64)
    return angles, events.sagittal_rate(np.asarray(session.shank_gyr), np.asarray(cal.n_shank))


def zeni_events(mat: dict, side: str) -> tuple[np.ndarray, np.ndarray]:
    """Heel strikes and toe-offs (frames) of one leg from the markers (Zeni et al. 2008)."""
    from scipy.signal import find_peaks

    sacrum = 0.5 * (mat["LPSI"] + mat["RPSI"])
    forward = 0.5 * (mat["LASI"] + mat["RASI"]) - sacrum
    forward[:, 2] = 0.0
    forward /= np.linalg.norm(forward, axis=1, keepdims=True)
    heel = np.einsum("ij,ij->i", mat[f"{side}HEE"] - sacrum, forward)
    toe = np.einsum("ij,ij->i", mat[f"{side}TOE"] - sacrum, forward)
    # prominence: half a step length (mm), so that the stand's marker noise makes no event
    hs, _ = find_peaks(heel, prominence=150.0)
    to, _ = find_peaks(-toe, prominence=150.0)
    return hs, to


def gaittoolbox(n_pairs: int) -> list[Recording]:
    from real_walking import DATA, PAIRS, TRIAL, imu_path
    from scipy.io import loadmat

    mat = loadmat(os.path.join(DATA, "rawvicon", f"{TRIAL}.mat"), simplify_cells=True)
    out = []
    for name, knee, thigh, shank in PAIRS[:n_pairs]:
        t_path = imu_path(DATA, thigh)
        d = readers.read_recording(t_path, shank=imu_path(DATA, shank))
        session, _ = readers.load_recording_dict(d, t_path)
        angles, rate = _estimate(session, knee)
        # the marker frames are the exports' rows; the session's samples are packets
        frame_of = np.searchsorted(read_xsens_file(t_path)["counter"], d["xsens_counter"])
        hs, to = zeni_events(mat, knee[0].upper())
        markers = tuple(np.searchsorted(frame_of, x) for x in (hs, to))
        out.append(Recording(f"gaittoolbox {name}", knee, float(session.fs), angles, rate, (0, session.n), markers))
    return out


def qmt_recording() -> list[Recording]:
    from qmt_side_by_side import QMT_DATA, with_filter_orientation
    from qmt_walking import WALK_S

    out = []
    for side in ("left", "right"):
        d = with_filter_orientation(readers.read_qmt_mat(QMT_DATA, side=side))
        d, _ = windows.fill_windows(d, source=f"qmt example, {side} knee")
        session = kneejax.validate_session(d, source=f"qmt {side}")
        angles, rate = _estimate(session, side)
        walk = (int(WALK_S[0] * session.fs), min(int(WALK_S[1] * session.fs), session.n))
        out.append(Recording(f"qmt {side}", side, float(session.fs), angles, rate, walk))
    return out


def _offsets_ms(found: np.ndarray, truth: np.ndarray, fs: float, span: tuple[int, int]) -> list[float]:
    """Per found event inside ``span``, its offset from the nearest true event, ms."""
    found = found[(found >= span[0]) & (found <= span[1])]
    if len(found) == 0 or len(truth) == 0:
        return []
    d = found[:, None] - truth[None, :]
    return (d[np.arange(len(found)), np.argmin(np.abs(d), axis=1)] / fs * 1e3).tolist()


def walking_gait(rec: Recording, params: events.GaitParams) -> tuple[events.GaitEvents, np.ndarray]:
    """The recording's gait events and its strides inside the walking part (S, 3)."""
    gait = events.gait_events(rec.rate, rec.fs, params)
    a, b = rec.walk
    return gait, gait.strides[(gait.strides[:, 0] >= a) & (gait.strides[:, 2] <= b)]


def row(rec: Recording, params: events.GaitParams) -> dict:
    gait, walking = walking_gait(rec, params)
    a, b = rec.walk
    table = strides.stride_table(rec.angles, gait._replace(strides=walking), rec.fs)
    gaps = int(np.sum(walking[1:, 0] != walking[:-1, 2])) if len(walking) else 0
    mids = gait.mid_swing[(gait.mid_swing >= (walking[0, 0] if len(walking) else b)) & (gait.mid_swing <= (walking[-1, 2] if len(walking) else a))]
    out = {
        "recording": rec.name, "knee": rec.knee, "fs": rec.fs,
        "mid_swings": int(len(gait.mid_swing)), "strides": int(len(gait.strides)), "walking_strides": int(len(walking)),
        "gaps": gaps, "swings_between": int(len(mids)),
        "stride_times_s": np.round(table.column("stride_time_s"), 3).tolist(),
        "mean": dict(zip([m.name for m in table.metrics], np.round(table.mean, 3).tolist(), strict=True)),
        "sd": dict(zip([m.name for m in table.metrics], np.round(table.sd, 3).tolist(), strict=True)),
        "note": table.note,
    }
    if rec.markers is not None and len(walking):
        span = (int(walking[0, 0]), int(walking[-1, 2]))
        out["ic_minus_heel_strike_ms"] = _offsets_ms(np.unique(walking[:, [0, 2]]), rec.markers[0], rec.fs, span)
        out["to_minus_toe_off_ms"] = _offsets_ms(walking[:, 1], rec.markers[1], rec.fs, span)
    return out


def _spread(values: list[float]) -> str:
    return "" if not values else f"{np.median(values):+.0f} [{min(values):+.0f}, {max(values):+.0f}]"


def markdown(rows: list[dict], feature: str) -> str:
    lines = [f"IC from the shank's rate: `{feature}`. Means +- SD over each recording's walking strides.", "",
             "| recording | walking strides (gaps) | stride time (s) | stance (%) | peak flexion stance / swing (deg) "
             "| FE / IE / AA range (deg) | IC - heel strike (ms) | TO - toe-off (ms) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        m, s = r["mean"], r["sd"]
        if not r["walking_strides"]:
            lines.append(f"| {r['recording']} | 0 | {r['note']} | | | | | |")
            continue
        lines.append(
            f"| {r['recording']} | {r['walking_strides']} ({r['gaps']}) | {m['stride_time_s']:.2f} +- {s['stride_time_s']:.2f} "
            f"| {m['stance_pct']:.1f} +- {s['stance_pct']:.1f} "
            f"| {m['peak_flexion_stance_deg']:.1f} +- {s['peak_flexion_stance_deg']:.1f} / {m['peak_flexion_swing_deg']:.1f} +- {s['peak_flexion_swing_deg']:.1f} "
            f"| {m['fe_range_deg']:.1f} / {m['ie_range_deg']:.1f} / {m['aa_range_deg']:.1f} "
            f"| {_spread(r.get('ic_minus_heel_strike_ms', []))} | {_spread(r.get('to_minus_toe_off_ms', []))} |")
    return "\n".join(lines)


def write_figures(recs: list[Recording], params: events.GaitParams, folder: str) -> None:
    """The gait-cycle figure per recording (gaittoolbox: the first pair of each knee), left beside right."""
    from kneejax.report_figures import gait_cycle_figure

    groups: dict[str, dict[str, strides.GaitCycle]] = {}
    for rec in recs:
        source = rec.name.split()[0]
        gait, walking = walking_gait(rec, params)
        groups.setdefault(source, {}).setdefault(rec.knee, strides.gait_cycle(rec.angles, gait._replace(strides=walking)))
    os.makedirs(folder, exist_ok=True)
    for source, cycles in groups.items():
        path = os.path.join(folder, f"gait_cycle_{source}.png")
        with open(path, "wb") as f:
            f.write(gait_cycle_figure(dict(sorted(cycles.items())), title=f"{source}: knee angles over the gait cycle (kneejax, default settings)"))
        print(f"wrote {path}")


def simulated_landings(seed: int = 0) -> tuple[Recording, np.ndarray]:
    """A simulated drop-landing session (``kneejax.sim_human``, 45 s) as kneejax estimates it, and the
    contacts found in its shank acceleration: there is no real landing recording here."""
    from kneejax import sim_human

    d = sim_human.simulate_human("drop_landing", seed=seed)
    session = kneejax.validate_session(d, source=f"sim_human drop_landing seed {seed}")
    angles, rate = _estimate(session, "right")
    rec = Recording(f"simulated drop landings (seed {seed})", "right", float(session.fs), angles, rate, (0, session.n))
    return rec, events.landing_contacts(np.asarray(session.shank_acc), rec.fs)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--pairs", type=int, default=4, choices=range(0, 5), help="gaittoolbox pairs (0-4)")
    p.add_argument("--no-qmt-recording", action="store_true", help="leave the qmt example recording out")
    p.add_argument("--ic-feature", default=events.GaitParams().ic_feature, choices=events.IC_FEATURES, help="the IC feature (kneejax.events)")
    p.add_argument("--write-docs", action="store_true", help="write the table into docs/real_data.md")
    p.add_argument("--figures", metavar="DIR", help="write the gait-cycle figures (PNG) into DIR (matplotlib)")
    p.add_argument("--landings", action="store_true", help="also the landing table (and with --figures its figure) of a simulated drop-landing session")
    p.add_argument("--json", help="write the rows here")
    a = p.parse_args(argv)
    params = events.GaitParams(ic_feature=a.ic_feature)
    recs = gaittoolbox(a.pairs) + ([] if a.no_qmt_recording else qmt_recording())
    rows = [row(r, params) for r in recs]
    for r in rows:
        print(f"{r['recording']}: {r['mid_swings']} mid-swings, {r['strides']} strides, {r['walking_strides']} in the walking part "
              f"with {r['gaps']} gaps ({r['swings_between']} mid-swings from its first stride to its last); stride times {r['stride_times_s']}")
    table = markdown(rows, a.ic_feature)
    print(table)
    if a.write_docs:
        from doc_tables import replace_block

        replace_block(DOC, BEGIN, END, table)
    if a.figures:
        write_figures(recs, params, a.figures)
    if a.landings:
        rec, contacts = simulated_landings()
        table = strides.landing_table(rec.angles, contacts, rec.fs)
        print(f"{rec.name}: {len(contacts)} landings\n" + strides.format_table(table))
        if a.figures:
            from kneejax.report_figures import landing_figure

            path = os.path.join(a.figures, "landings_sim.png")
            with open(path, "wb") as f:
                f.write(landing_figure(rec.angles, contacts, rec.fs, title=f"{rec.name}: kneejax's angles aligned at each contact"))
            print(f"wrote {path}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
