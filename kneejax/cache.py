"""JAX's persistent compilation cache for kneejax: on by default, in the user's cache folder.

kneejax's compiled functions (the estimator per input shape, the calibration) take seconds to
compile and milliseconds to run. JAX can keep the compiled executables on disk and load them in a
later process instead of compiling again; this module switches that on for kneejax:

* where: :func:`cache_dir`, the platform's usual place for caches: ``$KNEEJAX_CACHE_DIR`` if
  set, else ``$XDG_CACHE_HOME/kneejax`` (``~/.cache/kneejax``) on Linux and other Unix systems,
  ``~/Library/Caches/kneejax`` on macOS, ``%LOCALAPPDATA%\\kneejax\\Cache`` on Windows; one
  sub-folder per JAX version (executables of another version are never read back);
* what: every compiled function, however small or quick to compile (JAX's default thresholds
  skip programs that compile in under a second, which is most of the calibration's);
* off: ``KNEEJAX_NO_CACHE=1`` in the environment, ``--no-cache`` on the command line, or
  :func:`disable`. The command line and batch mode switch JAX's cache on (:func:`ensure`); the
  library's compiled entry points keep their own programs in the same folder whatever JAX's
  configuration (:func:`programs_dir`, :mod:`kneejax.aot`), so importing kneejax changes nothing
  for the user's own jitted functions.
  A cache folder the user gave JAX themselves (``JAX_COMPILATION_CACHE_DIR`` or
  ``jax.config.update("jax_compilation_cache_dir", ...)``) is used as it is.

Concurrent processes: JAX names an entry by a hash of the program, the compile options, the
backend and the JAX version, and never replaces an entry that exists. Its file cache (jax 0.10,
``jax._src.lru_cache.LRUCache`` without a size limit) writes an entry in place, so a process that
reads while another writes, or a process killed mid-write, sees a truncated file: JAX then warns
and compiles again, but the truncated entry stays and every later process recompiles. kneejax's
:class:`AtomicFileCache` writes each entry into a temporary file in the same folder and renames
it (``os.replace``, atomic on POSIX and Windows), so an entry is either absent or complete;
two processes that compile the same program at once each write a complete file and the second
rename replaces the first with the same bytes. Readers never need a lock. Temporary files of a
killed writer (``.tmp-*``) are not entries and are removed by :func:`clear`.

The cache is trusted input (JAX executes what it loads): keep it in a folder only you can write.
"""

from __future__ import annotations

import os
import sys
import tempfile

import jax

try:  # JAX's internals, for the atomic file cache; where they differ, JAX's own cache is used as it is
    from jax._src import compilation_cache as _cc
    from jax._src import lru_cache as _lru
except ImportError:  # pragma: no cover - another JAX layout
    _cc = _lru = None

#: environment variable that switches the cache off (any value but "", "0", "false", "no")
NO_CACHE_ENV = "KNEEJAX_NO_CACHE"
#: environment variable that moves the cache folder
CACHE_DIR_ENV = "KNEEJAX_CACHE_DIR"
#: sub-folder of the cache folder with the traced programs of :mod:`kneejax.aot`
EXPORTED = "exported"

_state: dict = {"enabled": None}  # None: not decided yet; else the folder in use, or "" (off)


def _falsy(value: str | None) -> bool:
    return value is None or value.strip().lower() in ("", "0", "false", "no", "off")


def disabled_by_env() -> bool:
    """True where ``KNEEJAX_NO_CACHE`` asks for no cache."""
    return not _falsy(os.environ.get(NO_CACHE_ENV))


def user_cache_root() -> str:
    """The platform's folder for per-user caches (no kneejax part)."""
    if sys.platform == "win32":
        return os.environ.get("LOCALAPPDATA") or os.path.join(os.path.expanduser("~"), "AppData", "Local")
    if sys.platform == "darwin":
        return os.path.join(os.path.expanduser("~"), "Library", "Caches")
    return os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")


def cache_dir() -> str:
    """The folder of kneejax's compilation cache (see the module docstring), one per JAX version."""
    base = os.environ.get(CACHE_DIR_ENV)
    if not base:
        root = user_cache_root()
        base = os.path.join(root, "kneejax", "Cache") if sys.platform == "win32" else os.path.join(root, "kneejax")
    return os.path.join(base, f"jax-{jax.__version__}")


def enable(path: str | None = None) -> str | None:
    """Switch JAX's persistent compilation cache on for this process; returns its folder, or
    ``None`` where it stays off (``KNEEJAX_NO_CACHE``, or the folder cannot be created).

    ``path``: the folder (default :func:`cache_dir`). A folder the user gave JAX is kept. Takes
    effect for compilations after the call; idempotent.
    """
    if disabled_by_env():
        return disable()
    own = jax.config.jax_compilation_cache_dir
    if own and _state["enabled"] is None:  # the user's own JAX cache: leave it, only make it atomic
        path = own
    path = path or cache_dir()
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return disable()
    jax.config.update("jax_compilation_cache_dir", path)
    # every program: the calibration's are small and compile in well under JAX's default 1 s
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    _install_atomic(path)
    _state["enabled"] = path
    return path


def disable() -> None:
    """Switch the persistent cache off for the rest of this process (``--no-cache``)."""
    _state["enabled"] = ""
    jax.config.update("jax_enable_compilation_cache", False)
    try:  # forget a cache opened earlier in this process
        _cc.reset_cache()
    except AttributeError:
        pass
    return None


def ensure() -> str | None:
    """:func:`enable` once, unless the cache was switched on or off already (the library's entry
    points call this before they compile)."""
    if _state["enabled"] is None:
        return enable()
    return active()


def active() -> str | None:
    """The folder in use, or ``None``."""
    return _state["enabled"] or None


def programs_dir() -> str | None:
    """The folder of :mod:`kneejax.aot`'s compiled programs, or ``None`` (off).

    The cache in use; before the cache was switched on or off in this process, the default folder
    (:func:`cache_dir`) unless ``KNEEJAX_NO_CACHE`` says no. So the library's compiled entry
    points (``kneejax.calibrate``, ``kneejax.estimate``, ...) keep their programs across
    processes by default without changing JAX's configuration for the user's own functions;
    :func:`disable` switches them off too.
    """
    if _state["enabled"] is not None:
        return active()
    return None if disabled_by_env() else cache_dir()


def clear(path: str | None = None) -> int:
    """Delete kneejax's cached executables and traced programs (:mod:`kneejax.aot`, the sub-folder
    ``exported``), and leftover temporary files; returns how many files."""
    path = path or cache_dir()
    count = 0
    for folder, suffixes in ((path, ("-cache", "-atime")), (os.path.join(path, EXPORTED), (".jaxexport",))):
        if os.path.isdir(folder):
            for name in os.listdir(folder):
                if name.endswith(suffixes) or name.startswith(".tmp-"):
                    os.unlink(os.path.join(folder, name))
                    count += 1
    return count


def write_entry(path: str | os.PathLike, data: bytes) -> None:
    """Write a cache entry atomically (a temporary file in the same folder, then ``os.replace``),
    readable by its owner only (``0600``: the cache is trusted input); the folder is created."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=folder)  # mkstemp: 0600
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _atomic_cache_class():
    lru_cache = _lru

    class AtomicFileCache(lru_cache.LRUCache):
        """JAX's file cache with atomic writes (temporary file + ``os.replace``)."""

        def put(self, key: str, value: bytes) -> None:
            if not key:
                raise ValueError("key cannot be empty")
            target = os.path.join(str(self.path), key + lru_cache._CACHE_SUFFIX)
            if not os.path.exists(target):
                write_entry(target, value)

    return AtomicFileCache


def _install_atomic(path: str) -> bool:
    """Put :class:`AtomicFileCache` in place of JAX's file cache (an unbounded cache on a local
    folder only: a size limit makes JAX's cache lock its files itself). ``False`` where this
    JAX's internals differ: then JAX's own cache is used as it is."""
    cc = _cc
    try:
        if jax.config.jax_compilation_cache_max_size != -1 or "://" in path:
            return False
        with cc._cache_initialized_mutex:
            cc._cache = _atomic_cache_class()(path, max_size=-1)
            cc._cache_initialized = True
        return True
    except (AttributeError, TypeError):
        return False


def __getattr__(name):
    if name == "AtomicFileCache":
        return _atomic_cache_class()
    raise AttributeError(name)
