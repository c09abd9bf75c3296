"""Files written atomically (complete at their path, or not there at all), and lock files.

Each writer writes a temporary file beside the destination (its name holds the process id, so
two processes never share one) and renames it over the destination only once the write has
finished. A kill, an exception or a full disk leaves the file that was there before (or none),
never a truncated one, and no temporary file: the disk-full case says so in one line.

:func:`exclusive_lock` holds a lock file (``flock``) so that two processes never work on the
same folder at once (a render split, a training run).
"""

import contextlib
import errno
import os
import shutil
from pathlib import Path

try:
    import fcntl
except ImportError:  # not POSIX (Windows): one process at a time is the user's to ensure
    fcntl = None


def _temporary(path):
    """A name beside ``path`` that no other process writes (its pid in the name)."""
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def write_atomically(path, write):
    """Run ``write(tmp)`` (``tmp`` a path beside ``path``), then rename ``tmp`` over ``path``; on
    any failure delete ``tmp``. A full disk raises ``OSError`` (``ENOSPC``) whose message says so
    in one line, naming ``path``. Returns ``path``."""
    path = Path(path)
    tmp = _temporary(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException as e:
        tmp.unlink(missing_ok=True)
        if _disk_full(e):
            raise OSError(errno.ENOSPC, f"no space left on the device writing {path} (nothing "
                          "written; the file there before, if any, is unchanged)") from None
        raise
    return path


def _disk_full(error):
    """Whether ``error`` is a full disk: ``ENOSPC``, or torch's zip writer failing mid-file."""
    if isinstance(error, OSError) and error.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    return isinstance(error, RuntimeError) and ("unexpected pos" in str(error)
                                                or "No space left" in str(error))


def copy_atomic(src, dst):
    """Copy the file ``src`` to ``dst`` atomically: ``dst`` is either complete or absent."""
    return write_atomically(dst, lambda tmp: shutil.copyfile(src, tmp))


def write_text_atomic(path, text):
    """Write ``text`` to ``path`` atomically (a card, a log). Returns ``path``."""
    return write_atomically(path, lambda tmp: Path(tmp).write_text(text))


class LockedError(FileExistsError):
    """Another process holds the lock (:func:`exclusive_lock` with ``wait=False``)."""


@contextlib.contextmanager
def exclusive_lock(path, wait=True):
    """Hold an exclusive ``flock`` on the file ``path`` (created, with this process's id in it).

    ``wait=False`` raises :class:`LockedError` naming the holder's pid at once instead of
    waiting. A no-op where ``fcntl`` is missing.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as handle:
        if fcntl is not None:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
            except BlockingIOError:
                handle.seek(0)
                holder = handle.read().strip() or "unknown"
                raise LockedError(f"{path.parent} is in use by another process (pid {holder}, "
                                  f"holding {path.name})") from None
        handle.seek(0)
        handle.truncate()
        handle.write(str(os.getpid()))
        handle.flush()
        try:
            yield
        finally:
            if fcntl is not None:
                fcntl.flock(handle, fcntl.LOCK_UN)
