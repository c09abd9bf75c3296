"""Where minireg keeps data on disk.

One rule: every dataset, cache and generated benchmark lives under :func:`data_dir`, which reads
the environment variable ``MINIREG_DATA_DIR`` (default ``~/.cache/minireg``). Nothing in the
library resolves a path relative to the current working directory.
"""

import os
from pathlib import Path

ENV_VAR = "MINIREG_DATA_DIR"
DEFAULT_DIR = "~/.cache/minireg"


def data_dir() -> Path:
    """The root data directory (absolute; not created here).

    Returns:
        ``Path(os.environ["MINIREG_DATA_DIR"])`` if set, else ``~/.cache/minireg``, expanded and
        made absolute.
    """
    raw = os.environ.get(ENV_VAR) or DEFAULT_DIR
    return Path(raw).expanduser().resolve()

