"""RMS error per axis, per scenario, for each correction variant and qmt's heading correction (docs/corrections.md).

    .venv/bin/python benchmarks/corrections.py [--trials N] [--seeds 1 2] [--no-qmt] [--write-docs]
                                               [--variants paper standing smoother tracked]

Scenarios: :mod:`kneejax.scenarios` (the paper's own conditions and the four failure modes of
docs/corrections.md). kneejax: ``kneejax.evaluation.evaluate_session(session, params=kneejax.Params(correction=NAME))``
(RMS over the trial windows, pooled over the trials). qmt: the knee pipeline of
``benchmarks/qmt_side_by_side.py`` (Olsson's hinge fit on ``hinge_cal``, ``headingCorrection``
with the 1D joint, Laidig et al. 2017) on the same sessions, scored on the same samples.
``exact C`` (a reference, not a variant): Eq. 9 with kneejax's calibration and the simulator's
true correction ``C_WT/WS = q_err,T ⊗ q_err,S*`` (``q_err = q_vendor ⊗ q_true*`` per IMU): the
error of the calibration alone. It is not a floor: a correction fitted to the calibrated hinge axes
can compensate part of the axes' errors (``paper`` beats it on ``paper_fe``). ``--write-docs`` replaces the table
between the markers in ``docs/corrections.md``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from doc_tables import replace_block  # noqa: E402

import kneejax  # noqa: E402
from kneejax import evaluation as reproduce  # noqa: E402
from kneejax import scenarios
from kneejax.corrections import CORRECTIONS

VARIANTS = ("paper", "absolute", "heading", "windowed", "robust")
DOC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "docs", "corrections.md")
BEGIN, END = "<!-- table:begin (benchmarks/corrections.py --write-docs) -->", "<!-- table:end -->"
#: the reference column (true correction, kneejax's calibration); not a method, not in the criteria
EXACT = "exact C"
#: "matches within 10%" is judged with this floor, deg (RMS values of a few hundredths of a degree)
FLOOR_DEG = 0.05


def score_qmt(qmt, d):
    from qmt_side_by_side import qmt_knee

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        qa, _ = qmt_knee(qmt, d, tuple(d["still"]), tuple(d["hinge_cal"]), {"quiet": True})
    mask = np.zeros(len(d["thigh_gyr"]), bool)
    for a, b in d["trials"]:
        mask[a:b] = True
    e = qa[mask] - d["truth_deg"][mask]
    return np.sqrt(np.mean(e**2, axis=0))


def score_exact(d, cal):
    """RMS error (deg, FE / IE / AA) over the trials with the true correction (see the docstring)."""
    from kneejax import rotations as rot
    from kneejax.angles import decompose_xzy, knee_rotation

    err = [rot.quat_mul(d[f"{seg}_quat"], rot.quat_conj(d[f"sim_true_{seg}_quat"])) for seg in ("thigh", "shank")]
    c = np.asarray(rot.quat_mul(err[0], rot.quat_conj(err[1])), np.float32)
    q = knee_rotation(np.asarray(d["thigh_quat"], np.float32), np.asarray(d["shank_quat"], np.float32),
                      cal.q_at_t, cal.q_as_s, c)
    angles = np.degrees(np.stack([np.asarray(x) for x in decompose_xzy(q)], axis=-1))
    mask = np.zeros(len(angles), bool)
    for a, b in d["trials"]:
        mask[a:b] = True
    return np.sqrt(np.mean((angles[mask] - d["truth_deg"][mask]) ** 2, axis=0))


def run(names, seeds, trials, use_qmt, variants=VARIANTS):
    qmt = None
    if use_qmt:
        try:
            import qmt
        except ImportError:
            print("qmt not installed: its column is left out", file=sys.stderr)
    rows = {}  # (scenario, method) -> list of (3,) RMS over seeds
    for name in names:
        for seed in seeds:
            t0 = time.perf_counter()
            d = scenarios.build(name, trials, seed=seed)
            s = kneejax.validate_session(d, source=f"{name}:{seed}")
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cal = kneejax.calibrate(s)
            for v in variants:
                r = reproduce.evaluate_session(s, params=kneejax.Params(correction=v), calibration=cal)
                m = r["corrected"].as_dict()
                rows.setdefault((name, v), []).append([m[a]["rms"] for a in ("FE", "IE", "AA")])
            if qmt is not None:
                rows.setdefault((name, "qmt"), []).append(score_qmt(qmt, d).tolist())
            rows.setdefault((name, EXACT), []).append(score_exact(d, cal).tolist())
            print(f"  {name} seed {seed}: {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    # pooled over seeds: root of the mean square
    return {k: np.sqrt(np.mean(np.square(v), axis=0)) for k, v in rows.items()}


def table(res, names, methods):
    head = "| scenario | failure | " + " | ".join(methods) + " |"
    lines = [head, "|" + "---|" * (len(methods) + 2)]
    for n in names:
        cells = []
        for m in methods:
            v = res.get((n, m))
            cells.append("n/a" if v is None else " / ".join(f"{x:.2f}" for x in v))
        lines.append(f"| `{n}` | {scenarios.SCENARIOS[n][2]} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"Each cell: RMS error FE / IE / AA, degrees, over the trial windows; `{EXACT}`: the true correction with"
                 " kneejax's calibration (the calibration's own error; not a floor). Worst axis per scenario:")
    lines.append("")
    lines.append("| scenario | " + " | ".join(methods) + " |")
    lines.append("|" + "---|" * (len(methods) + 1))
    for n in names:
        lines.append(f"| `{n}` | " + " | ".join("n/a" if (n, m) not in res else f"{max(res[(n, m)]):.2f}" for m in methods) + " |")
    worst = {m: max(max(res[(n, m)]) for n in names if (n, m) in res) for m in methods if any((n, m) in res for n in names)}
    if EXACT in worst:
        worst[EXACT] = None  # a reference, not a method: no worst case
    lines.append("| **worst case** | " + " | ".join(f"**{worst[m]:.2f}**" if worst.get(m) is not None else "n/a" for m in methods) + " |")
    return "\n".join(lines), worst


def criteria(res, names, best="robust"):
    out = []
    ok_all = True
    good = [n for n in names if max(res[(n, "paper")]) <= 1.0]
    bad = [n for n in names if n not in good]
    for n in good:
        p, b = np.asarray(res[(n, "paper")]), np.asarray(res[(n, best)])
        ok = bool(np.all(b <= 1.1 * p + FLOOR_DEG))
        ok_all &= ok
        out.append(f"- `{n}` (paper good, worst axis {p.max():.2f}): {best} within 10% (+{FLOOR_DEG} deg) on every axis: {'yes' if ok else 'NO'}"
                   f" ({' / '.join(f'{x:.2f}' for x in b)} vs {' / '.join(f'{x:.2f}' for x in p)})")
    for n in bad:
        p, b = max(res[(n, "paper")]), max(res[(n, best)])
        ok = b * 3 <= p
        ok_all &= ok
        out.append(f"- `{n}` (paper fails, worst axis {p:.2f}): {best} worst axis {b:.2f}, cut {p / max(b, 1e-9):.1f}x (>= 3x: {'yes' if ok else 'NO'})")
    wp = max(max(res[(n, "paper")]) for n in names)
    wb = max(max(res[(n, best)]) for n in names)
    out.append(f"- worst case over all scenarios: paper {wp:.2f}, {best} {wb:.2f} (cut {wp / max(wb, 1e-9):.1f}x)")
    if all((n, "qmt") in res for n in names):
        wq = max(max(res[(n, "qmt")]) for n in names)
        ok = wb < wq
        ok_all &= ok
        out.append(f"- qmt's worst case {wq:.2f}; {best} smaller: {'yes' if ok else 'NO'}")
    out.append(f"- all criteria met: {'yes' if ok_all else 'NO'}")
    return "\n".join(out)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", nargs="+", default=list(scenarios.SCENARIOS))
    p.add_argument("--trials", type=int, default=None, help="trials per session (default: each scenario's)")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    p.add_argument("--no-qmt", action="store_true")
    p.add_argument("--write-docs", action="store_true")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=CORRECTIONS,
                   help="kneejax's columns (default: the table's; the criteria compare robust with paper where both are in)")
    a = p.parse_args(argv)
    if a.write_docs and tuple(a.variants) != VARIANTS:
        p.error("--write-docs writes the table of the default variants")
    res = run(a.scenarios, a.seeds, a.trials, not a.no_qmt, a.variants)
    methods = list(a.variants) + (["qmt"] if any(k[1] == "qmt" for k in res) else []) + [EXACT]
    text, _ = table(res, a.scenarios, methods)
    crit = criteria(res, a.scenarios) if {"paper", "robust"} <= set(a.variants) else "(paper and robust not both run)"
    cmd = "python benchmarks/corrections.py " + " ".join(argv if argv is not None else sys.argv[1:])
    block = f"{text}\n\nSeeds {a.seeds}, pooled (root mean square over the seeds). Made by `{cmd.strip()}`.\n\nCriteria (docs/corrections.md; best variant: `robust`):\n\n{crit}"
    print(block)
    if a.write_docs:
        replace_block(DOC, BEGIN, END, block)
    return 0


if __name__ == "__main__":
    sys.exit(main())
