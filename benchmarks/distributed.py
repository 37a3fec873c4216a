"""The cost of JAX's distributed runtime on one machine: env-steps/s of ``parkour train`` with
2 processes x 1 CPU device (``--coordinator-address 127.0.0.1:PORT --num-processes 2``, gloo
collectives over loopback) against 1 process x 2 devices
(``--xla_force_host_platform_device_count=2``), the same global mesh and batch. Prints one JSON
line.

    python benchmarks/distributed.py [--preset climb] [--iterations 40]

Not a speed-up: on one 2-core machine both layouts use the same two cores; the ratio
``two_processes_vs_one`` (< 1) is what the runtime's collectives and per-process overhead cost.
``perf/sps`` of each run's metrics rows after ``--warmup`` iterations (compilation excluded);
process 0's run is the one read (it writes the run directory).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import tempfile
from pathlib import Path

from bench_timing import run_sps, train_cmd, wait_all


def _env(devices: int) -> dict[str, str]:
    flags = os.environ.get("XLA_FLAGS", "")
    return {**os.environ, "JAX_PLATFORMS": "cpu",
            "XLA_FLAGS": f"{flags} --xla_force_host_platform_device_count={devices}".strip()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="climb")
    ap.add_argument("--iterations", type=int, default=40)
    ap.add_argument("--warmup", type=int, default=5)
    a = ap.parse_args()
    from parkour.training.config import preset

    steps = a.iterations * preset(a.preset).ppo.batch_size
    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(tmp)
        start = lambda name, devices, extra=(): subprocess.Popen(
            train_cmd(a.preset, steps, runs, name) + list(extra), env=_env(devices),
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        wait_all([start("one", 2)])
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        dist = ["--coordinator-address", f"127.0.0.1:{port}", "--num-processes", "2"]
        wait_all([start("two", 1, [*dist, "--process-id", str(i)]) for i in range(2)])
        one, two = run_sps(runs / "one", a.warmup), run_sps(runs / "two", a.warmup)
    print(json.dumps({"bench": "distributed", "preset": a.preset, "iterations": a.iterations,
                      "one_process_two_devices_sps": round(one, 1),
                      "two_processes_one_device_sps": round(two, 1),
                      "two_processes_vs_one": round(two / one, 3)}))


if __name__ == "__main__":
    main()
