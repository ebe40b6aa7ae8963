"""The benchmark scripts still run, and the benchmark commands in the docs still parse.

Nothing imports ``benchmarks/*.py``, so a renamed function or a changed signature in kneejax
breaks them without failing any other test. Here each script runs as a user runs it
(``python benchmarks/NAME.py ARGS`` from the repository root, in a subprocess) with the options
that make it smallest (:data:`SMOKE`), and must exit 0 and print its figures (a row of its table);
the figures' values are the benchmarks' business, not this file's.

Those runs take 15 s to 3 min each (16 min in all, one at a time, on 2 cores shared with other
jobs), so they carry the marker ``bench_smoke``, which the default run leaves out (``addopts`` in
pyproject.toml); ``.ci/run`` runs them as a second step::

    .venv/bin/python -m pytest -q -n auto -m bench_smoke

The two cheap checks run by default: every script in ``benchmarks/`` has an entry in
:data:`SMOKE` (or is a helper module, :data:`HELPERS`), and every benchmark command written in
README.md and docs/*.md parses its arguments (one process for all of them).
"""

from __future__ import annotations

import dataclasses
import glob
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import SHARED_DATA

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = ROOT / "benchmarks"
#: seconds one smallest run may take: about five times the slowest measured (4 min on 2 cores
#: shared with other jobs), so that only a hang fails, not a busy machine
TIMEOUT_S = 1200


@dataclasses.dataclass(frozen=True)
class Smoke:
    """How to run one benchmark script at its smallest, and what it must print."""

    args: tuple[str, ...]  # the options that make the run smallest
    figures: tuple[str, ...]  # regular expressions the output must match (rows of its tables)
    modules: tuple[str, ...] = ()  # optional packages it cannot run without: skipped where missing
    data: tuple[str, ...] = ()  # paths under ../shared/data it cannot run without: skipped where missing
    json: bool = False  # it takes --json PATH: the file must be written and parse
    forbid: str | None = None  # a failure the script reports and goes on past; must not appear


_QMT_RECORDING = "qmt/full_body_example_data.mat"

#: script -> its smallest run; optional packages a script uses only for an extra column (qmt, vqf)
#: are left to it: it prints a note without them, and its extra rows where they are installed
SMOKE: dict[str, Smoke] = {
    "angles_writer.py": Smoke(("--rows", "3000", "--repeats", "1"), (r"\| CSV, format_csv \| \d+\.\d{3} \| [\d,]+ \|", r"same bytes: yes"),
                              json=True),
    "bench_pipeline.py": Smoke(("--quick",), (r"\| hard path, 50 trials \| float32 \| [\d,]+ \| \d+\.\d\d \|",
                                              r"recompiled on same shapes: False"),
                               json=True, forbid=r"DISAGREES"),
    "calibration.py": Smoke(("--movements", "pure_fe", "--seeds", "1", "--repeats", "1"),
                            (r"pure_fe/consumer/human/0 +\d+\.\d{3} +\d+\.\d{3}", r"new: mean axis error \d+\.\d+ deg"), json=True),
    "cohort.py": Smoke(("--small",), (r"\| one file, CLI, cold cache \| [\d,]+ \| \d+\.\d+ \|",
                                      r"\| 4 recordings, batch, warm cache \| [\d,]+ \| \d+\.\d+ \|"), json=True),
    "compile_options.py": Smoke(("--minutes", "1", "--repeats", "1", "--programs", "calibrate_window", "--options", "default", "classic"),
                                (r"\| calibrate_window \| classic \| \d+\.\d\d \| \d+\.\d\d \| \d+\.\d \| \d\.\de[+-]\d\d \|",), json=True),
    "corrections.py": Smoke(("--scenarios", "paper_fe", "--seeds", "1", "--trials", "1"),
                            (r"\| `paper_fe` \| paper \| \d+\.\d\d / \d+\.\d\d / \d+\.\d\d \|", r"all criteria met: (yes|NO)")),
    "hinge_agreement.py": Smoke(("--scenarios", "paper_fe", "--movements", "walking", "--seeds", "1", "--duration", "10"),
                                (r"\| analog `paper_fe` \| 1 \| \d+\.\d\d \| \d+ \| paper \|", r"\| person `walking` \| 1 \| "),
                                json=True),
    "human.py": Smoke(("--movements", "walking", "--protocols", "cal", "nocal", "--seeds", "1", "--duration", "10", "--straps", "0"),
                      (r"\| walking \| cal \| off \| paper \| \d+\.\d / \d+\.\d \|", r"\| walking \| nocal \| off \| tracked \| \d+\.\d / ",
                       r"\| walking \| nocal \| off \| tracked \| 1 \| \d+\.\d\d, \d+\.\d\d, \d+\.\d\d / "),
                      json=True, forbid=r"failed: "),
    "lab_convention.py": Smoke(("--seeds", "1", "2", "--duration", "14", "--steps", "2", "--patience", "2", "--lab-turn", "medial-posterior",
                                "--folds", "pairs"),
                               (r"\| medial-posterior \| 1 \(cutting, right\) \| \d+\.\d\d / \d+\.\d\d / \d+\.\d\d \|",
                                r"\| medial-posterior \| \*\*mean of 2\*\* \| "), json=True),
    "live.py": Smoke(("--sessions", "data/pure_fe.npz", "--variants", "paper", "--rates", "100", "--sizes", "1", "--calls", "20"),
                     (r"\| 100 Hz \| 1 \| given \| \d+\.\d{3} \| \d+\.\d{3} \|", r"\| `paper` \| \d+\.\d\d / \d+\.\d\d / \d+\.\d\d \|"),
                     json=True),
    "long_recording.py": Smoke(("--hours", "0.02", "--piece", "4096"), (r"\| 0\.02 h \| [\d,]+ \| paper \| \d+ \| \d+ \(",), json=True),
    "mocap_truth.py": Smoke(("--simulated", "walking", "--seeds", "1", "--duration", "10"),
                            (r"\| sim:walking:1 \| left \| \d+\.\d\d / \d+\.\d\d / \d+\.\d\d \| ",), modules=("ezc3d",), json=True),
    "movement_axes.py": Smoke(("--movements", "walking", "--seeds", "1"), (r"\| walking \| sagittal \| \d+\.\d / \d+\.\d \| \d+\.\d\d / ",)),
    "noisy_ablation.py": Smoke(("--seeds", "1", "--factors", "consumer (noisy)"),
                               (r"\| consumer \(noisy\) \| true both \| \d+\.\d\d / \d+\.\d\d / \d+\.\d\d \|",)),
    # without ../shared/data/broad it still runs its simulated sessions, so the data is not required
    "orientation_broad.py": Smoke(("--trials", "1", "--repeat", "1"), (r"\| synthetic \(seed 0, 100 Hz, 240 s\) \| \d+\.\d{3} / ",),
                                  modules=("scipy",), json=True),
    "qmt_side_by_side.py": Smoke(("--seeds", "1", "--sim-trials", "1", "--movements", "pure_fe"),
                                 (r"left knee: FE RMS difference \d+\.\d deg", r"pure_fe +seed 1: kneejax FE/IE/AA +\d+\.\d\d"),
                                 modules=("qmt",), data=(_QMT_RECORDING,), json=True),
    "qmt_walking.py": Smoke(("--corrections", "paper"), (r"\| left \| paper \| \d+% \| \d+\.\d \|", r"\| right \| paper \| \d+% \|"),
                            data=(_QMT_RECORDING,), json=True),
    "real_walking.py": Smoke(("--pairs", "1", "--variants", "default", "--no-floor"), (r"\| \w+, shank \w+ \| default \| [+-]\d+\.\d \|",),
                             modules=("scipy",), data=("gaittoolbox",), json=True),
    "sim_events.py": Smoke(("--seeds", "1", "--duration", "16", "--movements", "walking", "cutting"),
                           (r"\| walking \| initial_contact \| 20 ms \| \d+\.\d % \|", r"\| cutting \| landing_contact \|"), json=True),
    "strides.py": Smoke(("--pairs", "1", "--no-qmt-recording"), (r"\| gaittoolbox left, shank 00B40BA5 \| \d+ \(\d+\) \| \d\.\d\d \+- ",),
                        modules=("scipy",), data=("gaittoolbox",), json=True),
    "windows_detection.py": Smoke(("--seeds", "1"), (r"data/pure_fe\.npz +hinge_cal ", r"human walking s1 +hinge_cal "), forbid=r" error: "),
}

#: modules in benchmarks/ that are not scripts (no ``__main__``), with what they are for
HELPERS: dict[str, str] = {
    "doc_tables.py": "writes a generated table into a Markdown file for the scripts' --write-docs",
    "numpy_baseline.py": "the NumPy implementation bench_pipeline.py times beside kneejax",
}

_MAIN = re.compile(r"^if __name__ == ['\"]__main__['\"]:", re.M)


def test_every_benchmark_has_a_smoke_run():
    """Each ``benchmarks/*.py`` is a script in :data:`SMOKE` or a helper module in :data:`HELPERS`, not both, and no entry is stale."""
    files = {p.name for p in BENCHMARKS.glob("*.py")}
    missing = sorted(files - SMOKE.keys() - HELPERS.keys())
    assert not missing, f"benchmarks without a smoke run: {missing}; add them to SMOKE (or to HELPERS with a reason)"
    stale = sorted((SMOKE.keys() | HELPERS.keys()) - files)
    assert not stale, f"entries for files that are gone: {stale}"
    assert not SMOKE.keys() & HELPERS.keys()
    for name in files:
        is_script = bool(_MAIN.search((BENCHMARKS / name).read_text()))
        assert is_script == (name in SMOKE), f"benchmarks/{name}: {'a script' if is_script else 'not a script'}, listed as the other"


def _skip_without(smoke: Smoke, script: str) -> None:
    for module in smoke.modules:
        pytest.importorskip(module, reason=f"benchmarks/{script} needs {module} (pip install -e '.[bench]')")
    for path in smoke.data:
        if not os.path.exists(os.path.join(SHARED_DATA, path)):
            pytest.skip(f"benchmarks/{script} needs {path} in ../shared/data (../shared/data/README.md)")


def _env(tmp_path: Path) -> dict[str, str]:
    """The test process's environment (its XLA settings included), with a cache of compiled
    programs of its own (a run neither reads nor fills the user's) and no display."""
    env = dict(os.environ, KNEEJAX_CACHE_DIR=str(tmp_path / "cache"), MPLBACKEND="Agg")
    env.pop("KNEEJAX_NO_CACHE", None)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    return env


@pytest.mark.bench_smoke
@pytest.mark.parametrize("script", sorted(SMOKE))
def test_benchmark_smallest_run(script, tmp_path):
    """``python benchmarks/SCRIPT ARGS`` exits 0 and prints its figures (and writes its JSON)."""
    smoke = SMOKE[script]
    _skip_without(smoke, script)
    args = list(smoke.args)
    figures_json = tmp_path / "figures.json"
    if smoke.json:
        args += ["--json", str(figures_json)]
    run = subprocess.run([sys.executable, f"benchmarks/{script}", *args], cwd=ROOT, env=_env(tmp_path),
                         capture_output=True, text=True, timeout=TIMEOUT_S)
    output = run.stdout + run.stderr
    command = shlex.join(["python", f"benchmarks/{script}", *args])
    assert run.returncode == 0, f"{command}: exit status {run.returncode}\n{output[-5000:]}"
    for pattern in smoke.figures:
        assert re.search(pattern, output), f"{command}: no line matches {pattern!r}\n{output[-5000:]}"
    if smoke.forbid:
        found = re.search(f".*{smoke.forbid}.*", output)
        assert found is None, f"{command} reported a failure: {found.group(0) if found else ''}"
    if smoke.json:
        assert json.loads(figures_json.read_text()), f"{command}: empty JSON"


# --------------------------------------------------------------------------- the documented commands
def documented_commands(text: str) -> list[tuple[str, list[str]]]:
    """``(script, argv)`` of every ``benchmarks/NAME.py ...`` in a Markdown text's code: the lines
    of fenced blocks (a line ending in ``\\`` goes on) and the inline code spans (a span may wrap
    lines). ``[...]`` (optional options) and ``...`` (and so on) are dropped; `` #`` starts a comment."""
    blocks = re.findall(r"```[^\n]*\n(.*?)```", text, flags=re.S)
    spans = [line for block in blocks for line in re.sub(r" *\\\n", " ", block).splitlines()]
    spans += [s.replace("\n", " ") for s in re.findall(r"`([^`]+)`", re.sub(r"```.*?```", "", text, flags=re.S))]
    out = []
    for span in spans:
        m = re.search(r"benchmarks/(\w+\.py)\b(.*)", span.split(" #")[0])
        if m:
            rest = re.sub(r"\[[^\]]*\]", " ", m.group(2))
            out.append((m.group(1), [t for t in shlex.split(rest) if t != "..."]))
    return out


def test_documented_commands_are_read():
    """The extraction finds wrapped spans, drops optional groups, ellipses and comments."""
    text = ("Run `python benchmarks/a.py --x 1\n--y` then\n```bash\n.venv/bin/python benchmarks/b.py [--json P] --z \\\n"
            "    --v ... # c --w\n```\nand `benchmarks/c.py`.")
    assert documented_commands(text) == [("b.py", ["--z", "--v"]), ("a.py", ["--x", "1", "--y"]), ("c.py", [])]


# parses each command's arguments with the script's own parser and stops there (nothing runs)
_PARSE_ONLY = r"""
import argparse, json, runpy, sys, traceback

class Parsed(Exception):
    pass

class BadArgs(Exception):
    pass

_parse = argparse.ArgumentParser.parse_args

def parse_args(self, args=None, namespace=None):
    _parse(self, args, namespace)
    raise Parsed

def error(self, message):
    raise BadArgs(message)

argparse.ArgumentParser.parse_args = parse_args
argparse.ArgumentParser.error = error
results = []
for script, argv in json.loads(sys.argv[1]):
    sys.argv = [script, *argv]
    try:
        runpy.run_path(script, run_name="__main__")
        results.append("ran without parsing arguments")
    except Parsed:
        results.append(None)
    except BadArgs as e:
        results.append(f"bad arguments: {e}")
    except ModuleNotFoundError as e:
        results.append(f"missing module: {e.name}")
    except BaseException as e:
        results.append("".join(traceback.format_exception_only(e)).strip())
print(json.dumps(results))
"""


def test_documented_benchmark_commands_parse(tmp_path):
    """Every benchmark command in README.md and docs/*.md parses its arguments as written."""
    where: dict[tuple[str, tuple[str, ...]], list[str]] = {}
    for doc in ["README.md", *sorted(glob.glob("docs/*.md", root_dir=ROOT))]:
        for script, argv in documented_commands((ROOT / doc).read_text()):
            where.setdefault((script, tuple(argv)), []).append(doc)
    assert any(s == "long_recording.py" for s, _ in where), "README.md's long_recording.py command was not found"
    commands = sorted(where)
    run = subprocess.run([sys.executable, "-c", _PARSE_ONLY, json.dumps([(f"benchmarks/{s}", list(a)) for s, a in commands])],
                         cwd=ROOT, env=_env(tmp_path), capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-5000:]
    results = json.loads(run.stdout.strip().splitlines()[-1])
    optional = {m for smoke in SMOKE.values() for m in smoke.modules}
    failed = [f"{', '.join(sorted(set(where[c])))}: python benchmarks/{shlex.join([c[0], *c[1]])}: {r}"
              for c, r in zip(commands, results) if r is not None and r.removeprefix("missing module: ") not in optional]
    assert not failed, "\n".join(failed)


def test_human_s_failed_method_pools_with_the_scored_ones():
    """benchmarks/human.py: a method that raises is a row of NaN with the same figures as a scored
    one, so pooling the subjects (and every table) takes it beside them."""
    import importlib.util

    import numpy as np

    spec = importlib.util.spec_from_file_location("human_bench", BENCHMARKS / "human.py")
    human = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(human)
    n = 200
    t = np.stack([np.linspace(0, 60, n), np.sin(np.linspace(0, 9, n)), np.cos(np.linspace(0, 7, n))], 1)
    axes = {f"true_{k}": np.array([1.0, 0.0, 0.0]) for k in ("n_thigh", "n_shank")}
    axes.update({f"true_{k}": np.array([0.0, 0.0, 1.0]) for k in ("z_thigh", "z_shank")})
    d = {"thigh_gyr": np.zeros((n, 3)), "trials": np.array([[10, 190]]), "truth_deg": t, **axes}
    est = human.Estimate(t + 1.0, *(axes[f"true_{k}"] for k in ("n_thigh", "n_shank", "z_thigh", "z_shank")))
    scored, failed = human.score(est, d), human.failed_score(ValueError("no axes"))
    assert set(failed) == set(scored)
    assert all(np.shape(failed[k]) == np.shape(scored[k]) for k in scored if k != "note")
    pooled = human.pooled([scored, failed])
    assert np.isnan(pooled["rms"]).all() and pooled["rms_subjects"].shape == (2, 3)
    assert np.allclose(pooled["rms_subjects"][0], 1.0)
    assert "no axes" in " ".join(pooled["notes"])


def test_lab_convention_s_table_says_what_the_guard_writes():
    """benchmarks/lab_convention.py: a fold cross-validated inside its training set gets its gain
    and what ``--cross-validate guard`` writes; the mean row the guarded change over the folds (the
    fit's held-out figures where the training people gained, the defaults' where they did not)."""
    import importlib.util
    import sys

    sys.path.insert(0, str(BENCHMARKS))
    spec = importlib.util.spec_from_file_location("lab_convention_bench", BENCHMARKS / "lab_convention.py")
    lab = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(lab)
    fold = lambda tuned, gain: {"defaults": [1.0, 4.0, 4.0], "tuned": tuned, "change_pct": 100 * (sum(tuned) / 9.0 - 1.0),  # noqa: E731
                                "r_defaults": [0.9, 0.5, 0.5], "r_tuned": [0.9, 0.6, 0.6],
                                "hinge_offsets_deg": {"thigh": [0.0, 1.0], "shank": [0.0, -1.0]},
                                "cv": {"gain": gain, "n_better": int(gain < 0) * 2, "of": 3, "learns": gain < 0},
                                "guarded": tuned if gain < 0 else [1.0, 4.0, 4.0]}
    text = lab.table({"medial-posterior": {1: fold([1.0, 2.0, 3.0], -0.2), 2: fold([1.0, 6.0, 8.0], 0.1)}})
    rows = text.splitlines()
    assert "| -20% (2 of 3): fit | -33% |" in rows[2] and "| +10% (0 of 3): defaults | +0% |" in rows[3]
    # the mean: defaults 3.0, tuned (2.0 + 5.0) / 2 = 3.5 (+17%), guarded (2.0 + 3.0) / 2 = 2.5 (-17%)
    assert "| +17% |" in rows[4] and rows[4].endswith("| fit on 1 of 2 | -17% |")
    plain = {k: v for k, v in fold([1.0, 2.0, 3.0], -0.2).items() if k not in ("cv", "guarded")}
    assert lab.table({"medial-posterior": {1: fold([1.0, 2.0, 3.0], -0.2)}, "real walking": {"left": plain}}).splitlines()[4].endswith("| | |")
    assert "guard" not in lab.table({"real walking": {"left": plain}})  # no fold cross-validated: no such columns
