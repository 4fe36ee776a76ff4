"""The host allocator for JAX on the CPU: keep XLA's large buffers from being page-faulted in
afresh at every training step.

XLA's CPU backend allocates each step's activations and gradients anew. glibc's malloc serves
allocations above its mmap threshold (at most 32 MiB) with fresh ``mmap`` regions and unmaps
them on free, so every step touches its working set as new pages: measured here, octo-tiny at
batch 8 took 763,000-826,000 minor page faults per train step (about 3 GiB of zero-filled
4 KiB pages), 0.4-0.6 s of the step (``benchmarks/bench_train``). Two remedies, in order of
preference:

- **tcmalloc** (``LD_PRELOAD``, Debian/Ubuntu package ``libtcmalloc-minimal4``), which keeps
  freed spans for reuse: ~200 faults a step, the step 1.2-1.3x faster. TensorFlow's and
  PyTorch's CPU performance guides recommend it for the same reason.
- **transparent huge pages** for malloc's mmap'd chunks (the glibc >= 2.35 tunable
  ``glibc.malloc.hugetlb=1``, effective where THP is ``madvise`` or ``always``): each fault
  maps 2 MiB, ~5,000 faults a step, 1.15x.

Both must be in place when the process starts, so ``reexec_with_fast_allocator`` restarts the
command (same argv) with them set, once. ``OXE_ALLOCATOR`` asks for one (``tcmalloc``,
``glibc-hugetlb``) or opts out (``system``); the choice made is recorded in
``OXE_ALLOCATOR_APPLIED`` for the restarted process (and its children) to see, and
``current_allocator`` checks that a tcmalloc asked for did load. A user's own ``LD_PRELOAD``
of an allocator or sanitizer (jemalloc, mimalloc, ASan, ...) is kept as it is: nothing is
added to it.
"""

from __future__ import annotations

import ctypes.util
import os
import sys
from collections.abc import Callable, Mapping

ENV = "OXE_ALLOCATOR"  # the request: auto (unset), tcmalloc, glibc-hugetlb or system
APPLIED = "OXE_ALLOCATOR_APPLIED"  # what the restarted process runs with
CHOICES = ("auto", "tcmalloc", "glibc-hugetlb", "system")
TCMALLOC_NAMES = ("tcmalloc_minimal", "tcmalloc")
HUGETLB_TUNABLE = "glibc.malloc.hugetlb=1"
QUIET = "TCMALLOC_LARGE_ALLOC_REPORT_THRESHOLD"
# a user's own preloaded allocator or sanitizer is theirs to keep: nothing is added to it
# (a preloaded tcmalloc is the allocator this module would choose: recorded as "tcmalloc")
OWN_PRELOADS = ("jemalloc", "mimalloc", "hoard", "asan", "tsan", "msan", "lsan")


def find_tcmalloc() -> str | None:
    """The loadable name of a tcmalloc library on this machine (``libtcmalloc_minimal.so.4``),
    or None."""
    for name in TCMALLOC_NAMES:
        found = ctypes.util.find_library(name)
        if found:
            return found
    return None


def transparent_huge_pages() -> str:
    """The kernel's THP mode ("always", "madvise" or "never"; "never" where unknown)."""
    try:
        with open("/sys/kernel/mm/transparent_hugepage/enabled") as f:
            return f.read().split("[")[1].split("]")[0]
    except (OSError, IndexError):
        return "never"


def allocator_env(
    environ: Mapping[str, str],
    find: Callable[[], str | None] = find_tcmalloc,
    thp: Callable[[], str] = transparent_huge_pages,
) -> dict[str, str]:
    """The environment variables to change so that a new process allocates without refaulting,
    for the request in ``OXE_ALLOCATOR``: {} once applied, for ``system`` and off Linux; for
    ``auto`` tcmalloc when ``find`` finds it, else glibc's huge pages. tcmalloc is
    ``LD_PRELOAD`` (an existing preload kept), huge pages are added to ``GLIBC_TUNABLES``.
    ``OXE_ALLOCATOR_APPLIED`` names the choice; with THP off (``thp``), ``auto`` without
    tcmalloc changes nothing. Raises ValueError for an unknown request or for ``tcmalloc`` when
    there is none."""
    request = environ.get(ENV) or "auto"
    if request not in CHOICES:
        raise ValueError(f"{ENV}={request!r}: use one of {', '.join(CHOICES)}")
    if environ.get(APPLIED) or request == "system" or not sys.platform.startswith("linux"):
        return {}
    preload = environ.get("LD_PRELOAD", "")
    own = next((name for name in OWN_PRELOADS if name in preload.lower()), None)
    if own:
        return {APPLIED: f"preloaded:{own}"}  # the user's choice, left as it is
    lib = find() if request in ("auto", "tcmalloc") else None
    if request == "tcmalloc" and not lib:
        raise ValueError(f"{ENV}=tcmalloc, but no tcmalloc library is installed")
    if lib:
        if "tcmalloc" in preload:
            return {APPLIED: "tcmalloc"}
        return {
            "LD_PRELOAD": f"{lib}:{preload}" if preload else lib,
            # tcmalloc reports every allocation over 1 GiB on stderr unless told otherwise
            QUIET: environ.get(QUIET, str(1 << 40)),
            APPLIED: "tcmalloc",
        }
    if request == "auto" and thp() == "never":
        return {}  # the tunable would do nothing
    tunables = environ.get("GLIBC_TUNABLES", "")
    if "glibc.malloc.hugetlb" in tunables:
        return {APPLIED: "glibc-hugetlb"}
    joined = f"{tunables}:{HUGETLB_TUNABLE}" if tunables else HUGETLB_TUNABLE
    return {"GLIBC_TUNABLES": joined, APPLIED: "glibc-hugetlb"}


def current_allocator() -> str:
    """What this process runs with: "tcmalloc" (checked loaded), "glibc-hugetlb",
    "preloaded:NAME" (the user's own LD_PRELOAD, left alone), or "system" (not changed, or
    tcmalloc asked for and not loaded: then "system (tcmalloc did not load)")."""
    applied = os.environ.get(APPLIED) or "system"
    if applied == "tcmalloc" and not tcmalloc_loaded():
        return "system (tcmalloc did not load)"
    return applied


def tcmalloc_loaded() -> bool:
    """Whether a tcmalloc library is mapped into this process (Linux /proc/self/maps; True
    where that cannot be read, as nothing says otherwise)."""
    try:
        with open("/proc/self/maps") as f:
            return "tcmalloc" in f.read()
    except OSError:
        return True


def reexec_with_fast_allocator(argv: list[str] | None = None) -> None:
    """Replace this process with the same command under ``allocator_env`` (returns only when
    nothing needs changing). Call it first thing, before threads or output: ``argv`` defaults to
    the interpreter's original command line (``sys.orig_argv``, which keeps ``-m``)."""
    changes = allocator_env(os.environ)
    if not changes or set(changes) == {APPLIED}:
        os.environ.update(changes)
        return
    env = {**os.environ, **changes}
    argv = list(argv or sys.orig_argv)
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(sys.executable, [sys.executable, *argv[1:]], env)
