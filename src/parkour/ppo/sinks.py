"""Where the metrics rows go: ``metrics.jsonl`` (one JSON object per iteration) and TensorBoard
scalars, behind one :class:`MetricsSinks`.

Rule: process 0 writes both; every other process writes ``metrics.jsonl`` to ``os.devnull``
and TensorBoard to :class:`NoWriter`, so all of them run the same code path."""

from __future__ import annotations

import contextlib
import json
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from parkour.common import runs


def json_value(x: Any) -> float | None:
    """A metric as JSON can hold it: a float, ``None`` for NaN / inf (JSON has neither)."""
    x = float(x)
    return x if math.isfinite(x) else None


class NoWriter:
    """TensorBoard stand-in for the processes that do not write the run (all but process 0)."""

    def add_scalar(self, *args: Any, **kwargs: Any) -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


class MetricsSinks:
    """The run's ``metrics.jsonl`` and TensorBoard events (``tb/``). The TensorBoard writer
    opens at once; ``metrics.jsonl`` opens for appending only inside :meth:`rows`, so a run
    stopped before its first iteration leaves no new metrics file. ``purge_step`` (a resumed
    run: its env steps) drops TensorBoard events written after the checkpoint."""

    def __init__(self, run_dir: Path, main: bool, purge_step: int | None):
        from tensorboardX import SummaryWriter  # on first use: a slow import

        self._metrics_path = run_dir / runs.METRICS_FILE if main else Path(os.devnull)
        self._file: IO[str] | None = None
        self._writer: Any = (SummaryWriter(str(run_dir / runs.TB_DIR), purge_step=purge_step)
                             if main else NoWriter())

    @contextlib.contextmanager
    def rows(self) -> Iterator[None]:
        """``metrics.jsonl`` open for :meth:`write` while the block runs."""
        with open(self._metrics_path, "a") as self._file:
            try:
                yield
            finally:
                self._file = None

    def write(self, row: dict[str, Any], step: int) -> None:
        """One metrics row: a JSON line, and a TensorBoard scalar at ``step`` (env steps) for
        each value besides the counters and the missing (non-finite) ones."""
        assert self._file is not None, "write() outside rows()"
        self._file.write(json.dumps(row) + "\n")
        for name, v in row.items():
            if name not in ("iteration", "env_steps") and v is not None:
                self._writer.add_scalar(name, v, global_step=step)

    def flush_rows(self) -> None:
        """Flush ``metrics.jsonl`` (after each dispatch: a reader sees whole rows)."""
        assert self._file is not None, "flush_rows() outside rows()"
        self._file.flush()

    def flush(self) -> None:
        """Flush the TensorBoard events (with each checkpoint)."""
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()
