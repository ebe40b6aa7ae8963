"""Progress bars with an ETA (tqdm) for batch runs, ``tune`` and long recordings.

A bar shows only where someone watches: on a terminal (stderr is a TTY) and without ``--quiet``
(:func:`set_quiet`, or ``KNEEJAX_QUIET=1``). Elsewhere (a pipe, a log file, a test, a Dask worker)
every function here is a no-op that costs nothing, and tqdm is not even imported. Bars write to
stderr; lines for the user go through :func:`write`, which keeps an active bar below them.
"""

from __future__ import annotations

import os
import sys

_settings = {"quiet": None}  # None: from the environment


def set_quiet(quiet: bool) -> None:
    """``--quiet``: no bars in this process."""
    _settings["quiet"] = bool(quiet)


def shown(stream=None) -> bool:
    """Whether bars are drawn: not quiet, and ``stream`` (default stderr) is a terminal."""
    quiet = _settings["quiet"]
    if quiet is None:
        quiet = os.environ.get("KNEEJAX_QUIET", "").strip().lower() not in ("", "0", "false", "no")
    if quiet:
        return False
    stream = sys.stderr if stream is None else stream
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # closed or file-like without isatty
        return False


class _NoBar:
    """The bar where none is shown: the same methods, doing nothing."""

    n = 0

    def update(self, n: int = 1) -> None:
        self.n += n

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_active: list = []


def bar(total: int | float | None, desc: str, unit: str = "it", unit_scale: bool = False):
    """A progress bar of ``total`` steps (a context manager with ``update(n)``), or a no-op where
    bars are not shown (:func:`shown`)."""
    if not shown():
        return _NoBar()
    from tqdm.auto import tqdm

    b = tqdm(total=total, desc=desc, unit=unit, unit_scale=unit_scale, file=sys.stderr, dynamic_ncols=True,
             leave=False, smoothing=0.1)
    _active.append(b)
    close = b.close

    def closing():
        if b in _active:
            _active.remove(b)
        close()

    b.close = closing
    return b


def iterate(iterable, total: int | None = None, desc: str = "", unit: str = "it", min_total: int = 2):
    """``iterable``, with a bar where one is shown and there are at least ``min_total`` steps."""
    total = len(iterable) if total is None and hasattr(iterable, "__len__") else total
    if total is not None and total < min_total or not shown():
        yield from iterable
        return
    with bar(total, desc, unit) as b:
        for x in iterable:
            yield x
            b.update(1)


def write(line: str, file=None, flush: bool = True) -> None:
    """Print ``line`` (default to stdout) without breaking an active bar (a drop-in ``print_fn``)."""
    file = sys.stdout if file is None else file
    if _active:
        from tqdm.auto import tqdm

        tqdm.write(line, file=file)
    else:
        print(line, file=file, flush=True)
