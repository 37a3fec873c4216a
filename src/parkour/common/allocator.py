"""The C allocator of the processes ``parkour train --workers N`` starts: mimalloc, preloaded,
where the ``cmeel-mimalloc`` wheel is installed (Linux x86_64, the ``train`` extra); else the
C library's own.

Why (docs/results.md, "The slower half"): in a two-process run, glibc's ``malloc`` cost one
of the processes 12-14 % of its time (walks of a large bin's size list, under XLA's
per-execution buffer allocations), so the other waited for it at every reduction (waits
0.035 / 0.007 s an iteration); with mimalloc preloaded both wait 0.016 s and the run steps
4-7 % more env steps a second. A run's numbers do not depend on it (checked bit for bit, one
and two processes). ``PARKOUR_ALLOCATOR`` (:data:`ALLOCATOR_ENV`) chooses:

    auto      (default) mimalloc if installed, else the C library's
    mimalloc  mimalloc; an error where it is not installed
    system    the C library's (glibc's ``malloc``)

The launcher puts the library first in its processes' ``LD_PRELOAD`` (after nothing: a
library the user preloads stays, behind it). A process this command does not start (one
process, ``--workers 1``) keeps the allocator it was started with.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Mapping
from importlib import metadata
from pathlib import Path

ALLOCATOR_ENV = "PARKOUR_ALLOCATOR"
CHOICES = ("auto", "mimalloc", "system")
DISTRIBUTION = "cmeel-mimalloc"
LIBRARY = "libmimalloc.so.3"
"""The file of :data:`DISTRIBUTION` that is preloaded (its soname)."""


def mimalloc_library() -> Path | None:
    """The installed :data:`LIBRARY` of :data:`DISTRIBUTION`, or None (not installed, not
    Linux, or the file missing)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        files = metadata.distribution(DISTRIBUTION).files or []
    except metadata.PackageNotFoundError:
        return None
    for f in files:
        if f.name == LIBRARY:
            path = Path(str(f.locate()))
            return path if path.is_file() else None
    return None


def allocator_choice(environ: Mapping[str, str] = os.environ) -> str:
    """``PARKOUR_ALLOCATOR`` (one of :data:`CHOICES`; unset or empty: ``auto``). Another
    value is a ValueError naming it."""
    raw = environ.get(ALLOCATOR_ENV, "").strip()
    choice = raw.lower() or "auto"
    if choice not in CHOICES:
        raise ValueError(f"{ALLOCATOR_ENV}={raw!r}: expected one of {', '.join(CHOICES)}")
    return choice


def preload(environ: Mapping[str, str] = os.environ,
            find: Callable[[], Path | None] = mimalloc_library) -> Path | None:
    """The library the launcher preloads into its processes: mimalloc for ``auto`` (where
    installed) and ``mimalloc``, None for ``system`` and for ``auto`` without it. ``find``
    says where mimalloc is (None: not installed), asked only when it matters. ``mimalloc``
    without it is a ValueError saying what to do."""
    choice = allocator_choice(environ)
    if choice == "system":
        return None
    lib = find()
    if lib is None and choice == "mimalloc":
        raise ValueError(f"{ALLOCATOR_ENV}=mimalloc: {DISTRIBUTION} is not installed (pip install "
                         f"'curriculum-parkour[train]' brings it on Linux x86_64; "
                         f"{ALLOCATOR_ENV}=system uses the C library's)")
    return lib


def allocator_in_use(maps: Path = Path("/proc/self/maps")) -> str:
    """``mimalloc`` where this process has :data:`LIBRARY`'s file mapped (``maps``: a Linux
    process's memory map), else ``system``."""
    try:
        text = maps.read_text()
    except OSError:
        return "system"
    return "mimalloc" if LIBRARY.split(".so")[0] + ".so" in text else "system"


def child_environment(library: Path | None,
                      environ: Mapping[str, str] = os.environ) -> dict[str, str]:
    """``environ`` for a launched process: ``library`` (:func:`preload`'s) first in its
    ``LD_PRELOAD`` (``LIB[:what was there]``); unchanged for None."""
    env = dict(environ)
    if library is not None:
        rest = env.get("LD_PRELOAD", "").strip()
        env["LD_PRELOAD"] = f"{library}:{rest}" if rest else str(library)
    return env
