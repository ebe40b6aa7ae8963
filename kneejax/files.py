"""Files: the session files of a command line's paths, and atomic writing of outputs."""

from __future__ import annotations

import os
import tempfile


def session_files(paths) -> list[str]:
    """Session NPZ files from paths that are files or folders (a folder's ``*.npz``, sorted)."""
    files = []
    for p in paths:
        p = os.fspath(p)
        if os.path.isdir(p):
            files += sorted(os.path.join(p, f) for f in os.listdir(p) if f.endswith(".npz"))
        else:
            files.append(p)
    return files


def atomic_write(path: str | os.PathLike, write, binary: bool = False) -> None:
    """Write a file atomically: ``write(fileobj)`` into a temporary file beside ``path``, then rename.

    Either the complete new file is at ``path`` afterwards or nothing changed. The file gets the
    usual permissions (``0666`` less the umask; ``mkstemp`` alone would leave ``0600``). An
    ``OSError`` names ``path`` (not the temporary file). See :func:`atomic_write_all`.
    """
    atomic_write_all([(path, write, binary)])


def atomic_write_all(items) -> None:
    """Write several files, each atomically, renamed only after all of them were written.

    ``items``: ``(path, write, binary)`` as for :func:`atomic_write`. A failure while writing
    (a folder that cannot be created or written, a full disk, an exception in ``write``) leaves
    every ``path`` as it was; ``OSError`` names the ``path`` concerned.
    """
    temps: list[tuple[str, str]] = []
    try:
        for path, write, binary in items:
            path = os.fspath(path)
            try:
                d = os.path.dirname(os.path.abspath(path))
                os.makedirs(d, exist_ok=True)
                fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.basename(path), dir=d)
                temps.append((tmp, path))
                with os.fdopen(fd, "wb" if binary else "w") as f:
                    write(f)
                    f.flush()
                    os.fsync(f.fileno())
                umask = os.umask(0)
                os.umask(umask)
                os.chmod(tmp, 0o666 & ~umask)
            except OSError as e:
                raise OSError(e.errno, e.strerror, path) from None
        for tmp, path in temps:
            try:
                os.replace(tmp, path)
            except OSError as e:
                raise OSError(e.errno, e.strerror, path) from None
    except BaseException:
        for tmp, _ in temps:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
        raise
