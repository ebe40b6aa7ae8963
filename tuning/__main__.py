"""``python -m tuning TRAIN.npz ... --out PARAMS.json [--holdout VAL.npz ...]`` (same as ``kneejax tune``),
and ``python -m tuning population --out-dir DIR`` to simulate the human-like population of docs/tuning.md."""

import argparse
import os
import sys

from . import add_arguments, cli_tune


def population(argv) -> int:
    from kneejax import sim

    p = argparse.ArgumentParser(prog="python -m tuning population", description="simulate human-like labelled sessions (docs/tuning.md)")
    p.add_argument("--out-dir", required=True)
    p.add_argument("--movement", default="gait", choices=sim.MOVEMENTS + sim.EXTRA_MOVEMENTS)
    p.add_argument("--train", type=int, default=10)
    p.add_argument("--holdout", type=int, default=6)
    p.add_argument("--trials", type=int, default=2)
    p.add_argument("--trial-s", type=float, nargs=2, default=(40.0, 60.0), help="trial (walking bout) duration range, s")
    p.add_argument("--seed", type=int, default=5000)
    p.add_argument("--analog", action="store_true", help="the rigid knee analog with Opal-like sensors instead of the human profile")
    a = p.parse_args(argv)
    for split, n, s0 in (("train", a.train, a.seed), ("holdout", a.holdout, a.seed + 1000)):
        os.makedirs(os.path.join(a.out_dir, split), exist_ok=True)
        for k in range(n):
            kw = {} if a.analog else {"profile": sim.SensorProfile.consumer(), "body": sim.BodyProfile()}
            d = sim.simulate_session(a.movement, n_trials=a.trials, seed=s0 + k, trial_s=tuple(a.trial_s), **kw)
            path = os.path.join(a.out_dir, split, f"{a.movement}_{s0 + k}.npz")
            sim.save_session(path, d)
            print(f"wrote {path}", flush=True)
    return 0


if __name__ == "__main__":
    if sys.argv[1:2] == ["population"]:
        sys.exit(population(sys.argv[2:]))
    parser = argparse.ArgumentParser(prog="python -m tuning", description="fit kneejax's thresholds and axis offsets to labelled sessions")
    add_arguments(parser)
    try:
        sys.exit(cli_tune(parser.parse_args()))
    except ValueError as e:
        print(f"tuning: error: {e}", file=sys.stderr)
        sys.exit(2)
