"""Regenerate the shipped simulated sessions: ``.venv/bin/python data/make_data.py``.

One session per movement of Section 2.1, 10 trials each, default (Opal-like) sensor profile,
fixed seeds; see ``data/README.md``. Deterministic: rerunning writes the same arrays.
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # run as a script from a checkout

from kneejax import sim  # noqa: E402

#: movement -> seed of the shipped session
SEEDS = {"pure_fe": 1, "pure_ie": 2, "pure_aa": 3, "combined": 4}
N_TRIALS = 10


def main() -> None:
    for movement, seed in SEEDS.items():
        session = sim.simulate_session(movement, n_trials=N_TRIALS, seed=seed)
        path = HERE / f"{movement}.npz"
        sim.save_session(path, session)
        n = len(session["thigh_gyr"])
        size = path.stat().st_size / 1e6
        print(f"{path.name}: seed {seed}, {n} samples ({n / session['fs']:.0f} s), {size:.2f} MB")


if __name__ == "__main__":
    main()
