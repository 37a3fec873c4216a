"""parkour.common.allocator: ``PARKOUR_ALLOCATOR`` read (a bad value one ``error:`` line),
mimalloc first in a launched process's ``LD_PRELOAD``, and a real child process that maps the
installed library (and one that does not, with ``system``)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from parkour import cli
from parkour.common.allocator import (
    ALLOCATOR_ENV,
    allocator_choice,
    allocator_in_use,
    child_environment,
    mimalloc_library,
    preload,
)

LINUX_X86 = sys.platform.startswith("linux") and platform.machine() == "x86_64"
LIB = Path("/opt/lib/libmimalloc.so.3")  # a path for the pure functions (never opened)


def test_the_choice_is_read_case_blind_and_a_bad_value_names_itself() -> None:
    assert allocator_choice({}) == "auto"
    assert allocator_choice({ALLOCATOR_ENV: " "}) == "auto"
    assert allocator_choice({ALLOCATOR_ENV: "System"}) == "system"
    with pytest.raises(ValueError, match=r"PARKOUR_ALLOCATOR='jemalloc': expected one of auto, "
                                         r"mimalloc, system"):
        allocator_choice({ALLOCATOR_ENV: "jemalloc"})


@pytest.mark.parametrize("value, installed, want", [
    (None, LIB, LIB),  # the default: mimalloc where installed
    (None, None, None),  # ... else the C library's, silently (macOS, aarch64)
    ("mimalloc", LIB, LIB),
    ("system", LIB, None),
    ("system", None, None),
])
def test_preload(value, installed, want) -> None:
    env = {} if value is None else {ALLOCATOR_ENV: value}
    assert preload(env, lambda: installed) == want


def test_asking_for_mimalloc_where_it_is_missing_is_an_error() -> None:
    with pytest.raises(ValueError, match="PARKOUR_ALLOCATOR=mimalloc: cmeel-mimalloc is not "
                                         "installed"):
        preload({ALLOCATOR_ENV: "mimalloc"}, lambda: None)


def test_the_library_goes_first_and_a_users_preload_stays() -> None:
    assert child_environment(LIB, {"A": "1"}) == {"A": "1", "LD_PRELOAD": str(LIB)}
    got = child_environment(LIB, {"LD_PRELOAD": "/x/libmine.so"})
    assert got["LD_PRELOAD"] == f"{LIB}:/x/libmine.so"
    assert child_environment(None, {"LD_PRELOAD": "/x/libmine.so"}) == {
        "LD_PRELOAD": "/x/libmine.so"}


def test_allocator_in_use_reads_a_memory_map(tmp_path) -> None:
    maps = tmp_path / "maps"
    maps.write_text("7f00-7f10 r-xp 00000000 08:01 12 /usr/lib/x86_64-linux-gnu/libc.so.6\n")
    assert allocator_in_use(maps) == "system"
    maps.write_text(maps.read_text() + "7f20-7f30 r-xp 00000000 08:01 13 /v/site-packages/"
                    "cmeel.prefix/lib/libmimalloc.so.3\n")
    assert allocator_in_use(maps) == "mimalloc"
    assert allocator_in_use(tmp_path / "absent") == "system"


_CHILD = ("from parkour.common.allocator import allocator_in_use; import ctypes; "
          "ctypes.CDLL(None).malloc(1 << 20); print(allocator_in_use())")


@pytest.mark.skipif(not LINUX_X86, reason="the cmeel-mimalloc wheel is Linux x86_64 only")
def test_a_launched_process_runs_on_the_installed_mimalloc() -> None:
    """The train extra installs the library (an ELF shared object), and a process started
    with the launcher's environment maps it; with ``system`` it does not."""
    lib = mimalloc_library()
    assert lib is not None and lib.read_bytes()[:4] == b"\x7fELF", lib
    for value, want in (("auto", "mimalloc"), ("system", "system")):
        env = child_environment(preload({ALLOCATOR_ENV: value}), os.environ)
        out = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True,
                             text=True, timeout=60)
        assert out.returncode == 0 and out.stdout.strip() == want, (value, out.stderr[-2000:])


def test_a_bad_allocator_is_one_line_before_anything_runs(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setenv(ALLOCATOR_ENV, "tcmalloc")
    try:
        code = cli.main(["train", "--preset", "cpu", "--runs-dir", str(tmp_path)])
    except SystemExit as stop:
        code = int(stop.code or 0)
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert code != 0 and err == ["error: PARKOUR_ALLOCATOR='tcmalloc': expected one of auto, "
                                 "mimalloc, system"]
    assert list(tmp_path.iterdir()) == []
