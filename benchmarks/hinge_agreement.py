"""Do the paper's updates agree as a hinge's? The default estimate's test, per recording (docs/corrections.md).

    .venv/bin/python benchmarks/hinge_agreement.py [--scenarios NAME ...] [--movements NAME ...]
                                                   [--seeds 1 2 3] [--duration S] [--json PATH]

For each recording: :func:`kneejax.estimate_default` (the paper's correction, then
:func:`kneejax.hinge_agreement.recording_agreement` of its updates, and ``standing`` where they
disagree), and the RMS angle between the corrections of update runs at most ``WINDOW_S`` apart,
the number of such pairs, and the correction picked. Recordings: the knee analog's scenarios of
:mod:`kneejax.scenarios` (hinges, and the false updates of ``vertical_ie`` / ``vertical_aa``), and
:func:`kneejax.sim_human.simulate_human` people with a flexion-only calibration movement
(consumer sensors; ``--duration`` seconds of movement, default each movement's own), their
windows as ``kneejax estimate`` fills them (``benchmarks/human.py``'s ``with_windows``). The
summary gives each group's range and how often each correction was picked.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from human import estimate_padded, with_windows  # noqa: E402

import kneejax  # noqa: E402
from kneejax import scenarios, sim_human  # noqa: E402
from kneejax.corrections import name_of  # noqa: E402
from kneejax.hinge_agreement import AGREEMENT_DEG, MIN_PAIRS, WINDOW_S  # noqa: E402


def judge(d: dict, source: str) -> dict:
    """The default estimate's test on one session dict: RMS (deg), pairs, the correction picked."""
    s = kneejax.validate_session(d, source=source)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the calibration's warnings are the command line's, not this table's
        cal = kneejax.calibrate(s)
    done = kneejax.estimate_default(s, cal, run=estimate_padded)
    a = done.agreement
    return {"rms_deg": None if a is None or not np.isfinite(a.rms_deg) else float(a.rms_deg),
            "pairs": 0 if a is None else int(a.pairs), "picked": name_of(done.params.correction)}


def recordings(args):
    """``(group, name, seed, session dict)`` of every recording asked for."""
    for name in args.scenarios:
        for seed in args.seeds:
            yield "analog", name, seed, scenarios.build(name, seed=seed)
    for mv in args.movements:
        for seed in args.seeds:
            d, _ = with_windows(sim_human.simulate_human(mv, seed, calibration_movement=True, duration_s=args.duration))
            yield "person", mv, seed, d


def table(rows: list[dict]) -> list[str]:
    out = ["| recording | seed | RMS between nearby updates (deg) | pairs | picked |", "|---|---|---|---|---|"]
    for r in rows:
        rms = "n/a" if r["rms_deg"] is None else f"{r['rms_deg']:.2f}"
        out.append(f"| {r['group']} `{r['name']}` | {r['seed']} | {rms} | {r['pairs']} | {r['picked']} |")
    return out


def summary(rows: list[dict]) -> list[str]:
    """Per recording name: the RMS range and the picks."""
    out = []
    for name in dict.fromkeys(r["name"] for r in rows):
        mine = [r for r in rows if r["name"] == name]
        rms = [r["rms_deg"] for r in mine if r["rms_deg"] is not None]
        picks = {p: sum(r["picked"] == p for r in mine) for p in dict.fromkeys(r["picked"] for r in mine)}
        span = f"{min(rms):.2f}-{max(rms):.2f}" if rms else "no pairs"
        out.append(f"  {mine[0]['group']} {name}: RMS {span} deg; picked " + ", ".join(f"{p} {n}/{len(mine)}" for p, n in picks.items()))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", nargs="*", default=list(scenarios.SCENARIOS), choices=list(scenarios.SCENARIOS))
    p.add_argument("--movements", nargs="*", default=list(sim_human.HUMAN_MOVEMENTS), choices=sim_human.HUMAN_MOVEMENTS)
    p.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    p.add_argument("--duration", type=float, default=None, help="seconds of movement per person (default: each movement's own)")
    p.add_argument("--json", help="write the rows here")
    a = p.parse_args(argv)
    rows = []
    for group, name, seed, d in recordings(a):
        rows.append({"group": group, "name": name, "seed": seed, **judge(d, f"{group}:{name}:{seed}")})
        print(f"  {group} {name} seed {seed}: {rows[-1]['picked']}", file=sys.stderr, flush=True)
    print("\n".join(table(rows)))
    print(f"\nupdates compared within {WINDOW_S:g} s; they disagree above {AGREEMENT_DEG:g} deg RMS over at least {MIN_PAIRS} pairs")
    print("\n".join(summary(rows)))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
