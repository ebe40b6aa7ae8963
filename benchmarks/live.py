"""The causal estimator (kneejax.live): latency per chunk, and the causal vs offline angles per variant.

    .venv/bin/python benchmarks/live.py [--sessions data/pure_fe.npz ...] [--variants paper tracked ...]
                                        [--rates 100 1000] [--sizes 1 10] [--calls 2000] [--json PATH]
                                        [--people walking drop_landing --seeds 1 2 --duration 30] [--write-docs]
                                        [--lsl SECONDS]

Latency: :meth:`kneejax.live.LiveEstimator.step` (one program for every calibration) and
:func:`kneejax.live.bound_step` (the calibration compiled in: what a stream runs) on chunks of
``--sizes`` samples of a shipped session declared at each of ``--rates`` (Hz), once with the
session's quaternions and once with the VQF port inside the step (9D); wall time per call from the call to the angles on the host
(``np.asarray``), after a warm-up, ``--calls`` calls; p50 / p99 in ms, and the CPU time per call.
Real time: a chunk of ``n`` samples at ``fs`` must take under ``n / fs``.

Causal vs offline: per session and variant, :meth:`~kneejax.live.LiveEstimator.scan` over the
session in chunks of 128 samples against ``kneejax.estimate`` (the offline estimate, same
calibration and parameters): RMS of the difference per angle (FE / IE / AA, deg) over the trial
windows. The criterion (docs/corrections.md): causal ``paper`` within 0.3 deg on every axis of
every session. ``--people``: the same on simulated people (:func:`kneejax.sim_human.simulate_human`,
with a calibration movement), over the samples after it. ``--write-docs`` replaces the shipped
sessions' table between the markers in docs/corrections.md. ``--lsl``: the delay from a sample's
push into an LSL stream to its angle read back from the angles' stream, through ``kneejax.lsl``
on localhost (p50 / p99 / max ms).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from doc_tables import replace_block  # noqa: E402

import kneejax  # noqa: E402
from kneejax import live as L  # noqa: E402
from kneejax import sim_human  # noqa: E402
from kneejax.aot import compilations  # noqa: E402
from kneejax.corrections import CORRECTIONS  # noqa: E402
from kneejax.orientation import OrientationParams  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
SESSIONS = sorted(os.path.relpath(p, ROOT) for p in glob.glob(os.path.join(ROOT, "data", "*.npz")))
DOC = os.path.join(ROOT, "docs", "corrections.md")
BEGIN, END = "<!-- table:begin (benchmarks/live.py --write-docs) -->", "<!-- table:end -->"
#: chunk size of the causal vs offline comparison (any gives the same angles)
COMPARE_CHUNK = 128
#: chunks per scan call (the sessions' lengths differ; the last block is padded)
COMPARE_BLOCK = 32
#: the criterion of docs/corrections.md, deg RMS per axis
PAPER_LIMIT = 0.3


def latency(session, calibration, fs: float, size: int, own: bool, calls: int, bound: bool = False) -> dict:
    """p50 / p99 wall ms and mean CPU ms per step call; compilations after the warm-up (must be 0).
    ``bound``: :func:`kneejax.live.bound_step` (what a stream runs), else :meth:`LiveEstimator.step`."""
    live = L.LiveEstimator(calibration, kneejax.Params(), fs=fs, orientation=OrientationParams() if own else None,
                           magnetometer=own)
    step = L.bound_step(live) if bound else live.step
    chunks = L.Chunk.of_session(session, size, quaternions=not own, magnetometer=own)
    state = live.init()
    n = chunks.thigh_gyr.shape[0]
    picks = [chunks.at(i % n) for i in range(min(n, 64))]  # device arrays made before the clock runs
    for chunk in picks[:3]:
        state, angles, _ = step(state, chunk)
        np.asarray(angles)
    wall = np.empty(calls)
    with compilations() as seen:
        cpu0 = time.process_time()
        for i in range(calls):
            t0 = time.perf_counter()
            state, angles, _ = step(state, picks[i % len(picks)])
            np.asarray(angles)
            wall[i] = time.perf_counter() - t0
        cpu = (time.process_time() - cpu0) / calls
    p50, p99 = np.percentile(wall, [50, 99]) * 1e3
    return {"fs": fs, "size": size, "orientation": "vqf 9D" if own else "given", "call": "bound_step" if bound else "step",
            "p50_ms": float(p50), "p99_ms": float(p99),
            "cpu_ms": cpu * 1e3, "budget_ms": 1e3 * size / fs, "compilations": len(seen)}


def compare(session, calibration, variant: str, mask=None) -> np.ndarray:
    """RMS (deg) of causal - offline per angle over ``mask`` (default: the trial windows)."""
    params = kneejax.Params(correction=variant)
    offline = np.asarray(kneejax.estimate(session, calibration, params).angles)
    live = L.LiveEstimator(calibration, params, fs=session.fs)
    blocks = -(-session.n // (COMPARE_CHUNK * COMPARE_BLOCK))
    chunks = L.Chunk.of_session(session, COMPARE_CHUNK, pad_to=blocks * COMPARE_BLOCK)
    state, angles = live.init(), []
    for i in range(blocks):  # blocks of one shape: one compiled scan for every session
        block = L.Chunk(*(None if x is None else x[i * COMPARE_BLOCK:(i + 1) * COMPARE_BLOCK] for x in chunks))
        state, a, _ = live.scan(state, block)
        angles.append(np.asarray(a).reshape(-1, 3))
    angles = np.concatenate(angles)[: session.n]
    if mask is None:
        mask = np.zeros(len(angles), bool)
        for a, b in session.trials:
            mask[a:b] = True
    d = angles[mask] - offline[mask]
    return np.sqrt(np.mean(d * d, axis=0))


def lsl_delay(session, calibration, seconds: float, chunk: int) -> dict | None:
    """End-to-end delay through LSL on localhost: a replay at real time (``seconds`` of
    ``session``) into ``kneejax.lsl.run`` (chunks of up to ``chunk``), its angles read back by an
    inlet; per sample, the wall time (LSL clock) at which its angle arrived minus its time stamp
    (the replay stamps a sample with the time it pushes it). ``None`` without pylsl."""
    try:
        import pylsl

        from kneejax import lsl
        from kneejax.stream_pairing import calibrated
    except ImportError as e:
        print(f"LSL delay skipped: {e}")
        return None
    import dataclasses
    import threading

    n = int(seconds * session.fs)
    cut = {k: getattr(session, k)[:n] for k in ("thigh_gyr", "shank_gyr", "thigh_acc", "shank_acc", "thigh_quat",
                                               "shank_quat", "thigh_mag", "shank_mag") if getattr(session, k) is not None}
    part = dataclasses.replace(session, **cut, trials=None, truth_deg=None)
    tag = f"bench-{os.getpid()}-{chunk}"
    names = (f"{tag}-thigh", f"{tag}-shank", f"{tag}-angles")
    arrived, stamps = [], []

    def consume():
        inlet = pylsl.StreamInlet(lsl.resolve(names[2], 60.0))
        inlet.open_stream(30.0)
        heard = None
        while heard is None or time.monotonic() - heard < 1.0:
            _, t = inlet.pull_chunk(timeout=0.0)
            if t:
                now = pylsl.local_clock()
                arrived.extend([now] * len(t))
                stamps.extend(t)
                heard = time.monotonic()
            else:
                time.sleep(0.0002)

    threads = [threading.Thread(target=lsl.replay, args=(part, names[0], names[1]), kwargs={"wait_s": 60.0}, daemon=True),
               threading.Thread(target=consume, daemon=True)]
    for t in threads:
        t.start()
    sink = lsl.OutletSink(names[2], wait_s=60.0)
    report = lsl.run(calibrated(calibration, kneejax.Params()), names[0], names[1],
                     [sink], chunk=chunk, idle_stop_s=1.0, resolve_s=30.0)
    sink.close()
    for t in threads:
        t.join(30)
    delay = (np.asarray(arrived) - np.asarray(stamps)) * 1e3
    start = (np.asarray(stamps) - stamps[0]) < 1.0  # the first second: the streams' start-up, apart
    p50, p99 = np.percentile(delay[~start], [50, 99])
    return {"chunk": chunk, "samples": report.samples, "received": len(stamps), "p50_ms": float(p50), "p99_ms": float(p99),
            "max_ms": float(delay[~start].max()), "start_max_ms": float(delay[start].max())}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sessions", nargs="+", default=SESSIONS)
    p.add_argument("--variants", nargs="+", default=list(CORRECTIONS), choices=CORRECTIONS)
    p.add_argument("--rates", type=float, nargs="+", default=[100.0, 1000.0])
    p.add_argument("--sizes", type=int, nargs="+", default=[1, 10])
    p.add_argument("--calls", type=int, default=2000, help="timed step calls per configuration")
    p.add_argument("--no-latency", action="store_true")
    p.add_argument("--no-compare", action="store_true")
    p.add_argument("--people", nargs="*", default=[], choices=list(sim_human.HUMAN_MOVEMENTS),
                   help="also simulated people (kneejax.sim_human) doing these movements, with a calibration movement")
    p.add_argument("--seeds", type=int, nargs="+", default=[1], help="the simulated people (with --people)")
    p.add_argument("--duration", type=float, default=30.0, help="s of movement per simulated person")
    p.add_argument("--lsl", type=float, default=0.0, metavar="SECONDS",
                   help="also the end-to-end delay through LSL on localhost: this many s of the first session replayed "
                   "at real time, for each of --sizes (needs kneejax[live])")
    p.add_argument("--json", help="write the figures here")
    p.add_argument("--write-docs", action="store_true")
    a = p.parse_args(argv)
    if a.write_docs and (a.no_compare or sorted(a.sessions) != SESSIONS or tuple(a.variants) != CORRECTIONS):
        p.error("--write-docs writes the comparison of every variant on every shipped session")
    sessions = {path: kneejax.load_session(os.path.join(ROOT, path) if not os.path.isabs(path) else path) for path in a.sessions}
    calibrations = {path: kneejax.calibrate(s) for path, s in sessions.items()}
    figures = {"latency": [], "compare": {}}

    if not a.no_latency:
        path = a.sessions[0]
        print(f"latency per chunk ({path}'s samples; wall ms from the call to the angles on the host; "
              f"{a.calls} calls; machine shared, load {os.getloadavg()[0]:.1f})")
        print("| input | chunk | orientation | p50 ms | p99 ms | CPU ms | real-time budget ms | compilations | call |")
        print("|---|---|---|---|---|---|---|---|---|")
        for fs in a.rates:
            for size in a.sizes:
                for own in (False, True):
                    for bound in (False, True):
                        r = latency(sessions[path], calibrations[path], fs, size, own, a.calls, bound)
                        figures["latency"].append(r)
                        print(f"| {fs:g} Hz | {size} | {r['orientation']} | {r['p50_ms']:.3f} | {r['p99_ms']:.3f} | "
                              f"{r['cpu_ms']:.3f} | {r['budget_ms']:g} | {r['compilations']} | {r['call']} |", flush=True)

    if not a.no_compare:
        names = [os.path.splitext(os.path.basename(path))[0] for path in a.sessions]
        rows = ["| variant | " + " | ".join(f"`{n}`" for n in names) + " | worst axis |", "|---" * (len(names) + 2) + "|"]
        for variant in a.variants:
            cells = []
            worst = 0.0
            for path, name in zip(a.sessions, names):
                rms = compare(sessions[path], calibrations[path], variant)
                figures["compare"].setdefault(variant, {})[name] = rms.tolist()
                worst = max(worst, float(rms.max()))
                cells.append(" / ".join(f"{x:.2f}" for x in rms))
            rows.append(f"| `{variant}` | " + " | ".join(cells) + f" | {worst:.2f} |")
            print(rows[-1], file=sys.stderr, flush=True)  # progress; the table follows on stdout
        paper = figures["compare"].get("paper")
        verdict = ("" if paper is None else
                   f"\n\nCausal `paper` within {PAPER_LIMIT} deg RMS of offline on every axis of every session: "
                   f"{'yes' if max(max(v) for v in paper.values()) <= PAPER_LIMIT else 'NO'}.")
        cmd = "python benchmarks/live.py " + " ".join(argv if argv is not None else sys.argv[1:])
        block = ("\n".join(rows) + "\n\nEach cell: RMS of causal - offline FE / IE / AA, degrees, over the trial windows "
                 f"(chunks of {COMPARE_CHUNK} samples; any chunk size gives the same angles). Made by `{cmd.strip()}`." + verdict)
        print(block)
        if a.write_docs:
            replace_block(DOC, BEGIN, END, block)
    if a.people:
        people = []
        for movement in a.people:
            for seed in a.seeds:
                d = sim_human.simulate_human(movement, seed, calibration_movement=True, duration_s=a.duration)
                s = kneejax.validate_session(d, source=f"sim_human:{movement}:{seed}")
                moving = np.zeros(s.n, bool)
                moving[int(s.hinge_cal[1]):] = True  # after the stand and the calibration movement
                people.append((f"{movement} s{seed}", s, kneejax.calibrate(s), moving))
        rows = ["| variant | " + " | ".join(f"{name}" for name, *_ in people) + " |", "|---" * (len(people) + 1) + "|"]
        for variant in a.variants:
            cells = []
            for name, s, cal, moving in people:
                rms = compare(s, cal, variant, moving)
                figures["compare"].setdefault(variant, {})[name] = rms.tolist()
                cells.append(" / ".join(f"{x:.2f}" for x in rms))
            rows.append(f"| `{variant}` | " + " | ".join(cells) + " |")
        print("\n".join(rows) + f"\n\nSimulated people (consumer sensors, {a.duration:g} s, with a calibration movement): "
              "RMS of causal - offline FE / IE / AA, deg, after the calibration movement.")
    if a.lsl > 0:
        path = a.sessions[0]
        rows = [r for size in a.sizes if (r := lsl_delay(sessions[path], calibrations[path], a.lsl, size)) is not None]
        figures["lsl"] = rows
        if rows:
            print(f"\nEnd-to-end delay through LSL on localhost ({path}, {a.lsl:g} s replayed at real time; from a sample's "
                  f"push to its angle read back, after the first second; machine shared, load {os.getloadavg()[0]:.1f})")
            print("| chunk | samples out / read back | p50 ms | p99 ms | max ms | first second's max ms |\n|---|---|---|---|---|---|")
            for r in rows:
                print(f"| {r['chunk']} | {r['samples']} / {r['received']} | {r['p50_ms']:.2f} | {r['p99_ms']:.2f} | "
                      f"{r['max_ms']:.2f} | {r['start_max_ms']:.0f} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(figures, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
