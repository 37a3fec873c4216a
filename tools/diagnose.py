"""What limits the curriculum's rise: one markdown table row per env-step window of a run.

    python tools/diagnose.py RUN [RUN ...] [--window 500000] [--min-beta 0.25]

Reads RUN/metrics.jsonl (a run directory or a shipped policy folder's thinned rows; counts are
summed over the rows present, so thinned rows give shares, not totals) and prints, per window:
mean / max beta at its end; per finished episode the success / fall / time-out shares; per gated
episode (v_t > 0 at the env's max height) the promotion and demotion shares and the demotion
causes (fall / time-out with w < 3 / box); the share of promotions from episodes that touched
the box; episodes per env per 1M env steps; success (fall, n) per box-height bin; the learner's
mean approx KL, learning rate and entropy; seconds per iteration and env-steps/s.
``--min-beta``: only windows that end at mean beta >= it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

BINS = ("2-5cm", "5-10cm", "10-15cm", "15-25cm", "25-45cm")


def _rows(run: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()
            if line.strip()]


def _sum(rows: list[dict[str, Any]], name: str) -> float:
    return float(sum(r.get(name) or 0.0 for r in rows))


def _mean(rows: list[dict[str, Any]], name: str) -> float:
    vals = [r[name] for r in rows if r.get(name) is not None]
    return sum(vals) / len(vals) if vals else float("nan")


def _share(num: float, den: float) -> str:
    return f"{num / den:.2f}" if den else "-"


def window_row(rows: list[dict[str, Any]], num_envs: int, stride: int) -> list[str]:
    """The table cells of one window's rows (``stride``: iterations between two rows; each
    row's ``_batch``: its iteration's env steps, see :func:`with_batch`)."""
    last = rows[-1]
    done = _sum(rows, "episode/done_count")
    gated = _sum(rows, "curriculum/gated_count")
    promoted = _sum(rows, "curriculum/promoted_count")
    demoted = _sum(rows, "curriculum/demoted_count")
    causes = " / ".join(_share(_sum(rows, f"curriculum/demoted_{c}_count"), demoted)
                        for c in ("fall", "timeout", "box"))
    steps = sum(r["_batch"] for r in rows)  # env steps of the iterations whose counts are present
    bins = []
    for b in BINS:
        n = _sum(rows, f"by_height/{b}/done_count")
        if n:
            bins.append(f"{b} {_share(_sum(rows, f'by_height/{b}/success_count'), n)} "
                        f"({_share(_sum(rows, f'by_height/{b}/fall_count'), n)}, n {n:.0f})")
    t_iter = (last["time_s"] - rows[0]["time_s"]) / max((len(rows) - 1) * stride, 1)
    return [
        f"{rows[0]['env_steps'] / 1e6:.2f}-{last['env_steps'] / 1e6:.2f}M",
        f"{last['curriculum/beta_mean']:.3f} / {last['curriculum/beta_max']:.3f}",
        _share(_sum(rows, "episode/success_count"), done),
        _share(_sum(rows, "episode/fall_count"), done),
        _share(_sum(rows, "episode/timeout_count"), done),
        _share(gated, done),
        _share(promoted, gated), _share(demoted, gated), causes,
        _share(_sum(rows, "curriculum/promoted_touched_count"), promoted),
        _share(_sum(rows, "episode/touched_count"), done),
        f"{done / num_envs / (steps / 1e6):.0f}" if steps else "-",
        "; ".join(bins),
        f"{_mean(rows, 'losses/approx_kl'):.3f}",
        f"{_mean(rows, 'train/learning_rate'):.1e}",
        f"{_mean(rows, 'losses/entropy'):.1f}",
        f"{t_iter:.2f}",
        f"{_mean(rows, 'perf/sps'):,.0f}",
    ]


HEADER = ["window", "mean / max beta", "success", "fall", "time-out", "gated", "promoted",
          "demoted", "demoted: fall / time-out / box", "promoted after a touch", "touched",
          "episodes / env / 1M", "success (fall, n) by height", "approx KL", "lr", "entropy",
          "s / iteration", "env-steps/s"]


def with_batch(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each row with ``_batch``, the env steps of its iteration from the rows themselves,
    (env_steps - previous env_steps) / (iteration - previous iteration): a fork may have
    changed the unroll length, so the run's config.json gives only its own batch."""
    prev_it, prev_steps = 0, 0
    out = []
    for r in rows:
        per = (r["env_steps"] - prev_steps) / max(r["iteration"] - prev_it, 1)
        out.append({**r, "_batch": per})
        prev_it, prev_steps = r["iteration"], r["env_steps"]
    return out


def diagnose(run: Path, window: int, min_beta: float) -> list[str]:
    """Markdown table lines of ``run``."""
    cfg = json.loads((run / "config.json").read_text())
    ppo = cfg["ppo"]
    num_envs = ppo["num_envs"]
    rows = with_batch(_rows(run))
    stride = rows[1]["iteration"] - rows[0]["iteration"] if len(rows) > 1 else 1
    lines = [f"{run.name}: {num_envs} envs x {ppo['unroll_length']}", "",
             "| " + " | ".join(HEADER) + " |", "|" + " --- |" * len(HEADER)]
    groups: dict[int, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["env_steps"] - 1) // window, []).append(r)
    for group in groups.values():
        if group[-1]["curriculum/beta_mean"] < min_beta:
            continue
        cells = window_row(group, num_envs, stride)
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--window", type=int, default=500_000)
    parser.add_argument("--min-beta", type=float, default=0.0)
    args = parser.parse_args(argv)
    for run in args.runs:
        if not (run / "metrics.jsonl").is_file():
            raise SystemExit(f"error: {run}/metrics.jsonl not found")
        print("\n".join(diagnose(run, args.window, args.min_beta)) + "\n")


if __name__ == "__main__":
    main()
