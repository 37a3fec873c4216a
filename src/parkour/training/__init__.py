"""One training run from a TrainConfig: the run config and the path shared by ``parkour train`` and
``parkour ablate``."""
