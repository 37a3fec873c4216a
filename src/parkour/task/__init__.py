"""The box-climbing task above the physics (``parkour.physics.mjx`` / ``parkour.physics.terrain``):
commands
and waypoints, observations, rewards, terminations, the curriculum, domain randomization and
the pure env that joins them. The configs (:mod:`parkour.task.config`) import without JAX or
MuJoCo."""
