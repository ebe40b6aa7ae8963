"""Compiled programs kept across processes: a jitted function's executable, cached on disk.

JAX's persistent compilation cache (:mod:`kneejax.cache`) saves the *compile* step of a new
process, but every process still *traces* and *lowers* each jitted function before it can look the
executable up, and for kneejax's calibration and estimator that costs more than the lookup and the
computation together (docs/performance.md). :func:`persistent` wraps a jitted function so that,
unless the cache is off (:func:`kneejax.cache.programs_dir`), the first call with new argument shapes compiles it as usual
and writes the executable (``jax.experimental.serialize_executable``) with the pytree structures
of its inputs and outputs into the cache folder (sub-folder ``exported``); every later call, in
any process, loads and runs it without tracing, lowering or compiling.

The entry's name is a hash of everything the program depends on: the function's name, the source
of the kneejax package (any edit makes new entries), the JAX and jaxlib versions, the backend, the
``jax_enable_x64`` flag, the compiler's settings (:func:`compile_settings`: XLA's optimisation
switches, ``XLA_FLAGS``), and the structure, shapes, dtypes and weak types of the arguments (static
fields of the pytrees included). Entries are written to a temporary file and renamed
(:func:`kneejax.cache.write_entry`), so concurrent processes see an entry whole or not at all.

The wrapper is transparent: the result is the jitted function's, bit for bit. It calls the
function directly (tracing as usual) where the cache is off, inside another transformation (its
arguments are tracers), for arguments spread over several devices, and where an entry cannot be
written, read or run here (a warning names the entry; the run goes on). A loaded executable
needs the implementations of its custom calls registered, which JAX does while lowering: see
:func:`_loadable`.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
import hashlib
import io
import os
import pickle
import re
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jaxlib
from jax.experimental import serialize_executable

from . import cache

_SUFFIX = ".jaxexport"  # kneejax.cache.clear deletes these
#: JAX options that change the compiled code (``jax_enable_x64`` is keyed on its own): an
#: executable compiled under other values is another program, which may not even load here
_COMPILE_OPTIONS = ("jax_disable_most_optimizations", "jax_default_matmul_precision", "jax_optimization_level",
                    "jax_exec_time_optimization_effort", "jax_memory_fitting_effort")

try:  # a thread-local switch of JAX's persistent compilation cache, and its process-wide answer
    from jax._src import compilation_cache as _jax_cache
    from jax._src.config import enable_compilation_cache as _compilation_cache_state
except ImportError:  # pragma: no cover - another JAX layout
    _jax_cache = _compilation_cache_state = None


@contextlib.contextmanager
def _no_compilation_cache():
    """Context in which this process compiles without JAX's persistent cache, neither reading nor
    writing it (a no-op where JAX has no such switch).

    The thread-local switch alone is not enough: JAX decides once per process whether its cache
    is used (``compilation_cache.is_cache_used`` keeps its first answer), and after that a
    program whose HLO another run has cached is read back from the cache, and an executable read
    back does not serialise whole (it then fails to run in the next process). So the kept answer
    is turned off too while the block runs; another thread compiling meanwhile misses the cache
    once."""
    if _compilation_cache_state is None:
        yield
        return
    with _compilation_cache_state(False):
        state = getattr(_jax_cache, "_cache_initialized_mutex", None)
        if state is None or not hasattr(_jax_cache, "_cache_used"):
            yield
            return
        with state:
            kept = _jax_cache._cache_checked, _jax_cache._cache_used
            _jax_cache._cache_checked, _jax_cache._cache_used = True, False
        try:
            yield
        finally:
            with state:
                _jax_cache._cache_checked, _jax_cache._cache_used = kept


try:  # what jax.export runs before calling a deserialised program with LAPACK calls
    from jax._src.lax.linalg import initialize_lapack as _initialize_lapack
except ImportError:  # pragma: no cover - another JAX layout: no LAPACK program is loaded
    _initialize_lapack = None

try:  # equinox's sentinel for a module's missing fields: pickled by identity, not by value
    from equinox._module._flatten import MISSING as _EQX_MISSING
except ImportError:  # pragma: no cover - another equinox layout
    _EQX_MISSING = object()


class _Pickler(pickle.Pickler):
    def persistent_id(self, obj):
        return "eqx-missing" if obj is _EQX_MISSING else None


class _Unpickler(pickle.Unpickler):
    def persistent_load(self, pid):
        if pid != "eqx-missing":
            raise pickle.UnpicklingError(f"unknown persistent id {pid!r}")
        return _EQX_MISSING


def _dumps(obj) -> bytes:
    buf = io.BytesIO()
    _Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    return buf.getvalue()


def _loads(data: bytes):
    return _Unpickler(io.BytesIO(data)).load()


@functools.cache
def source_fingerprint() -> str:
    """Hash of the kneejax package's Python source (every ``.py`` file's path and content)."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def compile_settings() -> str:
    """The settings a compiled program depends on beyond its source and arguments: the values of
    :data:`_COMPILE_OPTIONS` and the ``XLA_FLAGS`` environment variable (read by XLA once, at start-up)."""
    values = []
    for name in _COMPILE_OPTIONS:
        try:
            values.append((name, getattr(jax.config, name)))
        except AttributeError:
            try:  # options without a context manager
                values.append((name, jax.config.read(name)))
            except AttributeError:  # not in this JAX
                values.append((name, None))
    return repr((values, os.environ.get("XLA_FLAGS", "")))


def _plain(x) -> bool:
    """A leaf the exported program can take: not a tracer, not spread over several devices (the
    program is exported for one; a sharded call traces as usual)."""
    if isinstance(x, jax.core.Tracer):
        return False
    sharding = getattr(x, "sharding", None)
    return sharding is None or len(sharding.device_set) == 1


def _aval(x) -> jax.ShapeDtypeStruct:
    a = jax.typeof(x)
    return jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type)


def _signature(x) -> tuple:
    """``(shape, dtype, weak_type)`` of a leaf, as :func:`_aval` has them; read off a JAX array
    directly (per call, for every leaf: ``jax.typeof`` costs ten times as much)."""
    if isinstance(x, jax.Array):
        return x.shape, x.dtype, x.weak_type
    a = jax.typeof(x)
    return a.shape, a.dtype, a.weak_type


class Persistent:
    """A jitted function whose traced programs persist across processes (:func:`persistent`).

    Attributes of the jitted function (``lower``, ``trace``, ...) are reached through the wrapper.
    """

    def __init__(self, fn: Callable, name: str, compiler_options: dict | None = None, traced: Callable | None = None,
                 once: Persistent | None = None):
        self.fn = fn
        self.name = name
        self.compiler_options = compiler_options
        self.once = once  # the program :func:`run_once` calls instead, compiled for its compile time
        self._traced = fn if traced is None else traced  # what the kept program traces: the function itself
        # where it has compiler options (JAX takes them on the outermost jit only)
        self._calls: dict[tuple, tuple[Callable, Any] | None] = {}  # per argument signature
        functools.update_wrapper(self, fn, updated=())  # its name and doc, not its attributes

    def __getattr__(self, attr):
        return getattr(self.fn, attr)

    def _cache_size(self) -> int:
        """Programs held for distinct argument signatures: compiled by the jitted function, or read
        or exported here (as ``jax.jit``'s ``_cache_size``: a repeated signature adds none)."""
        return self.fn._cache_size() + sum(p is not None for p in self._calls.values())

    def __call__(self, *args):
        if self.once is not None and _RUN_ONCE.get():
            return self.once(*args)
        folder = cache.programs_dir()
        leaves, in_tree = jax.tree.flatten(args)
        if folder is None or not all(map(_plain, leaves)):
            return self.fn(*args)
        key = (in_tree, tuple(map(_signature, leaves)))
        if key not in self._calls:
            self._calls[key] = self._program(folder, args, in_tree, tuple(map(_aval, leaves)))
        program = self._calls[key]
        if program is None:
            return self.fn(*args)
        call, out_tree, entry = program
        if entry is None:
            return jax.tree.unflatten(out_tree, call(*leaves))
        try:  # the first call of a program read from disk: one that cannot run is dropped
            out = jax.block_until_ready(call(*leaves))
        except Exception as e:  # noqa: BLE001 - a program this process cannot run: trace and compile instead
            warnings.warn(f"kneejax: the compiled program in {entry} does not run here ({type(e).__name__}: {e}); "
                          "compiling again", stacklevel=2)
            entry.unlink(missing_ok=True)
            self._calls[key] = self._program(str(entry.parent.parent), args, in_tree, tuple(map(_aval, leaves)))
            return self(*args)
        self._calls[key] = (call, out_tree, None)
        return jax.tree.unflatten(out_tree, out)

    def _entry(self, folder: str, in_tree, avals) -> Path | None:
        try:
            tree = _dumps(in_tree)
        except (pickle.PicklingError, TypeError, AttributeError):
            return None
        h = hashlib.sha256()
        for part in (self.name, source_fingerprint(), jax.__version__, jaxlib.__version__, jax.default_backend(),
                     str(jax.config.jax_enable_x64), compile_settings(), repr(sorted((usable(self.compiler_options) or {}).items())),
                     repr([(a.shape, str(a.dtype), a.weak_type) for a in avals])):
            h.update(part.encode())
            h.update(b"\0")
        h.update(tree)
        return Path(folder) / cache.EXPORTED / f"{self.name}-{h.hexdigest()[:40]}{_SUFFIX}"

    def _program(self, folder: str, args, in_tree, avals) -> tuple[Callable, Any, Path | None] | None:
        """``(program, output structure, entry)``: the compiled program of the flat leaves (a
        ``jax.stages.Compiled``, whose output is the flat output leaves), read (``entry``: the file,
        until its first call has run) or compiled (``None``); ``None``: call the function directly."""
        entry = self._entry(folder, in_tree, avals)
        if entry is None:
            return None
        if entry.exists():
            try:
                blob = _loads(entry.read_bytes())
                if not _loadable(blob["custom_calls"]):
                    return None
                flat_in, flat_out = _loads(blob["flat_trees"])
                compiled = serialize_executable.deserialize_and_load(
                    blob["executable"], flat_in, flat_out, execution_devices=jax.devices()[:1])
                return compiled, _loads(blob["out_tree"]), entry
            except Exception as e:  # noqa: BLE001 - a damaged or foreign entry: compile again
                warnings.warn(f"kneejax: unreadable compiled-program cache entry {entry} ({e}); compiling again", stacklevel=3)
        try:
            out_tree = []

            def flat(*leaves):
                out = self._traced(*jax.tree.unflatten(in_tree, leaves))
                out_leaves, tree = jax.tree.flatten(out)
                out_tree.append(tree)
                return out_leaves

            options = usable(self.compiler_options)
            with _no_compilation_cache():  # an executable JAX read from its cache does not serialise whole
                compiled = (jax.jit(flat, compiler_options=options) if options else jax.jit(flat)).lower(*avals).compile()
            executable, flat_in, flat_out = serialize_executable.serialize(compiled)
            calls = sorted(set(re.findall(r'custom_call_target="([^"]+)"', compiled.as_text() or "")))
            blob = {"executable": executable, "flat_trees": _dumps((flat_in, flat_out)), "out_tree": _dumps(out_tree[0]),
                    "custom_calls": calls}
            cache.write_entry(entry, _dumps(blob))
        except Exception as e:  # noqa: BLE001 - not serialisable here: plain jit, as without the cache
            warnings.warn(f"kneejax: could not keep the compiled program of {self.name} ({type(e).__name__}: {e}); "
                          "it is traced in every process", stacklevel=3)
            return None
        return compiled, out_tree[0], None


#: the events JAX records once per trace of a jitted function and once per XLA compilation
COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/backend_compile_duration")


@contextlib.contextmanager
def compilations():
    """Collect, in the list yielded, the name of every trace and XLA compilation inside the block.

    Read from ``jax.monitoring``'s duration events, so it sees every jitted function a call
    reaches, kneejax's and JAX's eager operations alike: "a second call with the same shapes
    compiles nothing" is checked as a user sees it, without any function's private cache. An
    empty list after a block that must compile (a first call) means this JAX version renamed the
    events: report the count as unknown rather than as zero.
    """
    seen: list[str] = []

    def listener(event: str, duration: float, **kwargs) -> None:
        if event in COMPILE_EVENTS:
            seen.append(event)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield seen
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


def _loadable(custom_calls: list[str]) -> bool:
    """Whether an executable that calls these custom-call targets can run after loading in a fresh
    process. JAX registers a target's implementation while it *lowers* a program that uses it,
    and a loaded executable was never lowered here: LAPACK's (``lapack_*``, the CPU's linear
    algebra) are initialised now, as ``jax.export`` does for a deserialised call; with any other
    target the program is traced and compiled as usual instead."""
    if not all(c.startswith("lapack_") for c in custom_calls):
        return False
    if custom_calls:
        if _initialize_lapack is None:
            return False
        _initialize_lapack()
    return True


def persistent(fn: Callable, name: str) -> Persistent:
    """``fn`` (a ``jax.jit``-ed function of pytrees of arrays) with its traced programs cached on
    disk while the compilation cache is on (see the module docstring). ``name``: unique, part of
    the entries' names."""
    return Persistent(fn, name)


#: XLA's classic CPU emitters instead of its fusion emitters: programs compile faster and, inside
#: ``lax.scan``, round as they do outside it (:data:`kneejax.live.SAME_ROUNDING`). The paper
#: calibration's programs take them: they run once per recording, so their compile weighs more
#: than their run (docs/performance.md, "Compiling what runs once"). A GPU ignores the option; a
#: JAX or XLA that does not know it compiles with its defaults (:func:`usable`).
CLASSIC_EMITTERS = {"xla_cpu_use_fusion_emitters": False}
#: XLA's options for a program that runs once per process: the classic emitters and LLVM's
#: optimisations off (as ``jax_disable_most_optimizations`` sets them), the fastest compile for a
#: run several times slower. The single recording's paper calibration (``calibrate_window``,
#: ``fit_hinge_window``) and estimator (``estimate_one``) have a variant compiled with them, which
#: the command line's one-recording commands call (:func:`run_once`): a first ``kneejax estimate
#: FILE`` waits for their compile and runs each once. Everywhere else (the library's calls, batch
#: mode) they keep their own options, which run fast; the two variants' angles differ by under
#: 1e-4 deg, the CSV's last digit (docs/performance.md, "Compiling what runs once").
RUN_ONCE = {**CLASSIC_EMITTERS, "xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


@functools.cache
def _usable(items: tuple) -> bool:
    try:
        jax.jit(lambda x: x, compiler_options=dict(items)).lower(jax.ShapeDtypeStruct((), "float32")).compile()
    except Exception:  # noqa: BLE001 - an older jax.jit (no compiler_options), or an XLA without one of the options
        return False
    return True


def usable(compiler_options: dict | None) -> dict | None:
    """``compiler_options`` where this JAX and XLA take them (one trivial program compiled with
    them, once per process), else ``None``: the options are a speed or rounding choice, never a
    reason for a program not to run."""
    return compiler_options if compiler_options and _usable(tuple(sorted(compiler_options.items()))) else None


class Jit:
    """``jax.jit(fn, compiler_options=...)`` made on the first call, with the options where
    :func:`usable` (else plain ``jax.jit``): deciding needs XLA's backend, which ``import kneejax``
    does not start. Attributes (``lower``, ...) are the jitted function's."""

    def __init__(self, fn: Callable, compiler_options: dict | None):
        self.fn, self.compiler_options = fn, compiler_options
        self._jitted = None
        functools.update_wrapper(self, fn, updated=())

    def jitted(self):
        if self._jitted is None:
            options = usable(self.compiler_options)
            self._jitted = jax.jit(self.fn, compiler_options=options) if options else jax.jit(self.fn)
        return self._jitted

    def __call__(self, *args, **kwargs):
        return self.jitted()(*args, **kwargs)

    def __getattr__(self, attr):
        if attr in ("fn", "compiler_options", "_jitted"):
            raise AttributeError(attr)
        return getattr(self.jitted(), attr)


def jit(fn: Callable, compiler_options: dict | None = None) -> Jit:
    """:class:`Jit`: ``jax.jit`` with XLA's ``compiler_options`` where this JAX and XLA take them."""
    return Jit(fn, compiler_options)


def persistent_jit(fn: Callable, name: str, compiler_options: dict | None = None, once: dict | None = None) -> Persistent:
    """:func:`persistent` of :func:`jit` ``(fn, compiler_options)``: XLA's ``compiler_options``
    (e.g. :data:`CLASSIC_EMITTERS`) for this program, whether it is kept or traced, where they are
    usable; with ``once`` (e.g. :data:`RUN_ONCE`), a second program compiled with those, which
    calls inside :func:`run_once` run instead."""
    variant = Persistent(jit(fn, once), f"{name}-once", once, traced=fn) if once else None
    return Persistent(jit(fn, compiler_options), name, compiler_options, traced=fn, once=variant)


_RUN_ONCE = contextvars.ContextVar("kneejax_run_once", default=False)


@contextlib.contextmanager
def run_once():
    """Inside: the programs with a run-once variant (:func:`persistent_jit`'s ``once``) call it,
    compiled for its compile time (:data:`RUN_ONCE`), not for its run time: for a process that
    calibrates and estimates one recording, as ``kneejax estimate FILE`` does. The context is this
    thread's (a thread started inside begins outside it)."""
    token = _RUN_ONCE.set(True)
    try:
        yield
    finally:
        _RUN_ONCE.reset(token)
