"""The package's layering, read from the import graph (``ast`` over ``kneejax/`` and ``tuning/``).

Dependencies point one way, down the layers of the README's layout table: the command line on top,
then ``tuning``, the evaluation and output helpers, the user API, the estimator and its stages,
and the plain numerics at the bottom. A module may import modules of its own layer or of lower
ones only. Checked here, without importing anything:

* no import cycle (module-level and function-level imports alike);
* nothing but the command line (``kneejax.cli``, ``kneejax.__main__``) imports ``kneejax.cli``;
* every import points down (or sideways within a layer) in :data:`LAYERS`;
* imports inside functions only for the optional dependencies (:data:`OPTIONAL`), whose absence
  must not break ``import kneejax``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("kneejax", "tuning")

#: top to bottom; each entry is a module or a package (with all its modules). A module may import
#: those of its own entry and of the entries below it.
LAYERS: list[tuple[str, ...]] = [
    ("kneejax.cli", "kneejax.__main__", "tuning.__main__"),  # the command lines (python -m kneejax / tuning)
    ("tuning",),
    ("kneejax",),  # the public names
    ("kneejax.report",),
    ("kneejax.distributed",),  # the Dask adapter (ADAPTERS)
    ("kneejax.batch_mode",),
    ("kneejax.lsl",),  # the Lab Streaming Layer adapter (ADAPTERS)
    ("kneejax.outputs",),
    ("kneejax.cohort",),
    ("kneejax.evaluation",),
    ("kneejax.plots", "kneejax.figures", "kneejax.report_figures"),
    ("kneejax.sim", "kneejax.sim_human", "kneejax.scenarios"),
    ("kneejax.crosstalk",),
    ("kneejax.live_calibration",),
    ("kneejax.api",),
    ("kneejax.batching",),
    ("kneejax.stream_pairing",),
    ("kneejax.long", "kneejax.live"),
    ("kneejax.estimator",),
    ("kneejax.criteria",),
    ("kneejax.params",),
    ("kneejax.movement_calibration",),
    ("kneejax.calibration",),
    ("kneejax.uncertainty",),
    ("kneejax.hinge_fit",),
    ("kneejax.frames",),
    ("kneejax.corrections",),
    ("kneejax.case2",),
    ("kneejax.recurrences",),
    ("kneejax.angles",),
    ("kneejax.readers",),
    ("kneejax.orientation",),
    ("kneejax.windows",),
    ("kneejax.session",),
    ("kneejax.metrics", "kneejax.diagnostics", "kneejax.events", "kneejax.strides", "kneejax.hinge_agreement"),
    ("kneejax.formats",),
    ("kneejax.files",),
    ("kneejax.units",),
    ("kneejax.hinge_constraint",),
    ("kneejax.rotations",),
    ("kneejax.soa",),
    ("kneejax.least_squares",),
    ("kneejax.aot", "kneejax.cache", "kneejax.progress"),
    ("kneejax._xla", "kneejax._version", "kneejax._numerics", "kneejax.shapes"),
]

#: third-party packages that kneejax does not require (pyproject's extras): imported inside the
#: functions that need them, so that ``import kneejax`` works without them
OPTIONAL = frozenset({"matplotlib", "h5py", "dask", "distributed", "tqdm", "scipy", "qmt", "vqf", "ezc3d", "pyarrow", "pylsl"})
#: modules that exist for one optional dependency: they import it at module level, and the modules
#: that use them import them inside the functions that need them, like the dependency itself
ADAPTERS = frozenset({"kneejax.distributed", "kneejax.lsl"})


# --------------------------------------------------------------------------- the import graph
def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            out[_module_name(path)] = path
    return out


MODULES = _modules()


class Import:
    """One import statement's target inside the project (``module``), where it is and whether at module level."""

    def __init__(self, source: str, module: str, line: int, toplevel: bool):
        self.source, self.module, self.line, self.toplevel = source, module, line, toplevel

    def __repr__(self) -> str:
        return f"{MODULES[self.source].relative_to(ROOT)}:{self.line}: {self.source} -> {self.module}"


def _resolve(source: str, node: ast.ImportFrom) -> str:
    """The absolute module of ``from X import ...`` in module ``source`` (relative imports resolved)."""
    if not node.level:
        return node.module or ""
    is_pkg = MODULES[source].name == "__init__.py"
    base = source.split(".")
    base = base if is_pkg else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _walk(tree: ast.AST):
    """``(node, toplevel)`` for every import in ``tree``; toplevel: not inside a function or class."""
    stack = [(tree, True)]
    while stack:
        node, top = stack.pop()
        for child in ast.iter_child_nodes(node):
            inner = top and not isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda, ast.ClassDef))
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                yield child, top
            stack.append((child, inner))


def _imports(source: str) -> tuple[list[Import], list[tuple[str, int, bool]]]:
    """The project imports of ``source`` and its third-party ones ``(top-level package, line, toplevel)``."""
    tree = ast.parse(MODULES[source].read_text(), str(MODULES[source]))
    inside, outside = [], []
    for node, top in _walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        else:
            base = _resolve(source, node)
            # ``from pkg import name``: the submodule pkg.name where there is one, else pkg itself
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        for t in targets:
            if t.split(".")[0] in PACKAGES:
                # ``import kneejax.x.y`` depends on the deepest module of that name that exists
                while t not in MODULES and "." in t:
                    t = t.rsplit(".", 1)[0]
                if t != source and not any((i.module, i.line) == (t, node.lineno) for i in inside):
                    inside.append(Import(source, t, node.lineno, top))
            elif (t.split(".")[0], node.lineno, top) not in outside:
                outside.append((t.split(".")[0], node.lineno, top))
    return inside, outside


GRAPH = {m: _imports(m) for m in MODULES}


def _layer(module: str) -> int:
    best, depth = None, -1
    for i, entries in enumerate(LAYERS):
        for e in entries:
            inside = module == e or (module.startswith(e + ".") and e not in PACKAGES)  # the package: its __init__ only
            if (inside or (e == "tuning" and module.startswith("tuning."))) and len(e) > depth:
                best, depth = i, len(e)
    if best is None:
        raise AssertionError(f"{module} is in no layer of tests/test_layers.py: add it to LAYERS (and to the README's table)")
    return best


# --------------------------------------------------------------------------- the checks
def test_every_module_has_a_layer():
    for m in MODULES:
        _layer(m)


def test_no_import_cycle():
    edges = {m: sorted({i.module for i in GRAPH[m][0]}) for m in MODULES}
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []
    cycles: list[list[str]] = []

    def visit(m):
        state[m] = 1
        path.append(m)
        for n in edges[m]:
            if state.get(n) == 1:
                cycles.append(path[path.index(n):] + [n])
            elif n not in state:
                visit(n)
        path.pop()
        state[m] = 2

    for m in sorted(MODULES):
        if m not in state:
            visit(m)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_only_the_cli_imports_the_cli():
    bad = [i for m in MODULES for i in GRAPH[m][0] if _layer(i.module) == 0 and _layer(m) != 0]
    assert not bad, "modules below the command line import it:\n" + "\n".join(map(repr, bad))


def test_imports_point_down():
    bad = [i for m in MODULES for i in GRAPH[m][0] if _layer(i.module) < _layer(m)]
    assert not bad, "upward imports (see LAYERS):\n" + "\n".join(
        f"{i!r} (layer {_layer(i.source)} imports layer {_layer(i.module)})" for i in bad)


def test_function_level_imports_are_optional_dependencies():
    bad = [f"{MODULES[m].relative_to(ROOT)}:{i.line}: {i.module}" for m in MODULES for i in GRAPH[m][0]
           if not i.toplevel and i.module not in ADAPTERS]
    bad += [f"{MODULES[m].relative_to(ROOT)}:{line}: {pkg}" for m in MODULES for pkg, line, top in GRAPH[m][1]
            if not top and pkg not in OPTIONAL]
    assert not bad, "imports inside functions (only the optional dependencies belong there):\n" + "\n".join(bad)


def test_optional_dependencies_are_not_imported_at_module_level():
    bad = [f"{MODULES[m].relative_to(ROOT)}:{line}: {pkg}" for m in MODULES for pkg, line, top in GRAPH[m][1]
           if top and pkg in OPTIONAL and m not in ADAPTERS]
    assert not bad, "optional dependencies imported at module level:\n" + "\n".join(bad)


@pytest.mark.parametrize("source, expect", [
    ("a = 1\ndef f():\n    import kneejax.cli\n", [("kneejax.cli", False)]),
    ("from .units import G\n", [("kneejax.units", True)]),
])
def test_the_graph_reader_sees_imports(source, expect, tmp_path, monkeypatch):
    """The checks above can fail: the reader finds function-level and relative imports."""
    monkeypatch.setitem(MODULES, "kneejax._probe", tmp_path / "probe.py")
    (tmp_path / "probe.py").write_text(source)
    inside, _ = _imports("kneejax._probe")
    assert [(i.module, i.toplevel) for i in inside] == expect
