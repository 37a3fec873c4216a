"""Sim-to-sim evaluation: the exported policy in plain MuJoCo through the deployment loop.

Episodes follow ``BoxClimbEnv`` without randomization: the box at the arena centre (long side
U(1.2, 1.6) m, short side U(0.6, 1.0) m, laid 'width' = long side across the walking direction,
or 'length' = along it), the robot 1.2 m before the box's near face (lateral U(-0.2, 0.2) m) at
z = 0.32 m in q_nom facing waypoint 1; waypoints on the box top centre, 0.6 m past the far face
and 1.0 m further (lateral U(-0.1, 0.1) m). Success: all 3 waypoints within 14 s without a fall
(tilt > 1 rad, trunk < 0.12 m above the terrain under it, trunk/lidar touching the floor) or
trunk/lidar contact with the box.

Two sweeps: box height (each height x orientation; v_t sampled U(0.4, 1.0) m/s unless fixed)
and target speed (each v_t x orientation at one height). Output: ``sim2sim.json`` (config,
tables, every episode) and ``height_sweep.csv`` / ``velocity_sweep.csv`` with the columns of
``parkour.evaluate`` (height_m or v_target_mps, ..., orientation width / length / all, trials,
successes, success_rate, Wilson 95 % ci_low / ci_high, mean_waypoints, fall / box-contact /
timeout rates, mean_duration_s), so the two tables can be put side by side.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from parkour.deploy.controller import Controller, ControllerConfig, ControlParams, Policy
from parkour.deploy.geometry import tilt_angle
from parkour.deploy.interfaces import BoxPose
from parkour.deploy.mujoco_robot import MujocoRobot
from parkour.deploy.observation import NUM_WAYPOINTS, MocapHeightMap, WaypointCommander
from parkour.deploy.pose import SimPoseSource
from parkour.sim import SimConfig

ORIENTATIONS = ("width", "length")


@dataclass(frozen=True)
class EpisodeSetup:
    box: BoxPose
    start_xy: tuple[float, float]
    yaw: float
    waypoints: np.ndarray  # [3, 2]
    v_target: float


@dataclass(frozen=True)
class EpisodeResult:
    success: bool
    waypoints: int
    steps: int
    fell: bool
    box_contact: bool
    timeout: bool
    mean_latency_ms: float


def episode_setup(
    rng: np.random.Generator, height: float, orientation: str, v_target: float | None,
    v_range: tuple[float, float] = (0.4, 1.0),
) -> EpisodeSetup:
    """One episode like ``sample_box`` + ``sample_commands`` with the height forced."""
    if orientation not in ORIENTATIONS:
        raise ValueError(f"orientation must be one of {ORIENTATIONS}, got {orientation!r}")
    long, short = rng.uniform(1.2, 1.6), rng.uniform(0.6, 1.0)
    sx, sy = (long, short) if orientation == "length" else (short, long)
    hx = sx / 2
    start = (-hx - 1.2, rng.uniform(-0.2, 0.2))
    lat = rng.uniform(-0.1, 0.1, 3)
    far = hx + 0.6
    wps = np.stack([[0.0, far, far + 1.0], lat], axis=-1)
    yaw = float(np.arctan2(wps[0, 1] - start[1], wps[0, 0] - start[0]))
    v = float(rng.uniform(*v_range)) if v_target is None else float(v_target)
    return EpisodeSetup(BoxPose((0.0, 0.0), (sx, sy, height)), start, yaw, wps, v)


def run_episode(
    policy: Policy, params: ControlParams, robot: MujocoRobot, setup: EpisodeSetup,
    episode_s: float = 14.0, fall_tilt: float = 1.0, fall_height: float = 0.12,
) -> EpisodeResult:
    """Run one episode to success, failure or the time limit."""
    robot.set_box(setup.box)
    robot.reset(setup.start_xy, setup.yaw)
    hmap = MocapHeightMap(setup.box, params.map_size, params.map_spacing,
                          params.map_relative_to_trunk, params.lidar_offset)
    ctl = Controller(policy, robot, SimPoseSource(robot), hmap,
                     WaypointCommander(setup.waypoints, setup.v_target), params,
                     ControllerConfig(tilt_limit=np.inf))
    n_steps = int(round(episode_s / params.control_dt))
    fell = box_hit = False
    lat: list[float] = []
    steps = 0
    while steps < n_steps:
        steps += 1
        lat.append(ctl.step().latency_s)
        robot.step_time(params.control_dt)
        state = robot.read_state()
        box_hit, floor_hit = robot.body_contacts()
        fell = (tilt_angle(state.gravity) > fall_tilt
                or robot.height_above_terrain() < fall_height or floor_hit)
        ctl.commander.advance(robot.base_pose().position[:2])
        if fell or box_hit or ctl.commander.done:
            break
    # The waypoint check runs right after physics, as in the env. The next Controller.step
    # advances again at the same position; that only matters if two waypoints lay within
    # reach_radius of one spot, which the episode layout rules out.
    done = ctl.commander.done and not (fell or box_hit)
    return EpisodeResult(
        success=bool(done), waypoints=int(min(ctl.commander.index, NUM_WAYPOINTS)),
        steps=steps, fell=bool(fell), box_contact=bool(box_hit),
        timeout=not (done or fell or box_hit), mean_latency_ms=1e3 * float(np.mean(lat)),
    )


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score 95 % interval of k successes in n trials."""
    if n == 0:
        return float("nan"), float("nan")
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return float(lo), float(hi)


def _table_row(trials: list[EpisodeResult], dt: float, **keys: Any) -> dict[str, Any]:
    """The statistics columns of ``parkour.evaluate`` for a list of episodes."""
    n = len(trials)
    k = sum(r.success for r in trials)
    lo, hi = wilson_interval(k, n)
    mean = lambda f: float(np.mean([f(r) for r in trials])) if n else float("nan")
    return {
        **keys, "trials": n, "successes": k, "success_rate": k / n if n else float("nan"),
        "ci_low": lo, "ci_high": hi, "mean_waypoints": mean(lambda r: r.waypoints),
        "fall_rate": mean(lambda r: r.fell), "box_contact_rate": mean(lambda r: r.box_contact),
        "timeout_rate": mean(lambda r: r.timeout), "mean_duration_s": mean(lambda r: r.steps) * dt,
    }


def sim_config(params: ControlParams, mujoco_opts: dict[str, Any] | None = None) -> SimConfig:
    """The training SimConfig for the exported constants (solver options from the sidecar)."""
    o = mujoco_opts or {}
    return SimConfig(
        ctrl_dt=params.control_dt, sim_dt=params.physics_dt, kp=params.kp, kd=params.kd,
        action_scale=params.action_scale, solver_iterations=int(o.get("iterations", 2)),
        ls_iterations=int(o.get("ls_iterations", 6)), cone=o.get("cone", "pyramidal"),
    )


def sweep(
    policy: Policy, params: ControlParams, cells: Sequence[dict[str, Any]], trials: int,
    seed: int, episode_s: float, mujoco_opts: dict[str, Any] | None = None,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Run ``trials`` episodes per cell {height_m, orientation, v_target (None: sampled)};
    returns (table rows, episode records). Episode k of a cell uses seed (seed, cell, k)."""
    robot = MujocoRobot(sim_cfg=sim_config(params, mujoco_opts))
    rows, episodes = [], []
    by_value: dict[tuple, list[EpisodeResult]] = {}
    for ci, cell in enumerate(cells):
        results = []
        for k in range(trials):
            rng = np.random.default_rng([seed, ci, k])
            setup = episode_setup(rng, cell["height_m"], cell["orientation"], cell["v_target"])
            res = run_episode(policy, params, robot, setup, episode_s)
            results.append(res)
            episodes.append({**cell, "trial": k, "v_target": setup.v_target,
                             "box_size": list(setup.box.size), **dataclasses.asdict(res)})
        rows.append(_table_row(results, params.control_dt, **_keys(cell)))
        value = (cell["height_m"], cell["v_target"])
        by_value.setdefault(value, []).extend(results)
        if ci + 1 == len(cells) or (cells[ci + 1]["height_m"], cells[ci + 1]["v_target"]) != value:
            keys = {**_keys(cell), "orientation": "all"}
            rows.append(_table_row(by_value[value], params.control_dt, **keys))
    return rows, episodes


def _keys(cell: dict[str, Any]) -> dict[str, Any]:
    v = cell["v_target"]
    return {"height_m": cell["height_m"], "orientation": cell["orientation"],
            "v_target": "U(0.4,1.0)" if v is None else v}


def write_csv(path: Path, rows: list[dict[str, Any]], columns: Sequence[str]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(columns), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{r[k]:.4g}" if isinstance(r[k], float) else r[k]) for k in columns})


STAT_COLUMNS = ("orientation", "trials", "successes", "success_rate", "ci_low", "ci_high",
                "mean_waypoints", "fall_rate", "box_contact_rate", "timeout_rate",
                "mean_duration_s")
# the column order of ``parkour.evaluate`` (height_sweep.csv / velocity_sweep.csv)
HEIGHT_COLUMNS = ("height_m", "v_target", *STAT_COLUMNS)
VELOCITY_COLUMNS = ("v_target_mps", "height_m", *STAT_COLUMNS)


def _resolve_policy(run: Path):
    """An ONNX file, a directory holding policy.onnx, or a run dir to export first."""
    from parkour.export import ONNX_FILE, export_policy, load_onnx_policy

    if run.is_file():
        return load_onnx_policy(run)
    if (run / ONNX_FILE).is_file():
        return load_onnx_policy(run)
    print(f"{run} holds no {ONNX_FILE}; exporting it first", file=sys.stderr)
    res = export_policy(run)
    return load_onnx_policy(res.onnx_path)


def sim2sim_main(argv: list[str]) -> int:
    """Evaluate an exported policy in plain MuJoCo through the deployment loop."""
    from parkour.export import ExportError

    @dataclasses.dataclass(frozen=True)
    class Args:
        run: tyro.conf.Positional[str]
        """policy.onnx, a directory holding it, or a run directory (exported first)."""
        out: str | None = None
        """Output directory (default: RUN's directory / sim2sim)."""
        heights: tuple[float, ...] = (0.05, 0.15, 0.25, 0.35, 0.45)
        """Box heights (m) of the height sweep."""
        velocities: tuple[float, ...] = (0.4, 0.5, 0.6, 0.7, 0.8)
        """Target speeds (m/s) of the velocity sweep."""
        velocity_height: float = 0.275
        """Box height (m) of the velocity sweep."""
        orientations: tuple[str, ...] = ORIENTATIONS
        """Box orientations ('width', 'length')."""
        v_target: float | None = None
        """Fixed target speed of the height sweep (default: U(0.4, 1.0) per episode)."""
        trials: int = 3
        """Episodes per cell."""
        seed: int = 0
        episode_s: float = 14.0
        """Time limit of an episode (s)."""
        no_height_sweep: bool = False
        no_velocity_sweep: bool = False

    a = tyro.cli(Args, args=argv, prog="parkour sim2sim",
                 description="Box-height and target-speed sweeps in plain MuJoCo.")
    bad = [o for o in a.orientations if o not in ORIENTATIONS]
    if bad or a.trials < 1 or a.episode_s <= 0 or any(h <= 0 for h in a.heights):
        print(f"error: need orientations in {ORIENTATIONS} (got {list(a.orientations)}), "
              "trials >= 1, episode_s > 0 and heights > 0", file=sys.stderr)
        return 2
    run = Path(a.run)
    if not run.exists():
        print(f"error: {run} does not exist", file=sys.stderr)
        return 2
    try:
        policy = _resolve_policy(run)
        params = ControlParams.from_sidecar(policy.meta)
    except (ExportError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = Path(a.out) if a.out else (run.parent if run.is_file() else run) / "sim2sim"
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    doc: dict[str, Any] = {"policy": str(policy.path), "config": dataclasses.asdict(a)}
    opts = (policy.robot or {}).get("mujoco")
    if not a.no_height_sweep:
        cells = [{"height_m": h, "orientation": o, "v_target": a.v_target}
                 for h in a.heights for o in a.orientations]
        rows, eps = sweep(policy, params, cells, a.trials, a.seed, a.episode_s, opts)
        write_csv(out / "height_sweep.csv", rows, HEIGHT_COLUMNS)
        doc["height_sweep"], doc["height_episodes"] = rows, eps
        _print_table("box height sweep", rows, HEIGHT_COLUMNS)
    if not a.no_velocity_sweep:
        cells = [{"height_m": a.velocity_height, "orientation": o, "v_target": v}
                 for v in a.velocities for o in a.orientations]
        rows, eps = sweep(policy, params, cells, a.trials, a.seed + 1, a.episode_s, opts)
        for r in rows:
            r["v_target_mps"] = r.pop("v_target")
        write_csv(out / "velocity_sweep.csv", rows, VELOCITY_COLUMNS)
        doc["velocity_sweep"], doc["velocity_episodes"] = rows, eps
        _print_table("target speed sweep", rows, VELOCITY_COLUMNS)
    doc["wall_s"] = time.perf_counter() - t0
    (out / "sim2sim.json").write_text(json.dumps(doc, indent=1, default=float) + "\n")
    print(f"results: {out} ({doc['wall_s']:.1f} s)")
    return 0


def _print_table(title: str, rows: list[dict[str, Any]], columns: Sequence[str]) -> None:
    print(f"\n{title}")
    print("  ".join(f"{c:>12s}" for c in columns))
    for r in rows:
        print("  ".join(f"{r[c]:>12.3g}" if isinstance(r[c], float) else f"{r[c]!s:>12s}"
                        for c in columns))
