"""Write a file whole or not at all: a temporary name beside it, then one rename.

Why: every file one command writes and another reads (shards, ``dataset.json``, checkpoints,
``run.json``, result files, caches) must never be seen half-written, whatever stops the writer (a
kill, a full disk). The temporary file is ``.NAME.tmp-PID[SUFFIX]`` in the same folder (a rename
within one filesystem is atomic; no reader lists names starting with a dot), it is flushed to disk
before the rename, and a writer that fails removes it. A writer killed outright cannot remove its
own; `sweep_temporaries` removes those of dead processes, and the commands that resume a folder
(``make-data``, ``embed``) call it first.

A full disk (``ENOSPC``, or a quota: ``EDQUOT``) becomes a `DiskFullError`: one line naming the
file, the filesystem it is on, the space left there, and what to do.

>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> atomic_write_json(d / "a.json", {"x": 1}).read_text()
'{\\n "x": 1\\n}'
>>> sorted(p.name for p in d.iterdir())
['a.json']
"""
from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
from pathlib import Path
from typing import Any, Iterator

from embodied_aux.errors import UserError

__all__ = ["DiskFullError", "atomic_path", "atomic_write_bytes", "atomic_write_json", "atomic_write_text",
           "disk_full_line", "is_disk_full", "sweep_temporaries", "temporary_name"]

#: errno values that mean "no room to write": the disk is full, or the user's quota is.
DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)})
_TMP_MARK = ".tmp-"


class DiskFullError(UserError):
    """No space left where a file was being written; the message names the file and filesystem.

    Not an `OSError` on purpose: code that shrugs off a failed optional write (``except OSError``)
    must not swallow a full disk.
    """

    def __init__(self, message: str, path: str | os.PathLike[str] | None = None) -> None:
        super().__init__(message)
        self.filename = None if path is None else str(path)


def is_disk_full(exc: BaseException) -> bool:
    """True for a full disk or quota, however it was raised (also chained as a cause or context)."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, DiskFullError) or (isinstance(e, OSError) and e.errno in DISK_FULL_ERRNOS):
            return True
        e = e.__cause__ or e.__context__
    return False


def _mount_point(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    while not os.path.ismount(p) and p != p.parent:
        p = p.parent
    return p


def _size(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB"):
        if n < 1024 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TB"


def disk_full_line(path: str | os.PathLike[str] | None, what: str = "") -> str:
    """The one line for a full disk at ``path``: the file, its filesystem, the space left, what to do."""
    if path is None:  # a writer that did not say which file: no filesystem to name
        return ("no space left on device (a write failed); free space on the filesystem of the command's output "
                "folder and rerun the same command, which resumes")
    target = str(path)
    mount = _mount_point(Path(path))
    try:
        free = f", {_size(shutil.disk_usage(mount).free)} free"
    except OSError:
        free = ""
    doing = f" ({what})" if what else ""
    return (f"no space left on device writing {target}{doing}: the filesystem mounted at {mount} is full{free}; "
            f"free space there (or write to another filesystem) and rerun the same command, which resumes")


def _no_space_left(path: Path) -> bool:
    try:
        return shutil.disk_usage(_mount_point(path)).free == 0
    except OSError:
        return False


@contextlib.contextmanager
def disk_full_as_error(path: str | os.PathLike[str], what: str = "") -> Iterator[None]:
    """Turn a full disk inside the block into a `DiskFullError` naming ``path``.

    Recognised by its errno anywhere in the exception chain, or, for writers that drop it (torch's
    zip writer raises a bare ``RuntimeError`` when handed a path), by a filesystem with 0 bytes free.
    """
    try:
        yield
    except DiskFullError:
        raise
    except (OSError, RuntimeError) as exc:
        if is_disk_full(exc) or _no_space_left(Path(path)):
            raise DiskFullError(disk_full_line(path, what), path) from None
        raise


def temporary_name(path: str | os.PathLike[str], suffix: str = "") -> Path:
    """``DIR/.NAME.tmp-PID[SUFFIX]``: the temporary file `atomic_path` writes for ``path``."""
    path = Path(path)
    return path.with_name(f".{path.name}{_TMP_MARK}{os.getpid()}{suffix}")


def _fsync(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno in DISK_FULL_ERRNOS:
            raise
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = "", *, what: str = "", mkdir: bool = True) -> Iterator[Path]:
    """``with atomic_path(p) as tmp: write(tmp)``: ``p`` appears only once the block finished.

    Args:
        path: the final file.
        suffix: appended to the temporary name (``np.savez`` insists on ``.npz``).
        what: said in the disk-full line ("checkpoint", "shard").
        mkdir: create the parent folder first.

    On any exception the temporary file is removed and ``path`` is left as it was; a full disk is
    re-raised as `DiskFullError`.
    """
    path = Path(path)
    tmp = temporary_name(path, suffix)
    with disk_full_as_error(path, what):
        if mkdir:
            path.parent.mkdir(parents=True, exist_ok=True)
        try:
            yield tmp
            _fsync(tmp)
            os.replace(tmp, path)
        finally:
            with contextlib.suppress(OSError):
                tmp.unlink()


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, *, what: str = "") -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path``."""
    with atomic_path(path, what=what) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike[str], text: str, *, what: str = "") -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns ``path``."""
    return atomic_write_bytes(path, text.encode("utf-8"), what=what)


def atomic_write_json(path: str | os.PathLike[str], data: Any, *, indent: int | None = 1, sort_keys: bool = True,
                      default: Any = None, newline: bool = False, what: str = "") -> Path:
    """Write ``data`` as JSON to ``path`` atomically; returns ``path``."""
    text = json.dumps(data, indent=indent, sort_keys=sort_keys, default=default) + ("\n" if newline else "")
    return atomic_write_text(path, text, what=what)


def _writer_pid(name: str) -> int | None:
    if not name.startswith(".") or _TMP_MARK not in name:
        return None
    digits = name.rsplit(_TMP_MARK, 1)[1]
    n = len(digits) - len(digits.lstrip("0123456789"))
    return int(digits[:n]) if n else None


def sweep_temporaries(folder: str | os.PathLike[str], recursive: bool = False) -> list[Path]:
    """Remove the temporary files (`temporary_name`) of writers that are no longer running.

    A killed writer leaves its ``.NAME.tmp-PID`` behind; one of a live process (another command
    writing the same folder) is kept. Returns what was removed.
    """
    from embodied_aux.procs import alive

    root = Path(folder)
    if not root.is_dir():
        return []
    removed = []
    for p in (root.rglob if recursive else root.glob)(f".*{_TMP_MARK}*"):
        pid = _writer_pid(p.name)
        if pid is None or (pid != os.getpid() and alive(pid)) or not p.is_file():
            continue
        with contextlib.suppress(OSError):
            p.unlink()
            removed.append(p)
    return removed
