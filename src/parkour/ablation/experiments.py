"""``parkour ablate``: the paper's ablation (section IV-A, Fig. 5) over curriculum variants.

For every variant in {none, dr, rp, dr_rp} and seed 0 .. K-1 (sequentially) a run is trained
under ``ROOT/<variant>-s<seed>/`` (ROOT: ``--runs-dir``, default ``runs/ablate``) from one
preset plus overrides, then evaluated
(:mod:`parkour.evaluation.evaluate`, a small trial count by default so it fits a CPU), and the
results are
written to ``ROOT/results.md`` / ``ROOT/results.json`` with the figures under ``ROOT/figures/``.

Resumable: a run whose directory holds ``policy.npz`` and whose ``metrics.jsonl`` reached the
budget (its iteration count) is skipped; a run with a checkpoint continues with
``train(..., resume=True)``; a partial run directory (neither ``policy.npz`` nor a checkpoint)
is deleted and starts over (logged). Finished work is never deleted: a run with ``policy.npz``
trained to a smaller budget and without a checkpoint stops ``ablate`` with an error. An
evaluation is skipped when its files exist and were written with the same settings for the same
number of trained env steps. ``--table-only`` trains and evaluates nothing and tabulates the runs
already trained (an ablation in progress), naming the others.

The numbers and the table come from :mod:`parkour.ablation.results`.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from parkour.ablation.results import collect_results, run_name, write_results
from parkour.common import distributed
from parkour.common import runs as run_files
from parkour.task.config import VARIANTS, get_variant


# ------------------------------------------------------------------------------------------------
# Training and evaluating the runs
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AblateArgs:
    """``parkour ablate`` settings (besides the training config)."""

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
    eval_reached_dr: bool = True
    """Also evaluate the height sweep at the DR scale each run reached (the mean
    ``env/dr_scale`` of its last ``--last-rows`` rows) into ``RUN/eval/dr-reached/``, for the
    variants whose DR follows the curriculum (dr, dr_rp; for none / rp it is the full range,
    the protocol's evaluation)."""
    eval_batch_size: int = 1000
    """Envs per compiled evaluation batch."""
    eval_seed: int = 0
    """Seed of the evaluations."""
    no_eval: bool = False
    """Skip the evaluations."""
    table_only: bool = False
    """Train and evaluate nothing: write the table and figures from the runs of --variants x
    --seeds already trained to the budget; each other run is named in one line and left out
    (the state of an ablation in progress, e.g. runs another process is still training)."""
    no_figures: bool = False
    """Skip the figures."""
    no_progress: bool = False
    """Hide the training progress bars."""
    jobs: int = 1
    """Trainings at once, each in its own process pinned to its own share of the cores this
    process may use (JAX and MuJoCo thread pools follow the pinning); a progress line shows
    runs done / running / left and an ETA. 1: one run after another in this process. On the
    2-core machine 2 jobs give 2.09x the env steps per hour of one run at the ``climb`` preset
    (``benchmarks/jobs_pinning.py``, docs/results.md)."""

    def __post_init__(self) -> None:
        """Every setting checked on construction, so before any training (one ValueError naming
        the flag)."""
        if not self.variants:
            raise ValueError("--variants: give at least one variant")
        for v in self.variants:
            get_variant(v)
        if len(set(self.variants)) != len(self.variants):
            raise ValueError(f"--variants: {' '.join(self.variants)} names a variant twice")
        for flag, value in (("--seeds", self.seeds), ("--jobs", self.jobs),
                            ("--last-rows", self.last_rows), ("--eval-trials", self.eval_trials),
                            ("--eval-heights", self.eval_heights),
                            ("--eval-batch-size", self.eval_batch_size)):
            if value < 1:
                raise ValueError(f"{flag} must be >= 1, got {value}")
        for flag, value in (("--first-seed", self.first_seed), ("--eval-seed", self.eval_seed)):
            if value < 0:
                raise ValueError(f"{flag} must be >= 0, got {value}")
        for t in self.thresholds:
            if not 0.0 < t <= 1.0:  # also refuses nan
                raise ValueError(f"--thresholds: each beta threshold must lie in (0, 1], got {t}")


def run_config(base: Any, root: str | Path, variant: str, seed: int) -> Any:
    """``base`` (a TrainConfig) for one variant / seed under ``root``."""
    cur = dataclasses.replace(base.env.curriculum, variant=variant)
    return dataclasses.replace(
        base, env=dataclasses.replace(base.env, curriculum=cur),
        ppo=dataclasses.replace(base.ppo, seed=seed), run_name=run_name(variant, seed),
        runs_dir=str(root),
    )


STATUSES = ("new", "done", "resume", "finished", "restart")
"""What :func:`run_status` can answer."""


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
    has_policy = (run_dir / run_files.POLICY_FILE).is_file()
    if has_policy and trained_iterations(run_dir) >= num_iterations:
        return "done"
    if latest_checkpoint(run_dir / run_files.CHECKPOINT_DIR) is not None:
        return "resume"
    return "finished" if has_policy else "restart"


def is_trained(cfg: Any) -> bool:
    """The run of ``cfg`` reached its budget (:func:`run_status` 'done')."""
    from parkour.training.run import run_dir_for

    return run_status(run_dir_for(cfg), cfg.ppo.num_iterations) == "done"


def trained_iterations(run_dir: Path) -> int:
    """The last ``iteration`` in ``metrics.jsonl`` (0 without rows)."""
    return max((int(r.get("iteration", 0)) for r in run_files.read_metrics_or_empty(run_dir)),
               default=0)


def train_run(cfg: Any, progress: bool, log: Callable[[str], None]) -> str:
    """Train (or resume, or skip) one run; returns its status before this call.

    Finished work is never deleted: a run with policy.npz trained to a smaller budget and
    without a checkpoint is a ValueError; only a partial run (no policy.npz, no checkpoint) is
    deleted and started over, and that is logged.
    """
    from parkour.training.run import run_dir_for, train_from_config

    run_dir = run_dir_for(cfg)
    budget = cfg.ppo.num_iterations
    # with several processes, process 0's reading (the others may look after it began writing)
    status = STATUSES[distributed.main_value(STATUSES.index(run_status(run_dir, budget)))]
    if status == "done":
        log(f"skipped {run_dir}: trained ({budget} iterations)")
        return status
    if status == "finished":
        raise ValueError(
            f"{run_dir} holds a finished policy (policy.npz, {trained_iterations(run_dir)} "
            f"iterations) trained to a smaller budget than {budget} iterations and no "
            "checkpoint to resume from; refusing to delete it: move it away, use another "
            "--runs-dir, or train with a checkpoint (--ppo.checkpoint-every) to extend runs"
        )
    if status == "restart":
        log(f"restarting {run_dir}: a partial run without policy.npz or a checkpoint "
            "(its files are deleted)")
    else:
        log(f"{'resuming' if status == 'resume' else 'training'} {run_dir}")
    train_from_config(
        cfg, resume=status == "resume", overwrite=status == "restart", progress=progress
    )
    distributed.barrier("parkour ablate: run written")  # every process may read it now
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


def eval_run(run_dir: Path, args: AblateArgs, log: Callable[[str], None],
             dr_scale: float | None = None) -> str:
    """Evaluate one run unless its files are current; returns 'skipped' or 'evaluated'.
    Without ``dr_scale``: the protocol's sweeps (full DR) into ``RUN/eval/``; with it: the
    height sweep alone at that DR scale into ``RUN/eval/dr-reached/``."""
    from parkour.evaluation.evaluate import EvalConfig, evaluate
    from parkour.evaluation.protocol import height_grid

    sub = None if dr_scale is None else run_files.REACHED_DR_DIR
    velocity = args.eval_velocity and dr_scale is None
    files = [run_files.sweep_file(run_dir, run_files.HEIGHT_SWEEP, sub)]
    if velocity:
        files.append(run_files.sweep_file(run_dir, run_files.VELOCITY_SWEEP))
    cfg = EvalConfig(run=str(run_dir), trials=args.eval_trials, heights=args.eval_heights,
                     sweeps="both" if velocity else "height", batch_size=args.eval_batch_size,
                     seed=args.eval_seed, dr_scale=dr_scale,
                     out=None if sub is None else str(files[0].parent))
    want = {"trials": cfg.trials, "seed": cfg.seed, "policy": "trained",
            "dr_scale": 1.0 if dr_scale is None else dr_scale,
            "env_steps_trained": run_files.trained_env_steps(run_dir)}
    at = "" if dr_scale is None else f" at DR scale {dr_scale:g}"
    heights_ok = _eval_current(files[0], {"heights_m": height_grid(cfg.heights)})
    current = heights_ok and all(_eval_current(f, want) for f in files)
    # Several processes: each evaluates (the same numbers; process 0 alone writes), so all stay
    # at the same point of the ablation; the skip decision is process 0's.
    if distributed.main_value(int(current)):
        log(f"skipped eval of {run_dir}{at}: current")
        return "skipped"
    reached = "" if dr_scale is None else f" at its reached DR scale {dr_scale:g}"
    log(f"evaluating {run_dir}{reached} ({cfg.trials} trials per grid point)")
    evaluate(cfg, log=log)
    return "evaluated"


def reached_dr_scale(run_dir: Path, last_rows: int) -> float | None:
    """Mean ``env/dr_scale`` over the last ``last_rows`` metrics rows (3 decimals); None
    without rows."""
    vals = [float(r["env/dr_scale"]) for r in run_files.read_metrics_or_empty(run_dir)
            if r.get("env/dr_scale") is not None][-max(1, last_rows):]
    return round(sum(vals) / len(vals), 3) if vals else None


def eval_reached_run(run_dir: Path, variant: str, args: AblateArgs,
                     log: Callable[[str], None]) -> str:
    """:func:`eval_run` at the DR scale the run reached (:func:`reached_dr_scale`); 'n/a' for
    a variant at full DR."""
    scale = reached_dr_scale(run_dir, args.last_rows)
    if not get_variant(variant).scales_dr or scale is None:
        return "n/a"
    return eval_run(run_dir, args, log, dr_scale=scale)


def ablate(base: Any, args: AblateArgs, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Train, evaluate and summarise every variant / seed under ``base.runs_dir`` (the
    ablation's root: nothing is written outside it); returns the results dict with a
    ``status`` entry ``{run name: {"train": ..., "eval": ...}}``."""
    root = Path(base.runs_dir)
    status: dict[str, dict[str, str]] = {}
    cfgs = {run_name(v, seed): run_config(base, root, v, seed) for v in args.variants
            for seed in range(args.first_seed, args.first_seed + args.seeds)}
    if args.table_only:  # process 0 reads the runs and writes the table
        return (report(root, args, list(cfgs), table_only_runs(root, cfgs, log), log)
                if distributed.is_main() else {})
    if args.jobs > 1:  # train everything first, N at a time, then evaluate in this process
        from parkour.ablation.parallel import train_parallel

        trained = train_parallel(list(cfgs.values()), args.jobs, train_run, is_trained, log)
        status = {name: {"train": trained.get(name, "?")} for name in cfgs}
    for name, cfg in cfgs.items():
        if args.jobs == 1:
            status[name] = {"train": train_run(cfg, not args.no_progress, log)}
        if not args.no_eval:
            status[name]["eval"] = eval_run(root / name, args, log)
            if args.eval_reached_dr:
                status[name]["eval_reached_dr"] = eval_reached_run(
                    root / name, cfg.env.curriculum.variant, args, log)
    if not distributed.is_main():  # process 0 writes the results and figures
        return {"status": status}
    res = report(root, args, list(cfgs), set(cfgs), log)
    res["status"] = status
    return res


def table_only_runs(root: Path, cfgs: dict[str, Any], log: Callable[[str], None]) -> set[str]:
    """The names of ``cfgs`` whose runs are trained to their budget (``--table-only``); each
    other one is logged as left out."""
    done = set()
    for name, cfg in cfgs.items():
        state = run_status(root / name, cfg.ppo.num_iterations)
        if state == "done":
            done.add(name)
        else:
            log(f"left out {root / name}: not trained to the budget ({state})")
    return done


def report(root: Path, args: AblateArgs, wanted: list[str], names: set[str],
           log: Callable[[str], None]) -> dict[str, Any]:
    """Write ``root``'s results.md / results.json (and the figures) for the runs ``names`` of
    the call's runs ``wanted`` (the others named as left out); the results dict."""
    res = collect_results(root, args.variants, args.thresholds, args.last_rows, names)
    res["left_out"] = [n for n in wanted if n not in names]
    md, _ = write_results(root, res)
    log(md.read_text())
    if not args.no_figures:
        from parkour.figures.ablation import plot_figures

        for p in plot_figures(root, root / "figures", names):
            log(f"figure: {p}")
    return res
