"""``parkour compare``: arms of runs side by side at an equal env-step budget, with intervals
over seeds (:mod:`parkour.ablation.arms`), and their figures (:mod:`parkour.figures.ablation`)."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import tyro

from parkour.common.cliargs import parse as parse_cli

TABLE_FILE, JSON_FILE = "compare.md", "compare.json"
FIGURES = {"env_steps": "beta_vs_env_steps.png", "time_s": "beta_vs_time.png",
           "height": "success_vs_height.png"}
"""The files ``parkour compare`` writes into ``--out`` (and only these)."""


@dataclasses.dataclass(frozen=True)
class CompareArgs:
    arms: tyro.conf.Positional[tuple[str, ...]]
    """Arms, each LABEL=RUN_DIR[,RUN_DIR...] (one run per seed; globs allowed, quoted): the
    first is the reference the others are set against."""
    out: str
    """Folder for compare.md, compare.json and the figures (created; only those files are
    written)."""
    max_env_steps: int | None = None
    """Read every run up to this many env steps (default: the smallest budget any run
    reached, so every arm is read at the same budget)."""
    thresholds: tuple[float, ...] = (0.25, 0.5)
    """Beta thresholds of the 'steps to' columns."""
    minutes: tuple[float, ...] = (30.0, 60.0, 90.0)
    """Training minutes at which beta is read (``time_s``)."""
    last_rows: int = 10
    """Final beta = mean over this many last rows up to the budget."""

    def __post_init__(self) -> None:
        if self.max_env_steps is not None and self.max_env_steps < 1:
            raise ValueError(f"--max-env-steps must be >= 1, got {self.max_env_steps}")
        if self.last_rows < 1:
            raise ValueError(f"--last-rows must be >= 1, got {self.last_rows}")
        for t in self.thresholds:
            if not 0.0 < t <= 1.0:  # also refuses nan
                raise ValueError(f"--thresholds: each must lie in (0, 1], got {t}")
        for m in self.minutes:
            if not m > 0.0:
                raise ValueError(f"--minutes: each must be > 0, got {m}")


def arms_first(argv: list[str]) -> list[str]:
    """``argv`` with the arm specs (a token with ``=`` that is no flag and not ``--out``'s
    value) moved ahead of the flags, in their order: after a variadic flag (``--minutes 30 60
    A=RUN``) the parser would otherwise take them as that flag's values."""
    arms: list[str] = []
    rest: list[str] = []
    for i, a in enumerate(argv):
        is_arm = "=" in a and not a.startswith("-") and not (i and argv[i - 1] == "--out")
        (arms if is_arm else rest).append(a)
    return arms + rest


def compare_main(argv: list[str]) -> int:
    """Compare arms of runs: a table with intervals over seeds, and the beta / success figures."""
    from parkour.ablation.arms import compare_arms, compare_markdown, parse_arms
    from parkour.ablation.results import json_safe
    from parkour.figures.ablation import plot_arms

    try:
        a = parse_cli(CompareArgs, args=arms_first(argv), prog="parkour compare",
                      description="Arms of runs (a lever and its baseline, level counts, ...) "
                      "side by side at an equal env-step budget: final beta, steps to "
                      "thresholds, beta at training minutes, full-DR success, each arm against "
                      "the first with Welch intervals over seeds; writes OUT/compare.md, "
                      "compare.json and figures.")
        arms = parse_arms(a.arms)
        res = compare_arms(arms, a.thresholds, a.minutes, a.last_rows, a.max_env_steps)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if res["budget_env_steps"] == 0:
        print("error: a run has no curriculum/beta rows yet; nothing to compare", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    md = compare_markdown(res)
    (out / TABLE_FILE).write_text(md)
    (out / JSON_FILE).write_text(json.dumps(json_safe(res), indent=1, allow_nan=False) + "\n")
    print(md)
    for path in plot_arms(arms, out, FIGURES):
        print(f"figure: {path}")
    print(f"compare: wrote {out / TABLE_FILE} and {out / JSON_FILE}")
    return 0
