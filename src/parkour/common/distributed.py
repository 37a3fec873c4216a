"""More than one process: JAX's distributed runtime (``jax.distributed``) for training on N hosts
x M devices with the same command (docs/distributed.md).

Every process runs the same program. :func:`initialize` joins the processes before any JAX
computation; from then on ``jax.devices()`` lists the devices of all processes, the trainer's
mesh spans them and its collectives (gradient, advantage and normalizer reductions) run over
all of them (on CPUs over gloo, on GPUs over NCCL). Process 0 (:func:`is_main`) alone writes
the run directory (config, metrics, TensorBoard, policy, the run lock); every process takes part
in the checkpoint saves and restores, as orbax requires.

Bounded waits: a process that cannot reach the coordinator stops after ``timeout_s`` with one
line naming the address (process 0 on a port in use: at once); peers that do not all join are
given up by JAX's runtime after ``timeout_s`` (its own abort message, after our line saying
whom we wait for). Once running, a dead peer shows up at the next collective, or through the
runtime's heartbeat within ``timeout_s``, and :func:`run_or_exit` ends the survivors with one
line and exit code 1.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from parkour.common.shm import Exchange

T = TypeVar("T")

_TIMEOUT_S = 120
"""The run's ``--dist-timeout-s`` (set by :func:`initialize`): the bound of every wait."""

COLLECTIVES_ENV = "PARKOUR_COLLECTIVES"
"""Set to ``jax`` in the environment: the processes of one host reduce over JAX's collectives
(gloo) instead of the shared-memory exchange (:func:`host_exchange`)."""

AUTO = "auto"
"""``--coordinator-address auto``: let JAX detect the cluster (SLURM, Open MPI, Kubernetes...)."""


class DistributedError(RuntimeError):
    """This process could not join the run (one line, naming the coordinator)."""


@dataclass(frozen=True)
class DistributedConfig:
    """How this process joins a multi-process run (all defaults: a single process)."""

    coordinator_address: str | None = None
    """HOST:PORT where process 0 serves the coordinator (every process names the same one);
    ``auto``: JAX's cluster detection (e.g. under ``srun``); None: one process, no runtime."""
    num_processes: int = 1
    """How many processes take part (ignored with ``auto``)."""
    process_id: int = 0
    """This process's index, 0 .. num_processes - 1 (ignored with ``auto``); 0 writes the run."""
    timeout_s: int = 120
    """Seconds to wait for all processes to join, and for a silent peer before giving up."""

    def __post_init__(self) -> None:
        """Raise ValueError (naming the flag) for a bad value or combination, on construction."""
        if isinstance(self.timeout_s, bool) or not (
                isinstance(self.timeout_s, int) and self.timeout_s >= 1):
            raise ValueError(f"--dist-timeout-s must be an integer >= 1, got {self.timeout_s}")
        if self.coordinator_address is None:
            if self.num_processes != 1 or self.process_id != 0:
                raise ValueError("--num-processes / --process-id need --coordinator-address "
                                 "HOST:PORT (or auto)")
            return
        if self.coordinator_address == AUTO:
            return
        host, sep, port = self.coordinator_address.rpartition(":")
        if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
            raise ValueError(f"--coordinator-address must be HOST:PORT with a port in 1..65535 "
                             f"(or auto), got {self.coordinator_address!r}")
        if not self.num_processes >= 1:
            raise ValueError(f"--num-processes must be >= 1, got {self.num_processes}")
        if not 0 <= self.process_id < self.num_processes:
            raise ValueError(f"--process-id must be in 0..{self.num_processes - 1} "
                             f"(--num-processes {self.num_processes}), got {self.process_id}")

    @property
    def enabled(self) -> bool:
        return self.coordinator_address is not None


def initialize(cfg: DistributedConfig) -> None:
    """Join the run (a no-op for a single process). Call before any JAX computation. A
    coordinator that cannot be reached, or peers that do not join, within ``timeout_s`` is a
    :class:`DistributedError` with one line naming the address."""
    address = cfg.coordinator_address
    if address is None:
        return
    import sys

    import jax

    if address != AUTO:
        # JAX's client aborts the whole process (no Python exception) when it cannot connect:
        # check the address first, so that the common mistakes get one clear line
        host, _, port = address.rpartition(":")
        if cfg.process_id == 0:
            _check_bindable(host, int(port), address)
        else:
            _wait_for_coordinator(host, int(port), cfg.timeout_s, address)
        print(f"joining the distributed run at {cfg.coordinator_address} as process "
              f"{cfg.process_id} of {cfg.num_processes} (waiting up to {cfg.timeout_s} s for "
              "all to join)", file=sys.stderr, flush=True)

    global _TIMEOUT_S
    _TIMEOUT_S = cfg.timeout_s
    jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU collectives
    auto = cfg.coordinator_address == AUTO
    try:
        jax.distributed.initialize(
            coordinator_address=None if auto else cfg.coordinator_address,
            num_processes=None if auto else cfg.num_processes,
            process_id=None if auto else cfg.process_id,
            initialization_timeout=cfg.timeout_s, heartbeat_timeout_seconds=cfg.timeout_s)
    except Exception as err:  # the runtime raises several types, with long messages
        first = (str(err).strip().splitlines() or [type(err).__name__])[0][:200]
        raise DistributedError(
            f"could not join the distributed run at {cfg.coordinator_address} as process "
            f"{cfg.process_id} of {cfg.num_processes} within {cfg.timeout_s} s ({first}); "
            "start every process with the same --coordinator-address and --num-processes"
        ) from None


def _check_bindable(host: str, port: int, address: str) -> None:
    """Process 0 serves the coordinator on ``port``: a port another program holds is an error."""
    import socket

    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("", port))
        except OSError as err:
            raise DistributedError(f"process 0 cannot serve the coordinator on port {port} of "
                                   f"--coordinator-address {address}: {err.strerror}; pick a "
                                   "free port") from None


def _wait_for_coordinator(host: str, port: int, timeout_s: int, address: str) -> None:
    """Processes 1.. wait (up to ``timeout_s``) until process 0's coordinator accepts."""
    import socket
    import time

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host, port), timeout=1.0):
                return
        except OSError as err:
            if time.monotonic() > deadline:
                raise DistributedError(
                    f"no coordinator answered at --coordinator-address {address} within "
                    f"{timeout_s} s ({err.strerror or err}); start process 0 with the same "
                    "address, and check host name, port and firewall") from None
            time.sleep(0.2)


def process_count() -> int:
    import jax

    return int(jax.process_count())


def is_main() -> bool:
    """True in process 0 (and in a single-process run): the one that writes the run dir."""
    return process_index() == 0


def barrier(name: str) -> None:
    """Wait until every process got here (a no-op for a single process)."""
    if process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def agree(name: str, text: str) -> None:
    """Raise ValueError in every process unless all of them pass the same ``text`` (e.g. the
    resolved config): a mismatch would train on diverging replicas or hang in a collective."""
    if process_count() == 1:
        return
    import numpy as np

    digest = np.frombuffer(_digest(text), np.uint32)  # [2]
    every = _gather(digest)  # [P, 2]
    if not (every == every[0]).all():
        bad = sorted({int(i) for i in np.nonzero((every != every[0]).any(axis=1))[0]})
        raise ValueError(f"the {name} of process(es) {bad} differs from process 0's; start "
                         "every process with the same command")


def any_process(flag: bool) -> bool:
    """``flag`` of this process OR'ed over all processes (a collective: every process calls it
    at the same point)."""
    if process_count() == 1:
        return bool(flag)
    import numpy as np

    return bool(_gather(np.asarray([flag], np.int32)).any())


def main_value(value: int) -> int:
    """Process 0's ``value`` in every process (a collective: every process calls it at the same
    point), so that a decision read from shared files is the same everywhere even when process
    0 has already begun to write them."""
    if process_count() == 1:
        return int(value)
    import numpy as np

    return int(_gather(np.asarray([value], np.int32))[0, 0])  # [P, 1] -> process 0's


def host_exchange(capacity: int) -> Exchange | None:
    """The shared-memory exchange of this process (:class:`parkour.common.shm.Exchange`, of
    ``capacity`` floats a call) when the run's processes share one host, each with one CPU
    device; None otherwise (one process, GPUs, several hosts, or ``PARKOUR_COLLECTIVES=jax``).
    A collective: every process calls it at the same point, and all decide alike."""
    if process_count() == 1:
        return None
    import os
    import random
    import socket

    import jax
    import numpy as np

    from parkour.common.shm import Exchange

    host = np.frombuffer(_digest(socket.gethostname()), np.uint32)  # [2]
    fits = (jax.local_device_count() == 1 and jax.default_backend() == "cpu"
            and os.environ.get(COLLECTIVES_ENV, "") != "jax")
    every = _gather(np.concatenate([host, np.asarray([fits], np.uint32)]))  # [P, 3]
    if not (every[:, 2].all() and (every[:, :2] == every[0, :2]).all()):
        return None
    tag = f"{main_value(random.SystemRandom().randrange(1 << 30)):09d}"
    exchange = Exchange(tag, process_index(), process_count(), capacity, float(_TIMEOUT_S))
    exchange.create()
    barrier("parkour-shm-create")
    exchange.attach()
    barrier("parkour-shm-attach")
    exchange.unlink()  # every process has it mapped: nothing is left behind, whatever happens
    return exchange


def _digest(text: str) -> bytes:
    """The first 8 bytes of the SHA-256 of ``text``."""
    import hashlib

    return hashlib.sha256(text.encode()).digest()[:8]


def _gather(values: Any) -> Any:
    """Every process's ``values`` (a small numpy array [k], the same shape and dtype
    everywhere), stacked by process index: an np.ndarray [P, k] (a collective)."""
    import numpy as np
    from jax.experimental import multihost_utils

    every = np.asarray(multihost_utils.process_allgather(values))
    return every.reshape(process_count(), -1)


TRACEBACK_ENV = "PARKOUR_TRACEBACK"
"""Set (to anything) in the environment: :func:`run_or_exit` prints the whole traceback before
its one line."""


def run_or_exit(fn: Callable[[], T]) -> T:
    """``fn()``; with several processes, an exception (a peer that died shows up here as a
    failed collective within ``timeout_s``) prints one ``error:`` line and ends this process at
    once with exit code 1 (2 for a user error, 130 for Ctrl-C / SIGTERM), skipping the runtime's
    shutdown barrier, which would wait for the dead peer and then abort with a stack dump. The
    newest complete checkpoint is on disk: the same command with ``--resume`` continues."""
    if process_count() == 1:
        return fn()
    import os
    import sys

    try:
        return fn()
    except BaseException as err:  # noqa: BLE001  (every exit path ends the process here)
        if os.environ.get(TRACEBACK_ENV):
            import traceback

            traceback.print_exc()
        first = _first_line(err)[:300]
        lost_peer = _collective(err)
        if isinstance(err, KeyboardInterrupt):
            code = 130
        elif isinstance(err, (ValueError, FileNotFoundError, FileExistsError)) and not lost_peer:
            code = 2  # a user error, the same in every process
        else:
            code = 1
        hint = "a peer process stopped or cannot be reached; " if lost_peer else ""
        tail = "" if code == 2 else (f" ({hint}the run keeps its newest checkpoint: the same "
                                     "command with --resume continues it)")
        print(f"error: process {process_index()} of {process_count()}: {first}{tail}",
              file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(code)


def _first_line(err: BaseException) -> str:
    """The line that says what happened: the exception's first, or, for an error raised inside
    a host callback (XLA wraps it with the traceback), the callback's own message."""
    lines = str(err).strip().splitlines() or [type(err).__name__]
    inner = [ln.split("ExchangeError: ", 1)[1] for ln in lines if "ExchangeError: " in ln]
    return inner[-1].strip() if inner else lines[0]


def _collective(err: BaseException) -> bool:
    """Whether ``err`` is the runtime's report of a failed collective / lost peer."""
    text = str(err)
    return any(s in text for s in ("Gloo", "heartbeat", "Barrier", "coordination", "NCCL",
                                   "ExchangeError"))


def process_index() -> int:
    import jax

    return int(jax.process_index())
