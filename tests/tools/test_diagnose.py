"""tools/diagnose.py: the episodes per env per 1M env steps of a fork that changed the unroll
length, counted from the rows' own env steps (hand-computed)."""

import json

from tests.tools import load_tool


def _tool():
    return load_tool("diagnose")


def _row(it: int, steps: int, done: float) -> dict:
    return {"iteration": it, "env_steps": steps, "time_s": float(it),
            "curriculum/beta_mean": 0.5, "curriculum/beta_max": 0.6,
            "episode/done_count": done}


def test_a_fork_s_longer_unroll_counts_its_own_env_steps(tmp_path) -> None:
    """Parent: 64 envs x 24 (1,536 an iteration), iterations 1-2; the fork's config 64 x 96
    (6,144), iterations 3-4. 64 episodes end in every iteration: the parent's window is
    128 / 64 / (3,072 / 1e6) = 651 episodes per env per 1M; each fork row falls in a window of
    its own, 64 / 64 / 0.006144 = 163 (with the fork's batch for every row the parent's window
    would read 163 too)."""
    run = tmp_path / "fork"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"ppo": {"num_envs": 64, "unroll_length": 96}}))
    rows = [_row(1, 1536, 64), _row(2, 3072, 64), _row(3, 3072 + 6144, 64),
            _row(4, 3072 + 2 * 6144, 64)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    lines = _tool().diagnose(run, window=3072, min_beta=0.0)
    col = _tool().HEADER.index("episodes / env / 1M")
    cells = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines[4:]]
    assert [c[col] for c in cells] == ["651", "163", "163"]
