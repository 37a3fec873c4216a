"""The learner's metrics sinks: process 0 writes metrics.jsonl (non-finite values as null) and
TensorBoard events; every other process writes nothing into the run dir."""

import json

from parkour.common import runs
from parkour.ppo.sinks import MetricsSinks, json_value


def test_json_value_maps_non_finite_to_none():
    assert json_value(1.5) == 1.5 and isinstance(json_value(2), float)
    assert json_value(float("nan")) is None and json_value(float("-inf")) is None


def test_main_process_appends_rows_and_writes_events(tmp_path):
    (tmp_path / runs.METRICS_FILE).write_text('{"iteration": 1}\n')  # a resumed run's rows
    sinks = MetricsSinks(tmp_path, main=True, purge_step=None)
    with sinks.rows():
        sinks.write({"iteration": 2, "env_steps": 20, "loss": 0.5, "bad": None}, step=20)
        sinks.flush_rows()
        sinks.flush()
    sinks.close()
    rows = [json.loads(x) for x in (tmp_path / runs.METRICS_FILE).read_text().splitlines()]
    assert rows == [{"iteration": 1}, {"iteration": 2, "env_steps": 20, "loss": 0.5,
                                       "bad": None}]
    assert any((tmp_path / runs.TB_DIR).iterdir())


def test_other_processes_write_nothing(tmp_path):
    sinks = MetricsSinks(tmp_path, main=False, purge_step=None)
    with sinks.rows():
        sinks.write({"iteration": 1, "env_steps": 10, "loss": 0.5}, step=10)
        sinks.flush_rows()
    sinks.close()
    assert not any(tmp_path.iterdir())

