"""Files written atomically: complete at their path, or not there at all.

Each writer writes a temporary file beside the destination (its name holds the process id, so
two processes never share one) and renames it over the destination only once the write has
finished. A kill, an exception or a full disk leaves the file that was there before (or none),
never a truncated one, and no temporary file: the disk-full case says so in one line.
"""

import errno
import os
import shutil
from pathlib import Path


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
