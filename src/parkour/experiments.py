"""``parkour ablate``: the paper's ablation (section IV-A, Fig. 5) over curriculum variants.

For every variant in {none, dr, rp, dr_rp} and seed 0 .. K-1 (sequentially) a run is trained
under ``ROOT/<variant>-s<seed>/`` from one preset plus overrides, then evaluated
(:mod:`parkour.evaluate`, a small trial count by default so it fits a CPU), and the results are
written to ``ROOT/results.md`` / ``ROOT/results.json`` with the figures under ``ROOT/figures/``.

Resumable: a run whose directory holds ``policy.npz`` and whose ``metrics.jsonl`` reached the
budget (its iteration count) is skipped; a run with a checkpoint continues with
``train(..., resume=True)``; a partial run directory (neither ``policy.npz`` nor a checkpoint)
is deleted and starts over (logged). Finished work is never deleted: a run with ``policy.npz``
trained to a smaller budget and without a checkpoint stops ``ablate`` with an error. An
evaluation is skipped when its files exist and were written with the same settings for the same
number of trained env steps.

Results per variant (mean and spread over seeds):

* final mean beta: the mean of ``curriculum/beta`` (the per-step mean over all envs) over the
  last ``last_rows`` rows of ``metrics.jsonl`` (paper: none 0.71, dr 0.86, rp 0.69, dr_rp 0.93);
* env steps at which ``curriculum/beta`` first reaches each threshold ("not reached" otherwise);
* mean success rate over the height grid (both orientations);
* relative improvement of dr_rp over none: beta_dr_rp / beta_none - 1 (paper: +31 %).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import tyro

from parkour.cliargs import parse as parse_cli
from parkour.curriculum import VARIANTS, get_variant

PAPER_FINAL_BETA = {"none": 0.71, "dr": 0.86, "rp": 0.69, "dr_rp": 0.93}
"""Final mean curriculum coefficients of Fig. 5 left (section V)."""
BETA_KEY = "curriculum/beta"
RUN_RE = re.compile(r"^(?P<variant>[a-z_]+)-s(?P<seed>\d+)$")


def run_name(variant: str, seed: int) -> str:
    """Run directory name of one variant / seed: ``<variant>-s<seed>``."""
    return f"{variant}-s{seed}"


def parse_run_name(name: str) -> tuple[str, int] | None:
    """``dr_rp-s3`` -> ``("dr_rp", 3)``; None for other names."""
    m = RUN_RE.match(name)
    if m is None or m["variant"] not in VARIANTS:
        return None
    return m["variant"], int(m["seed"])


# ------------------------------------------------------------------------------------------------
# Metrics -> numbers (pure)
# ------------------------------------------------------------------------------------------------
def read_rows(run_dir: str | Path) -> list[dict[str, Any]]:
    """The rows of ``metrics.jsonl`` (:func:`parkour.plots.read_metrics`: a line that is not
    valid JSON is a ValueError naming it); [] when the file is missing."""
    from parkour.plots import read_metrics

    if not (Path(run_dir) / "metrics.jsonl").is_file():
        return []
    return read_metrics(run_dir)


def beta_series(rows: Sequence[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """(env steps, mean beta) of the rows that logged ``curriculum/beta``."""
    pts = [(r["env_steps"], r[BETA_KEY]) for r in rows if r.get(BETA_KEY) is not None]
    if not pts:
        return np.zeros(0), np.zeros(0)
    steps, beta = zip(*pts, strict=True)
    return np.asarray(steps, float), np.asarray(beta, float)


def final_beta(rows: Sequence[dict[str, Any]], last_rows: int) -> float | None:
    """Mean beta over the last ``last_rows`` logged rows; None without any."""
    _, beta = beta_series(rows)
    if beta.size == 0:
        return None
    return float(np.mean(beta[-max(1, last_rows):]))


def first_reach(steps: np.ndarray, beta: np.ndarray, threshold: float) -> float | None:
    """Env steps of the first row with beta >= ``threshold``; None if never."""
    hit = np.nonzero(beta >= threshold)[0]
    return float(steps[hit[0]]) if hit.size else None


def spread(values: Sequence[float]) -> dict[str, float | int] | None:
    """Mean, std (population, 0 for one value), min and max; None for no values."""
    if not values:
        return None
    v = np.asarray(values, float)
    return {"mean": float(v.mean()), "std": float(v.std()), "min": float(v.min()),
            "max": float(v.max()), "n": int(v.size)}


def mean_success(sweep: dict[str, Any]) -> float | None:
    """Mean success rate over the heights (orientation 'all') of a height-sweep document."""
    rates = [r["success_rate"] for r in sweep.get("rows", []) if r["orientation"] == "all"]
    return float(np.mean(rates)) if rates else None


def variant_summary(
    runs: dict[int, Path], thresholds: Sequence[float], last_rows: int
) -> dict[str, Any]:
    """Everything the table needs for one variant from its runs ``{seed: run_dir}``."""
    per_seed: dict[str, dict[str, Any]] = {}
    for seed, run in sorted(runs.items()):
        rows = read_rows(run)
        steps, beta = beta_series(rows)
        sweep_path = Path(run) / "eval" / "height_sweep.json"
        sweep = json.loads(sweep_path.read_text()) if sweep_path.is_file() else {}
        per_seed[str(seed)] = {
            "run_dir": str(run),
            "env_steps": int(steps[-1]) if steps.size else 0,
            "final_beta": final_beta(rows, last_rows),
            "reach_steps": {str(t): first_reach(steps, beta, t) for t in thresholds},
            "mean_success": mean_success(sweep) if sweep else None,
        }
    finals = [s["final_beta"] for s in per_seed.values() if s["final_beta"] is not None]
    reach = {}
    for t in thresholds:
        hits = [s["reach_steps"][str(t)] for s in per_seed.values()]
        got = [h for h in hits if h is not None]
        reach[str(t)] = {"reached": len(got), "of": len(hits), "steps": spread(got)}
    succ = [s["mean_success"] for s in per_seed.values() if s["mean_success"] is not None]
    return {"seeds": per_seed, "final_beta": spread(finals), "reach": reach,
            "mean_success": spread(succ)}


def relative_improvement(results: dict[str, Any], better: str = "dr_rp",
                         base: str = "none") -> float | None:
    """mean final beta of ``better`` / that of ``base`` - 1; None if either is missing or 0."""
    try:
        b = results["variants"][better]["final_beta"]["mean"]
        a = results["variants"][base]["final_beta"]["mean"]
    except (KeyError, TypeError):
        return None
    return b / a - 1.0 if a > 0 else None


def collect_results(
    root: str | Path, variants: Sequence[str], thresholds: Sequence[float], last_rows: int
) -> dict[str, Any]:
    """Scan ``root/<variant>-s<seed>/`` and summarise every variant that has runs."""
    root = Path(root)
    found: dict[str, dict[int, Path]] = {}
    for d in sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else []:
        parsed = parse_run_name(d.name)
        if parsed and parsed[0] in variants and (d / "metrics.jsonl").is_file():
            found.setdefault(parsed[0], {})[parsed[1]] = d
    res: dict[str, Any] = {
        "root": str(root), "thresholds": list(thresholds), "last_rows": last_rows,
        "paper_final_beta": PAPER_FINAL_BETA,
        "variants": {v: variant_summary(found[v], thresholds, last_rows)
                     for v in variants if v in found},
    }
    res["improvement_dr_rp_over_none"] = relative_improvement(res)
    return res


def _fmt_steps(x: float) -> str:
    for unit, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if abs(x) >= scale:
            return f"{x / scale:.3g}{unit}"
    return f"{x:.0f}"


def _fmt_spread(s: dict[str, Any] | None, digits: int = 3) -> str:
    if s is None:
        return "n/a"
    if s["n"] == 1:
        return f"{s['mean']:.{digits}f}"
    return (f"{s['mean']:.{digits}f} ± {s['std']:.{digits}f} "
            f"[{s['min']:.{digits}f}, {s['max']:.{digits}f}]")


def _fmt_reach(r: dict[str, Any]) -> str:
    if r["reached"] == 0:
        return "not reached"
    s = r["steps"]
    text = _fmt_steps(s["mean"]) if s["n"] == 1 else (
        f"{_fmt_steps(s['mean'])} [{_fmt_steps(s['min'])}, {_fmt_steps(s['max'])}]")
    return text if r["reached"] == r["of"] else f"{text} ({r['reached']}/{r['of']} seeds)"


def results_markdown(res: dict[str, Any]) -> str:
    """The results table (markdown) of :func:`collect_results`."""
    th = res["thresholds"]
    head = (["variant", "seeds", "env steps", "final mean β", "paper β"]
            + [f"steps to β ≥ {t:g}" for t in th] + ["mean success (height sweep)"])
    lines = ["# Curriculum ablation", "",
             f"Final mean β = mean of `{BETA_KEY}` over the last {res['last_rows']} logged "
             "iterations; mean ± std [min, max] over seeds. Steps: first iteration whose mean β "
             "reaches the threshold. Success: mean over the box-height grid, both "
             "orientations (see eval/height_sweep.json of each run).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for v, s in res["variants"].items():
        steps = [x["env_steps"] for x in s["seeds"].values()]
        row = [v, str(len(s["seeds"])), _fmt_steps(max(steps)) if steps else "0",
               _fmt_spread(s["final_beta"]), f"{PAPER_FINAL_BETA.get(v, float('nan')):.2f}"]
        row += [_fmt_reach(s["reach"][str(t)]) for t in th]
        row.append(_fmt_spread(s["mean_success"], 2))
        lines.append("| " + " | ".join(row) + " |")
    imp = res.get("improvement_dr_rp_over_none")
    lines.append("")
    if imp is None:
        lines.append("Relative improvement of dr_rp over none: n/a (needs both variants with "
                     "final β > 0 for none).")
    else:
        b = res["variants"]["dr_rp"]["final_beta"]["mean"]
        a = res["variants"]["none"]["final_beta"]["mean"]
        lines.append(f"Relative improvement of dr_rp over none: {b:.3f} vs {a:.3f} = "
                     f"{100 * imp:+.1f} % (paper: 0.93 vs 0.71 = +31 %).")
    return "\n".join(lines) + "\n"


def write_results(root: str | Path, res: dict[str, Any]) -> tuple[Path, Path]:
    """``root/results.md`` and ``root/results.json``."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    md, js = root / "results.md", root / "results.json"
    md.write_text(results_markdown(res))
    js.write_text(json.dumps(json_safe(res), indent=1, allow_nan=False) + "\n")
    return md, js


def json_safe(x: Any) -> Any:
    """``x`` with NaN / inf (Python or numpy floats) replaced by None, numpy scalars / arrays
    as Python values, tuples as lists and other objects as ``str``: strict JSON."""
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, bool) or x is None or isinstance(x, (int, str)):
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    return str(x)


# ------------------------------------------------------------------------------------------------
# Training and evaluating the runs
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AblateArgs:
    """``parkour ablate`` settings (besides the training config)."""

    root: str = "runs/ablate"
    """Folder of the runs, results.md/json and figures/."""
    variants: tuple[str, ...] = VARIANTS
    """Curriculum variants to train."""
    seeds: int = 1
    """Seeds per variant (K): seeds first_seed .. first_seed + K - 1."""
    first_seed: int = 0
    """First seed."""
    thresholds: tuple[float, ...] = (0.1, 0.25, 0.5)
    """Beta thresholds for the 'env steps to reach' columns."""
    last_rows: int = 10
    """Final beta = mean over this many last metrics rows."""
    eval_trials: int = 10
    """Evaluation trials per box height and per target speed (paper: 100)."""
    eval_heights: int = 10
    """Box heights on the evaluation grid (0.02-0.45 m)."""
    eval_velocity: bool = True
    """Also run the target-velocity sweep (Fig. 6)."""
    eval_batch_size: int = 1000
    """Envs per compiled evaluation batch."""
    eval_seed: int = 0
    """Seed of the evaluations."""
    no_eval: bool = False
    """Skip the evaluations."""
    no_figures: bool = False
    """Skip the figures."""
    no_progress: bool = False
    """Hide the training progress bars."""


def run_config(base: Any, root: str | Path, variant: str, seed: int) -> Any:
    """``base`` (a TrainConfig) for one variant / seed under ``root``."""
    cur = dataclasses.replace(base.env.curriculum, variant=variant)
    return dataclasses.replace(
        base, env=dataclasses.replace(base.env, curriculum=cur),
        ppo=dataclasses.replace(base.ppo, seed=seed), run_name=run_name(variant, seed),
        runs_dir=str(root),
    )


def run_status(run_dir: Path, num_iterations: int) -> str:
    """What to do with one run directory:

    * ``new``: missing or empty;
    * ``done``: policy.npz and ``metrics.jsonl`` reached the budget (``num_iterations``);
    * ``resume``: a complete checkpoint (continued with ``train(..., resume=True)``);
    * ``finished``: policy.npz, fewer iterations than the budget and no checkpoint: finished
      work for a smaller budget that cannot be resumed (:func:`train_run` refuses it);
    * ``restart``: neither policy.npz nor a checkpoint (a partial run: started over).
    """
    from parkour.ppo.checkpoint import latest_checkpoint

    if not run_dir.is_dir() or not any(run_dir.iterdir()):
        return "new"
    has_policy = (run_dir / "policy.npz").is_file()
    if has_policy and trained_iterations(run_dir) >= num_iterations:
        return "done"
    if latest_checkpoint(run_dir / "checkpoints") is not None:
        return "resume"
    return "finished" if has_policy else "restart"


def trained_iterations(run_dir: Path) -> int:
    """The last ``iteration`` in ``metrics.jsonl`` (0 without rows)."""
    return max((int(r.get("iteration", 0)) for r in read_rows(run_dir)), default=0)


def train_run(cfg: Any, progress: bool, log: Callable[[str], None]) -> str:
    """Train (or resume, or skip) one run; returns its status before this call.

    Finished work is never deleted: a run with policy.npz trained to a smaller budget and
    without a checkpoint is a ValueError; only a partial run (no policy.npz, no checkpoint) is
    deleted and started over, and that is logged.
    """
    from parkour.training import run_dir_of, train_from_config

    run_dir = run_dir_of(cfg)
    budget = cfg.ppo.num_iterations
    status = run_status(run_dir, budget)
    if status == "done":
        log(f"skipped {run_dir}: trained ({budget} iterations)")
        return status
    if status == "finished":
        raise ValueError(
            f"{run_dir} holds a finished policy (policy.npz, {trained_iterations(run_dir)} "
            f"iterations) trained to a smaller budget than {budget} iterations and no "
            "checkpoint to resume from; refusing to delete it: move it away, use another "
            "--root, or train with a checkpoint (--ppo.checkpoint-every) to extend runs"
        )
    if status == "restart":
        log(f"restarting {run_dir}: a partial run without policy.npz or a checkpoint "
            "(its files are deleted)")
    else:
        log(f"{'resuming' if status == 'resume' else 'training'} {run_dir}")
    train_from_config(
        cfg, resume=status == "resume", overwrite=status == "restart", progress=progress
    )
    return status


def _eval_current(path: Path, want: dict[str, Any]) -> bool:
    """True when ``path`` exists and its protocol matches ``want`` on every key of ``want``."""
    if not path.is_file():
        return False
    try:
        proto = json.loads(path.read_text())["protocol"]
    except (json.JSONDecodeError, KeyError):
        return False
    return all(proto.get(k) == v for k, v in want.items())


def eval_run(run_dir: Path, args: AblateArgs, log: Callable[[str], None]) -> str:
    """Evaluate one run unless its files are current; returns 'skipped' or 'evaluated'."""
    from parkour.evaluate import EvalConfig, _trained_steps, evaluate, height_grid

    cfg = EvalConfig(run=str(run_dir), trials=args.eval_trials, heights=args.eval_heights,
                     sweeps="both" if args.eval_velocity else "height",
                     batch_size=args.eval_batch_size, seed=args.eval_seed)
    want = {"trials": cfg.trials, "seed": cfg.seed, "policy": "trained",
            "env_steps_trained": _trained_steps(str(run_dir))}
    files = [run_dir / "eval" / "height_sweep.json"]
    if args.eval_velocity:
        files.append(run_dir / "eval" / "velocity_sweep.json")
    heights_ok = _eval_current(files[0], {"heights_m": height_grid(cfg.heights)})
    if heights_ok and all(_eval_current(f, want) for f in files):
        log(f"skipped eval of {run_dir}: current")
        return "skipped"
    log(f"evaluating {run_dir} ({cfg.trials} trials per grid point)")
    evaluate(cfg, log=log)
    return "evaluated"


def ablate(base: Any, args: AblateArgs, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Train, evaluate and summarise every variant / seed; returns the results dict with a
    ``status`` entry ``{run name: {"train": ..., "eval": ...}}``."""
    for v in args.variants:
        get_variant(v)
    if args.seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {args.seeds}")
    root = Path(args.root)
    status: dict[str, dict[str, str]] = {}
    for v in args.variants:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            cfg = run_config(base, root, v, seed)
            name = run_name(v, seed)
            status[name] = {"train": train_run(cfg, not args.no_progress, log)}
            if not args.no_eval:
                status[name]["eval"] = eval_run(root / name, args, log)
    res = collect_results(root, args.variants, args.thresholds, args.last_rows)
    md, _ = write_results(root, res)
    log(md.read_text())
    if not args.no_figures:
        from parkour.figures import plot_figures

        for p in plot_figures(root, root / "figures"):
            log(f"figure: {p}")
    res["status"] = status
    return res


def ablate_main(argv: list[str]) -> int:
    """Train and evaluate the curriculum variants over seeds; results table and figures."""
    from parkour.config import PRESETS, TrainConfig, expand_shorthands, preset, split_preset

    name, rest = split_preset(argv)
    if name not in PRESETS:
        print(f"error: unknown preset {name!r}; valid presets: {', '.join(PRESETS)}",
              file=sys.stderr)
        return 2
    args, cfg = parse_cli(
        tuple[  # type: ignore[misc]
            Annotated[AblateArgs, tyro.conf.arg(name="")],
            Annotated[TrainConfig, tyro.conf.arg(name="")],
        ],
        default=(AblateArgs(), preset(name)),
        args=expand_shorthands(rest),
        prog="parkour ablate",
        description="Train the curriculum variants (none, dr, rp, dr_rp) over seeds from one "
        "preset (--preset cpu|paper) plus overrides (--total-env-steps, --num-envs, "
        "--unroll-length, --episode-length-s or any --env.* / --ppo.* field), evaluate them and "
        "write ROOT/results.md, results.json and figures/. Finished work is skipped.",
    )
    from parkour.ppo.checkpoint import CheckpointError

    try:
        ablate(cfg, args)
    except (ValueError, FileNotFoundError, CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0
