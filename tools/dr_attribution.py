"""Which Table V term makes a policy fail at full randomization: the protocol's evaluation
(``parkour eval`` at DR scale 1) with one group of terms at a time set to its level-0 value
(a range at its midpoint, a factor at the nominal, no delay / pushes), everything else at full
range. Prints a markdown table (success and fall share per height, and the change in success
against full DR) and writes it as JSON.

    python tools/dr_attribution.py RUN [--heights 0.025 0.1 0.15 0.2] [--trials 100]
                                       [--seed 0] [--out FILE.json] [--rows full ...]
                                       [--motor-strength run|per-joint|per-robot]

Rows: ``full`` (the protocol), ``none`` (DR scale 0: every group at level 0), then one row per
group of :data:`GROUPS` at level 0 with the rest at full range, and ``other motor-strength
reading`` (full DR with Table V's motor-strength range drawn per robot where the base draws it
per joint, or the other way round; Table V does not say which). ``--rows`` keeps a subset;
``--motor-strength`` sets the base's reading (default: the run's), so ``--rows full
--motor-strength per-robot`` is the protocol's height sweep under the other reading.
The same seed gives every row the same box heights, orientations, v_t draws and reset keys,
so the rows differ only in the physics drawn (a leave-one-group-out attribution; interactions
between groups are not split).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

GROUPS: dict[str, tuple[str, ...]] = {
    "action delay": ("delay_probability",),
    "motor strength": ("motor_strength",),
    "PD gains": ("kp_factor", "kd_factor"),
    "asymmetry, joint offset": ("asymmetry", "joint_offset"),
    "trunk mass, COM": ("trunk_mass_delta", "com_offset"),
    "foot radius": ("foot_radius",),
    "joint damping, armature, friction loss": ("joint_damping", "joint_armature",
                                               "joint_frictionloss"),
    "contact friction": ("friction_tangential", "friction_torsional", "friction_rolling"),
    "contact softness": ("solref_timeconst", "solref_dampratio", "impratio"),
    "gravity": ("gravity_xy", "gravity_z"),
    "trunk / lidar collision size": ("trunk_radius", "trunk_half_length", "lidar_radius"),
    "pushes": ("push_enabled",),
    "initial state": ("init_joint_pos_noise", "init_joint_pos_offset", "init_joint_vel",
                      "init_lin_vel", "init_ang_vel", "init_roll", "init_pitch", "init_yaw"),
}
"""Table V's terms, grouped by what they act on (every ``DRConfig`` range / factor is in one)."""

OTHER_READING = "other motor-strength reading"
"""The row with the motor-strength range drawn per robot instead of per joint (or back)."""

ROWS: tuple[str, ...] = ("full", "none", *GROUPS, OTHER_READING)
"""Every row the tool can compute, in its order."""


def level_zero(dr: Any, names: tuple[str, ...]) -> Any:
    """``dr`` with each named term at its curriculum-level-0 value: a Range at [mid, mid], a
    Factor at f = 0, ``delay_probability`` 0, ``push_enabled`` False."""
    from parkour.task.dr_config import Factor, Range

    kw: dict[str, Any] = {}
    for name in names:
        value = getattr(dr, name)
        if isinstance(value, Range):
            kw[name] = Range(value.mid, value.mid)
        elif isinstance(value, Factor):
            kw[name] = Factor(0.0)
        elif name == "delay_probability":
            kw[name] = 0.0
        elif name == "push_enabled":
            kw[name] = False
        else:
            raise ValueError(f"DR term {name!r} has no level-0 rule here")
    return dataclasses.replace(dr, **kw)


def _summary(rec: dict, grid: Any, heights: list[float], dt: float) -> list[dict[str, Any]]:
    from parkour.evaluation.tables import sweep_rows

    rows = sweep_rows(rec, grid, heights, "height_m", dt)
    return [{"height_m": r["height_m"], "success": r["success_rate"], "fall": r["fall_rate"]}
            for r in rows if r["orientation"] == "all"]


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run")
    ap.add_argument("--heights", type=float, nargs="+", default=[0.025, 0.1, 0.15, 0.2])
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch-size", type=int, default=200)
    ap.add_argument("--out", default=None)
    ap.add_argument("--rows", nargs="+", default=None, choices=ROWS, metavar="ROW",
                    help=f"rows to compute (default: all): {', '.join(ROWS)}")
    ap.add_argument("--motor-strength", choices=("run", "per-joint", "per-robot"),
                    default="run", help="the base's motor-strength reading (default: the run's)")
    args = ap.parse_args(argv)

    import jax

    from parkour.common import runs
    from parkour.evaluation.policies import trained_policy
    from parkour.evaluation.protocol import eval_env_config, height_trials
    from parkour.evaluation.trials import run_trials
    from parkour.task.env import BoxClimbEnv
    from parkour.training.config import load_env_config

    base = load_env_config(runs.run_dir_of(args.run))
    if args.motor_strength != "run":
        per_joint = args.motor_strength == "per-joint"
        base = dataclasses.replace(
            base, dr=dataclasses.replace(base.dr, motor_strength_per_joint=per_joint))
    known = {f.name for f in dataclasses.fields(base.dr)}
    for names in GROUPS.values():
        missing = sorted(set(names) - known)
        if missing:
            print(f"error: DR terms {missing} are not DRConfig fields", file=sys.stderr)
            return 2
    policy = trained_policy(args.run)
    c = base.commands
    grid = height_trials(args.heights, args.trials, None, (c.v_min, c.v_max), args.seed)
    key = jax.random.fold_in(jax.random.PRNGKey(args.seed), 0)  # parkour eval's height key
    cases: list[tuple[str, Any, float]] = [("full", base.dr, 1.0), ("none", base.dr, 0.0)]
    cases += [(group, level_zero(base.dr, names), 1.0) for group, names in GROUPS.items()]
    cases.append((OTHER_READING, dataclasses.replace(
        base.dr, motor_strength_per_joint=not base.dr.motor_strength_per_joint), 1.0))
    cases = [c for c in cases if args.rows is None or c[0] in args.rows]
    results: dict[str, list[dict[str, Any]]] = {}
    for name, dr, scale in cases:
        env = BoxClimbEnv(eval_env_config(dataclasses.replace(base, dr=dr), None, scale))
        rec = run_trials(env, policy, grid, key, min(args.batch_size, len(grid)))
        results[name] = _summary(rec, grid, args.heights, env.dt)
        print(f"{name}: " + ", ".join(f"{r['height_m']:g} m {r['success']:.2f}"
                                      for r in results[name]), file=sys.stderr, flush=True)

    full = {r["height_m"]: r["success"] for r in results.get("full", [])}  # nan without it
    head = " | ".join(f"{h:g} m success (fall)" for h in args.heights)
    lines = [f"| DR at level 0 | {head} | mean change in success |",
             "| --- |" + " --- |" * (len(args.heights) + 1)]
    for name, rows in results.items():
        cells = " | ".join(f"{r['success']:.2f} ({r['fall']:.2f})" for r in rows)
        delta = (sum(r["success"] - full[r["height_m"]] for r in rows) / len(rows)
                 if full else float("nan"))
        label = {"full": "nothing (full Table V DR)", "none": "everything (DR scale 0)"}.get(
            name, name)
        lines.append(f"| {label} | {cells} | {delta:+.2f} |")
    print("\n".join(lines))
    if args.out:
        doc = {"run": args.run, "heights_m": args.heights, "trials": args.trials,
               "seed": args.seed,
               "motor_strength_per_joint": base.dr.motor_strength_per_joint,
               "groups": {k: list(v) for k, v in GROUPS.items()},
               "results": results}
        Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
