"""Both host loops trim the C heap between dispatches (parkour.common.heap): with a period of
1 ns every dispatch after the first trims (the first starts the clock), so 4 one-iteration
dispatches give 3 trims; ``PARKOUR_HEAP_TRIM_S=0`` gives none. The trim called is glibc's own,
counted on its way through."""

import pytest

from parkour.common import heap
from parkour.ppo import train
from parkour.task.toy import PointMassEnv, toy_ppo_config

ITER = 1024  # env steps per iteration of the toy config


def _counting_trim(monkeypatch) -> list[int]:
    real = heap.glibc_malloc_trim()
    if real is None:
        pytest.skip("glibc's malloc_trim")
    calls: list[int] = []

    def counted() -> int:
        calls.append(real())
        return calls[-1]

    monkeypatch.setattr(heap, "glibc_malloc_trim", lambda: counted)
    return calls


@pytest.mark.parametrize(("overlap", "period", "trims"),
                         [(False, "1e-9", 3), (True, "1e-9", 3), (False, "0", 0)])
def test_each_dispatch_after_the_first_trims(monkeypatch, tmp_path, overlap, period, trims):
    calls = _counting_trim(monkeypatch)
    monkeypatch.setenv(heap.TRIM_ENV, period)
    cfg = toy_ppo_config(total_env_steps=4 * ITER, overlap=overlap, keep_checkpoints=0)
    train(PointMassEnv(), cfg, tmp_path / "run", progress=False)
    assert len(calls) == trims
