"""Command-line parsing for every ``parkour`` command: ``tyro.cli`` with its errors as ONE line.

tyro answers a bad flag or a value that a config's ``__post_init__`` rejects (``ValueError``)
with a framed, multi-line box and exit code 2. :func:`parse` keeps tyro's help as it is and
turns such a box into ``error: <message>`` on stderr (exit code 2), like every other error of
the CLI. tyro frames only the errors of nested configs: the ``ValueError`` of a config parsed
at the top level of a tuple (``parkour train`` / ``ablate``) reaches :func:`parse` as it is,
which answers it with the same line and exit code.
"""

from __future__ import annotations

import contextlib
import io
import re
import sys
from typing import Any

import tyro

_FRAME = re.compile(r"^[\s\-─━│╭╮╰╯┃┏┓┗┛]*$")


def one_line(box: str) -> str:
    """The message of a tyro error box on one line (title, frame and help hint dropped)."""
    lines = [ln.strip(" │┃\t") for ln in box.splitlines()]
    body = [ln for ln in lines if ln and not _FRAME.match(ln)]
    if body and not any(c in body[0] for c in ":."):  # the title ("Value error")
        body = body[1:]
    body = [ln for ln in body if not ln.startswith("For full helptext")]
    text = " ".join(" ".join(body).split())
    return re.sub(r"^Error parsing [^:]*: ", "", text)


def parse(cls: Any, **kwargs: Any) -> Any:
    """``tyro.cli(cls, **kwargs)``; on a parse or validation error print one ``error:`` line
    and exit with code 2."""
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            return tyro.cli(cls, **kwargs)
    except SystemExit as stop:
        if stop.code in (0, None):  # --help
            sys.stdout.write(out.getvalue())
            raise
        print(f"error: {one_line(out.getvalue())}", file=sys.stderr)
        raise SystemExit(2) from None
    except ValueError as err:  # a top-level config's __post_init__ (tyro frames nested ones)
        print(f"error: {first_line(err)}", file=sys.stderr)
        raise SystemExit(2) from None


def first_line(err: BaseException) -> str:
    """An exception's message as the CLI prints it: its first line, spaces collapsed (the
    exception's type name when it has no message)."""
    return " ".join(str(err).split("\n")[0].split()) or type(err).__name__
