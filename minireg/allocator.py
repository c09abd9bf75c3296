"""jemalloc for ``minireg train`` where the machine has it (Linux): 1.25-1.4x faster on a CPU.

glibc's ``malloc`` returns a training step's large temporaries to the kernel after every step,
and the next step faults the same pages in again. jemalloc told to keep freed memory
(:data:`MALLOC_CONF`) does not (``docs/training.md``, "On a Linux CPU"). The allocator is chosen
when a process starts, so the command line starts itself once more with jemalloc preloaded
(:func:`reexec_with_jemalloc`); the weights do not depend on it, only the time does. Nothing
happens where jemalloc is not installed, already preloaded, or ``MINIREG_JEMALLOC=0`` is set.
"""

import os
import sys

#: Where Debian, Ubuntu, Fedora and source installs put the library (``apt install libjemalloc2``).
JEMALLOC_PATHS = ("/usr/lib/x86_64-linux-gnu/libjemalloc.so.2",
                  "/usr/lib/aarch64-linux-gnu/libjemalloc.so.2",
                  "/usr/lib64/libjemalloc.so.2", "/usr/local/lib/libjemalloc.so.2")
#: The settings measured in ``docs/training-log.md``: freed pages never decay (kept for the next
#: step), and ``oversize_threshold:0`` as those runs had it.
MALLOC_CONF = "oversize_threshold:0,dirty_decay_ms:-1,muzzy_decay_ms:-1"
#: Set to ``0`` to keep the system allocator.
SWITCH = "MINIREG_JEMALLOC"


def jemalloc_env(environ, platform=sys.platform, exists=os.path.exists):
    """The environment to start again with, or ``None`` where nothing should change (not Linux,
    switched off, jemalloc already preloaded or not installed)."""
    preload = environ.get("LD_PRELOAD", "")
    if platform != "linux" or environ.get(SWITCH, "1") == "0" or "jemalloc" in preload:
        return None
    lib = next((path for path in JEMALLOC_PATHS if exists(path)), None)
    if lib is None:
        return None
    return {**environ, "LD_PRELOAD": f"{lib} {preload}".strip(),
            "MALLOC_CONF": environ.get("MALLOC_CONF", MALLOC_CONF)}


def reexec_with_jemalloc(execve=os.execve):
    """Replace this process by the same command line with jemalloc preloaded, where
    :func:`jemalloc_env` says so; else return. Call it before any work is done."""
    env = jemalloc_env(os.environ)
    if env is not None:
        sys.stdout.flush()
        execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], env)
