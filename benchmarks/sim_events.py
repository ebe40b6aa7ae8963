"""The shank's events on the simulated people: kneejax.events against the events kneejax.sim_human knows.

    PYTHONPATH=. .venv/bin/python benchmarks/sim_events.py [--seeds 1 2 3 4 5 6 7 8] [--duration 40]
        [--movements walking stairs drop_landing cutting] [--json OUT]

Issue 27's criteria on the simulated people: initial contacts within 20 ms and toe-offs within
40 ms of the simulator's for at least 95 % of the strides in walking and on stairs (each stride's
event against the nearest found, with the sagittal rate about the true shank hinge), no more
strides than the simulator's; landing contacts within 10 ms in drop landings and cuts. Each seed
is one person, both legs (``side`` right and left), ``--duration`` s of the movement after the
stand. Per movement: the share within the limit pooled over the sessions and in the worst
session, and for landings how many contacts were found against the simulator's.
"""

from __future__ import annotations

import argparse
import json
import warnings

import numpy as np

from kneejax import events, sim_human

#: movement -> (event, limit ms) checked
LIMITS = {"walking": (("initial_contact", 20.0), ("toe_off", 40.0)), "stairs": (("initial_contact", 20.0), ("toe_off", 40.0)),
          "drop_landing": (("landing_contact", 10.0),), "cutting": (("landing_contact", 10.0),)}


def offsets_ms(found: np.ndarray, truth: np.ndarray, fs: float) -> np.ndarray:
    """Per true event, the nearest found one's offset (ms); inf where none was found."""
    if len(found) == 0:
        return np.full(len(truth), np.inf)
    d = np.asarray(found)[None, :] - np.asarray(truth)[:, None]
    return d[np.arange(len(truth)), np.argmin(np.abs(d), axis=1)] / fs * 1e3


def session_events(d: dict) -> dict[str, np.ndarray]:
    """What kneejax.events finds in one simulated session (sample indices), and its strides."""
    fs = float(d["fs"])
    gait = events.gait_events(events.sagittal_rate(d["shank_gyr"], d["true_n_shank"]), fs)
    return {"initial_contact": gait.initial_contact, "toe_off": gait.toe_off, "strides": gait.strides,
            "landing_contact": events.landing_contacts(d["shank_acc"], fs)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=list(range(1, 9)))
    p.add_argument("--duration", type=float, default=40.0, help="seconds of movement per session")
    p.add_argument("--movements", nargs="+", default=list(LIMITS), choices=list(LIMITS))
    p.add_argument("--json", help="write the figures here")
    args = p.parse_args(argv)
    print("| movement | event | within | pooled | worst session | found / simulated |")
    print("|---|---|---:|---:|---:|---:|")
    out = []
    for movement in args.movements:
        shares = {name: [] for name, _ in LIMITS[movement]}
        counts, extra_strides = [0, 0], 0
        for seed in args.seeds:
            for side in ("right", "left"):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    d = sim_human.simulate_human(movement, seed=seed, duration_s=args.duration, side=side)
                found = session_events(d)
                for name, limit in LIMITS[movement]:
                    shares[name].append(np.abs(offsets_ms(found[name], d[f"sim_{name}"], float(d["fs"]))) <= limit)
                key = LIMITS[movement][0][0]
                counts[0] += len(found[key])
                counts[1] += len(d[f"sim_{key}"])
                if key == "initial_contact":
                    extra_strides += max(0, len(found["strides"]) - len(d["sim_initial_contact"]))
        for name, limit in LIMITS[movement]:
            pooled = float(np.mean(np.concatenate(shares[name])))
            worst = min(float(np.mean(s)) for s in shares[name])
            note = f"{counts[0]} / {counts[1]}" + (f" ({extra_strides} strides more than ICs)" if extra_strides else "")
            print(f"| {movement} | {name} | {limit:g} ms | {100 * pooled:.1f} % | {100 * worst:.1f} % | {note} |")
            out.append({"movement": movement, "event": name, "limit_ms": limit, "pooled": pooled, "worst": worst,
                        "found": counts[0], "simulated": counts[1], "extra_strides": extra_strides})
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
