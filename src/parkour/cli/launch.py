"""The launch flags of a multi-process run (docs/distributed.md), shared by ``parkour train``
and ``parkour ablate``: they say how this process joins, not what it trains, so they are not
part of the run's config."""

from __future__ import annotations

import dataclasses

from parkour.common.distributed import DistributedConfig


@dataclasses.dataclass(frozen=True)
class DistFlags:
    coordinator_address: str | None = None
    """Several processes (docs/distributed.md): HOST:PORT of process 0's coordinator, the
    same in every process (``auto``: detect the cluster, e.g. under srun)."""
    num_processes: int = 1
    """Several processes: how many take part."""
    process_id: int = 0
    """Several processes: this one's index (0 writes the run directory)."""
    dist_timeout_s: int = 120
    """Several processes: seconds to wait for all to join, or for a silent peer."""

    def config(self) -> DistributedConfig:
        """The checked :class:`DistributedConfig` (ValueError naming the flag)."""
        return DistributedConfig(self.coordinator_address, self.num_processes, self.process_id,
                                 self.dist_timeout_s)
