"""curriculum-parkour: Go2 box climbing with PPO on MuJoCo MJX and a performance curriculum."""

__version__ = "0.1.0"

CPU_ASYNC_DISPATCH_FLAG = "jax_cpu_enable_async_dispatch"
"""JAX's CPU async dispatch, turned off by :func:`cpu_dispatch_inline`: with it on, a full-DR
``parkour eval`` on the MuJoCo C backend hung for good (every thread on a futex, the
``jax.pure_callback`` of the physics step waiting in ``np.asarray`` on an argument that never
became ready; JAX issues 24255 / 25861 report the same class of hang, with this switch as the
way out). It applies to single-device programs only and takes effect when set before JAX
creates its CPU client; its cost is measured by ``benchmarks/async_dispatch.py``
(docs/results.md). ``PARKOUR_CPU_ASYNC_DISPATCH=1`` in the environment keeps JAX's default."""

KEEP_ASYNC_ENV = "PARKOUR_CPU_ASYNC_DISPATCH"
"""Environment variable: ``1`` leaves JAX's CPU async dispatch on (the benchmark's A / B)."""


def cpu_dispatch_inline() -> None:
    """Turn JAX's CPU async dispatch off (:data:`CPU_ASYNC_DISPATCH_FLAG`). Called by the
    ``parkour`` command before any work, by every ``ablate --jobs`` child and on importing the
    MuJoCo C backend; once JAX's CPU client exists the setting no longer acts on it (a later
    call changes nothing). JAX is imported here, not at package import: the robot runtime
    :mod:`parkour.deploy` runs without it."""
    import os

    if os.environ.get(KEEP_ASYNC_ENV) == "1":
        return
    import jax

    jax.config.update(CPU_ASYNC_DISPATCH_FLAG, False)
