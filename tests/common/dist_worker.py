"""One process of a distributed-training test (``tests/common/test_distributed.py`` starts it):
``python dist_worker.py RUN_DIR ITERATIONS [COORDINATOR NUM_PROCESSES PROCESS_ID] [--resume]``
trains the toy point-mass task (PPO on ``toy_ppo_config``, checkpoints every iteration) into
RUN_DIR, joining a multi-process run when a coordinator is given (``PARKOUR_DIST_MISMATCH=I``:
process I trains another learning rate). Not a test module itself."""

from __future__ import annotations

import os
import sys

import jax

cache = os.environ.get("JAX_COMPILATION_CACHE_DIR")
if cache:
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

from parkour.common.distributed import DistributedConfig, initialize  # noqa: E402


def main(argv: list[str]) -> int:
    resume = "--resume" in argv
    args = [a for a in argv if a != "--resume"]
    run_dir, iterations = args[0], int(args[1])
    if len(args) > 2:
        timeout = int(os.environ.get("PARKOUR_DIST_TIMEOUT_S", "60"))
        initialize(DistributedConfig(args[2], int(args[3]), int(args[4]), timeout_s=timeout))
    from parkour.common.distributed import run_or_exit
    from parkour.ppo import train
    from parkour.task.toy import PointMassEnv, toy_ppo_config

    cfg = toy_ppo_config(total_env_steps=iterations * 64 * 16, checkpoint_every=1,
                         keep_checkpoints=0)
    if os.environ.get("PARKOUR_DIST_MISMATCH") == str(jax.process_index()):
        cfg = toy_ppo_config(total_env_steps=iterations * 64 * 16, checkpoint_every=1,
                             keep_checkpoints=0, learning_rate=5e-4)
    run_or_exit(lambda: train(PointMassEnv(), cfg, run_dir, resume=resume, progress=False))
    print(f"process {jax.process_index()} of {jax.process_count()}: done", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
