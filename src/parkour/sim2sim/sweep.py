"""Sim-to-sim evaluation: the exported policy in plain MuJoCo through the deployment loop.

Episodes follow ``BoxClimbEnv`` without randomization, laid out from the run's
``TerrainConfig`` / ``CommandConfig`` (the dataclass defaults when the policy has no run
directory): the box at the arena centre (long side U(long_side), default U(1.2, 1.6) m, short
side U(short_side), default U(0.6, 1.0) m, laid 'width' = long side across the walking direction,
or 'length' = along it), the robot start_gap (1.2 m) before the box's near face (lateral
U(+-start_lateral), 0.2 m) at z = 0.32 m in q_nom facing waypoint 1; waypoints on the box top
centre, beyond_box (0.6 m) past the far face and final_gap (1.0 m) further (lateral
U(+-waypoint_lateral), 0.1 m), each reached within reach_radius (0.25 m). Success: all 3
waypoints within 14 s without a fall (tilt > 1 rad, trunk < 0.12 m above the lowest terrain
under it, trunk/lidar touching the floor) or trunk/lidar contact with the box.

Two sweeps: box height (each height x orientation; v_t sampled U(0.4, 1.0) m/s unless fixed)
and target speed (each v_t x orientation at one height). Output: ``sim2sim.json`` (config,
tables, every episode) and ``height_sweep.{json,csv}`` / ``velocity_sweep.{json,csv}``
written by ``parkour.evaluation.tables.write_sweep`` with the columns of
``parkour.evaluation.evaluate`` (height_m or
v_target_mps, ..., orientation width / length / all, trials, successes, success_rate, Wilson
95 % ci_low / ci_high, mean_waypoints, fall / box-contact / timeout rates, mean_duration_s), so
the two tables can be put side by side.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import tyro

from parkour.common import runs as run_files
from parkour.common.spec import NUM_WAYPOINTS
from parkour.deploy.controller import (
    Controller,
    ControllerConfig,
    ControlParams,
    Policy,
    StepRecord,
)
from parkour.deploy.geometry import tilt_angle
from parkour.deploy.interfaces import BoxPose, PoseSource
from parkour.deploy.monitor import SafetyConfig, SafetyMonitor
from parkour.deploy.observation import MocapHeightMap, WaypointCommander
from parkour.evaluation.protocol import ORIENTATIONS, VELOCITIES_MPS, VELOCITY_SWEEP_HEIGHT_M
from parkour.evaluation.tables import HEIGHT_COLUMNS, VELOCITY_COLUMNS, write_sweep
from parkour.evaluation.tables import summarize_arrays as summarize
from parkour.physics.config import SimConfig, TerrainConfig
from parkour.sim2sim.mocap import FaultyPoseSource, MocapFaults
from parkour.sim2sim.randomize import EpisodeDR
from parkour.sim2sim.robot import MujocoRobot, SimPoseSource
from parkour.task.config import CommandConfig, EnvConfig
from parkour.task.dr_config import DRConfig
from parkour.task.randomization import nominal_from_model

if TYPE_CHECKING:
    from parkour.export.loader import OnnxPolicy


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
    stop_reason: str = ""  # the controller's stop (e.g. a mocap pose too old), "" if none
    hold_steps: int = 0  # control steps that held the last target (a short mocap loss)


def episode_setup(
    rng: np.random.Generator, height: float, orientation: str, v_target: float | None,
    v_range: tuple[float, float] | None = None, terrain: TerrainConfig | None = None,
    commands: CommandConfig | None = None,
) -> EpisodeSetup:
    """One episode like ``sample_box`` + ``sample_commands`` with the height forced: box sides
    from ``terrain`` (long_side, short_side), start and waypoints from ``commands`` (start_gap,
    start_lateral, beyond_box, final_gap, waypoint_lateral), v_t ~ U(v_range) (default
    (commands.v_min, commands.v_max)) unless fixed. Defaults: the dataclass defaults."""
    if orientation not in ORIENTATIONS:
        raise ValueError(f"orientation must be one of {ORIENTATIONS}, got {orientation!r}")
    t = terrain or TerrainConfig()
    c = commands or CommandConfig()
    long, short = rng.uniform(*t.long_side), rng.uniform(*t.short_side)
    sx, sy = (long, short) if orientation == "length" else (short, long)
    hx = sx / 2
    start = (-hx - c.start_gap, rng.uniform(-c.start_lateral, c.start_lateral))
    lat = rng.uniform(-c.waypoint_lateral, c.waypoint_lateral, NUM_WAYPOINTS)
    far = hx + c.beyond_box
    wps = np.stack([[0.0, far, far + c.final_gap], lat], axis=-1)
    yaw = float(np.arctan2(wps[0, 1] - start[1], wps[0, 0] - start[0]))
    lo, hi = (c.v_min, c.v_max) if v_range is None else v_range
    v = float(rng.uniform(lo, hi)) if v_target is None else float(v_target)
    return EpisodeSetup(BoxPose((0.0, 0.0), (sx, sy, height)), start, yaw, wps, v)


def failure_events(robot: MujocoRobot, fall_tilt: float = EnvConfig.fall_tilt,
                   fall_height: float = EnvConfig.fall_height) -> tuple[bool, bool]:
    """(fell, box contact) of the robot's current state, the env's criteria: a fall is tilt >
    ``fall_tilt`` rad, the trunk < ``fall_height`` m above the lowest terrain under the trunk
    (the default ``EnvConfig.fall_reference = 'footprint'``), or trunk/lidar on the floor; box
    contact is trunk/lidar touching the box."""
    box_hit, floor_hit = robot.body_contacts()
    gravity = robot.read_state().gravity
    assert gravity is not None  # MujocoRobot reads the projected gravity from the model
    fell = (tilt_angle(gravity) > fall_tilt
            or robot.height_above_footprint() < fall_height or floor_hit)
    return bool(fell), bool(box_hit)


def start_episode(policy: Policy, params: ControlParams, robot: MujocoRobot,
                  setup: EpisodeSetup, reach_radius: float = CommandConfig.reach_radius,
                  controller: ControllerConfig | None = None,
                  pose_source: PoseSource | None = None,
                  monitor: SafetyMonitor | None = None) -> Controller:
    """Lay the episode out on ``robot`` (box, start pose) and wire the controller to it: the
    ground-truth pose (or ``pose_source``, e.g. a :class:`FaultyPoseSource` over it), the
    motion-capture height map of the known box, the waypoints; with ``monitor``, the pose
    rules and responses of ``parkour deploy`` on the simulator's clock."""
    robot.set_box(setup.box)
    robot.reset(setup.start_xy, setup.yaw)
    hmap = MocapHeightMap(setup.box, params.map_size, params.map_spacing,
                          params.map_relative_to_trunk, params.lidar_offset)
    return Controller(policy, robot, pose_source or SimPoseSource(robot), hmap,
                      WaypointCommander(setup.waypoints, setup.v_target, reach_radius), params,
                      controller or ControllerConfig(), monitor=monitor,
                      clock=lambda: float(robot.data.time))


def control_step(ctl: Controller, robot: MujocoRobot, step: int,
                 fall_tilt: float = EnvConfig.fall_tilt,
                 fall_height: float = EnvConfig.fall_height) -> tuple[StepRecord, bool, bool]:
    """The robot-side rollout primitive (``parkour sim2sim`` and ``parkour play``): control step
    ``step`` (1-based) of an episode: the controller acts, the physics runs one control period,
    a Table V push lands (only with ``--dr-scale``), then the waypoint check and the end
    criteria on the new state, as in the env. Returns (the controller's record, fell, box
    contact)."""
    record = ctl.step()
    dt = ctl.params.control_dt
    robot.step_time(dt)
    robot.push(step, dt)
    fell, box_hit = failure_events(robot, fall_tilt, fall_height)
    ctl.commander.advance(robot.base_pose().position[:2])
    return record, fell, box_hit


def run_episode(
    policy: Policy, params: ControlParams, robot: MujocoRobot, setup: EpisodeSetup,
    episode_s: float = EnvConfig.episode_length_s, fall_tilt: float = EnvConfig.fall_tilt,
    fall_height: float = EnvConfig.fall_height,
    reach_radius: float = CommandConfig.reach_radius, faults: MocapFaults | None = None,
    fault_rng: np.random.Generator | None = None, safety: SafetyConfig | None = None,
) -> EpisodeResult:
    """Run one episode to success, failure or the time limit (the controller's tilt stop off:
    a fall ends the episode here); with ``faults``, the controller reads the trunk pose through
    a :class:`FaultyPoseSource` (its draws from ``fault_rng``) and answers it with the rules of
    ``parkour deploy`` (a :class:`SafetyMonitor` of ``safety``: a short loss holds the last
    target, a long one damps)."""
    source = monitor = None
    if faults is not None and faults.any:
        source = FaultyPoseSource(SimPoseSource(robot), faults,
                                  fault_rng or np.random.default_rng(0))
        monitor = SafetyMonitor(safety or SafetyConfig())
    ctl = start_episode(policy, params, robot, setup, reach_radius,
                        ControllerConfig(tilt_limit=np.inf), source, monitor)
    n_steps = int(round(episode_s / params.control_dt))
    fell = box_hit = False
    lat: list[float] = []
    steps = holds = 0
    while steps < n_steps:
        steps += 1
        record, fell, box_hit = control_step(ctl, robot, steps, fall_tilt, fall_height)
        lat.append(record.latency_s)
        holds += record.held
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
        stop_reason=ctl.stop_reason, hold_steps=holds,
    )


def _table_row(trials: list[EpisodeResult], dt: float, **keys: Any) -> dict[str, Any]:
    """The statistics columns of ``parkour.evaluation.evaluate``
    (``parkour.evaluation.tables.summarize_arrays``)."""
    col = lambda f: np.array([f(r) for r in trials], np.float64)
    return {**keys, **summarize(col(lambda r: r.success), col(lambda r: r.waypoints),
                                col(lambda r: r.fell), col(lambda r: r.box_contact),
                                col(lambda r: r.timeout), col(lambda r: r.steps), dt)}


def sim_config(params: ControlParams, mujoco_opts: dict[str, Any] | None = None) -> SimConfig:
    """The training SimConfig for the exported constants (solver options from the sidecar)."""
    o = mujoco_opts or {}
    return SimConfig(
        ctrl_dt=params.control_dt, sim_dt=params.physics_dt, kp=params.kp, kd=params.kd,
        action_scale=params.action_scale, solver_iterations=int(o.get("iterations", 2)),
        ls_iterations=int(o.get("ls_iterations", 6)), cone=o.get("cone", "pyramidal"),
    )


@dataclass(frozen=True)
class Layout:
    """The episode layout configs: box sides (terrain), waypoints / speeds (commands) and the
    Table V ranges (dr) of the run."""

    terrain: TerrainConfig = dataclasses.field(default_factory=TerrainConfig)
    commands: CommandConfig = dataclasses.field(default_factory=CommandConfig)
    dr: DRConfig = dataclasses.field(default_factory=DRConfig)


def layout_of(run: Path) -> Layout:
    """The run's terrain and command configs when ``run`` is (or sits in) a ``parkour train``
    run directory, else the defaults."""
    from parkour.training.config import load_env_config

    for cand in (run, run.parent) if run.is_file() else (run,):
        try:
            env = load_env_config(run_files.run_dir_of(cand))
        except (FileNotFoundError, ValueError):
            continue
        return Layout(env.terrain, env.commands, env.dr)
    return Layout()


def sweep(
    policy: Policy, params: ControlParams, cells: Sequence[dict[str, Any]], trials: int,
    seed: int, episode_s: float, mujoco_opts: dict[str, Any] | None = None,
    layout: Layout | None = None, dr_scale: float = 0.0, faults: MocapFaults | None = None,
    safety: SafetyConfig | None = None,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Run ``trials`` episodes per cell {height_m, orientation, v_target (None: sampled)};
    returns (table rows, episode records). Episode k of a cell uses seed (seed, cell, k) for
    its layout, (seed, cell, k, 1) for its Table V sample at scale ``dr_scale`` (0: the
    nominal robot) and (seed, cell, k, 2) for its mocap faults."""
    lay = layout or Layout()
    robot = MujocoRobot(sim_cfg=sim_config(params, mujoco_opts), terrain_cfg=lay.terrain,
                        torque_limits=params.torque_limits)
    nominal = nominal_from_model(robot.model, robot.ids, params.control_dt)
    rows, episodes = [], []
    by_value: dict[tuple, list[EpisodeResult]] = {}
    for ci, cell in enumerate(cells):
        results = []
        for k in range(trials):
            rng = np.random.default_rng([seed, ci, k])
            setup = episode_setup(rng, cell["height_m"], cell["orientation"], cell["v_target"],
                                  terrain=lay.terrain, commands=lay.commands)
            robot.randomize(EpisodeDR.draw(np.random.default_rng([seed, ci, k, 1]), lay.dr,
                                           nominal, dr_scale) if dr_scale > 0 else None)
            res = run_episode(policy, params, robot, setup, episode_s,
                              reach_radius=lay.commands.reach_radius, faults=faults,
                              fault_rng=np.random.default_rng([seed, ci, k, 2]), safety=safety)
            results.append(res)
            episodes.append({**cell, "trial": k, "v_target": setup.v_target,
                             "box_size": list(setup.box.size), **dataclasses.asdict(res)})
        rows.append(_table_row(results, params.control_dt, **_keys(cell, lay.commands)))
        value = (cell["height_m"], cell["v_target"])
        by_value.setdefault(value, []).extend(results)
        if ci + 1 == len(cells) or (cells[ci + 1]["height_m"], cells[ci + 1]["v_target"]) != value:
            keys = {**_keys(cell, lay.commands), "orientation": "all"}
            rows.append(_table_row(by_value[value], params.control_dt, **keys))
    return rows, episodes


def _keys(cell: dict[str, Any], commands: CommandConfig) -> dict[str, Any]:
    v = cell["v_target"]
    sampled = f"U({commands.v_min},{commands.v_max})"  # as parkour.evaluation.evaluate writes it
    return {"height_m": cell["height_m"], "orientation": cell["orientation"],
            "v_target": sampled if v is None else v}


def _resolve_policy(run: Path) -> OnnxPolicy:
    """An ONNX file, a directory holding policy.onnx, or a run dir to export first."""
    from parkour.export import ONNX_FILE, export_policy, load_onnx_policy

    if run.is_file():
        return load_onnx_policy(run)
    if (run / ONNX_FILE).is_file():
        return load_onnx_policy(run)
    print(f"{run} holds no {ONNX_FILE}; exporting it first", file=sys.stderr)
    res = export_policy(run)
    return load_onnx_policy(res.onnx_path)


@dataclass(frozen=True)
class Sim2SimConfig:
    """What ``parkour sim2sim`` runs (its flags are these fields)."""

    run: tyro.conf.Positional[str]
    """policy.onnx, a directory holding it, or a run directory (exported first)."""
    out: str | None = None
    """Output directory (default: RUN's directory / sim2sim)."""
    heights: tuple[float, ...] = (0.05, 0.15, 0.25, 0.35, 0.45)
    """Box heights (m) of the height sweep."""
    velocities: tuple[float, ...] = VELOCITIES_MPS
    """Target speeds (m/s) of the velocity sweep."""
    velocity_height: float = VELOCITY_SWEEP_HEIGHT_M
    """Box height (m) of the velocity sweep."""
    orientations: tuple[str, ...] = ORIENTATIONS
    """Box orientations ('width', 'length')."""
    v_target: float | None = None
    """Fixed target speed of the height sweep (default: U(0.4, 1.0) per episode)."""
    trials: int = 3
    """Episodes per cell."""
    seed: int = 0
    episode_s: float = EnvConfig.episode_length_s
    """Time limit of an episode (s)."""
    no_height_sweep: bool = False
    no_velocity_sweep: bool = False
    dr_scale: float = 0.0
    """Table V randomization at this scale in [0, 1] (model, PD hooks, action delay,
    pushes, initial state; the run's ranges), as ``parkour eval --dr-scale``; default 0,
    the nominal robot."""
    mocap_delay_ms: float = 0.0
    """Motion-capture latency: the controller sees the trunk pose of this long ago."""
    mocap_dropout: float = 0.0
    """Probability in [0, 1) that a control step gets no new mocap frame (the last frame is
    repeated; the rules of parkour deploy answer: older than --frozen-ms the last target is
    held, older than --lost-ms the robot is damped)."""
    mocap_jitter_mm: float = 0.0
    """Gaussian noise (std, mm) on each axis of each mocap position."""
    pivot_offset_mm: float = 0.0
    """Distance (mm) of the robot rigid body's pivot from the base origin (a direction fixed
    in the body, drawn per episode)."""
    frozen_ms: float = SafetyConfig.frozen_ms
    """With mocap faults: parkour deploy's --frozen-ms (no new frame this long: hold)."""
    lost_ms: float = SafetyConfig.lost_ms
    """With mocap faults: parkour deploy's --lost-ms (no new frame this long: damp)."""
    jump_m: float = SafetyConfig.jump_m
    """With mocap faults: parkour deploy's --jump-m (a frame this far from the last: damp)."""



def run_sim2sim(cfg: Sim2SimConfig) -> Path:
    """Run the sweeps of ``cfg`` and write ``sim2sim.json`` + the sweep files into its output
    directory (returned). A bad setting is a ValueError, a missing run a FileNotFoundError, an
    unreadable policy an ``ExportError`` (a ValueError), each naming the culprit."""
    problem = _argument_problem(cfg.orientations, cfg.trials, cfg.episode_s, cfg.heights,
                                cfg.velocities, cfg.velocity_height)
    if problem is None and not 0.0 <= cfg.dr_scale <= 1.0:
        problem = f"--dr-scale must lie in [0, 1], got {cfg.dr_scale}"
    if problem:
        raise ValueError(problem)
    faults, safety = mocap_faults(cfg), safety_config(cfg)
    run = Path(cfg.run)
    if not run.exists():
        raise FileNotFoundError(f"{run} does not exist")
    policy = _resolve_policy(run)
    params = ControlParams.from_sidecar(policy.meta)
    out = Path(cfg.out) if cfg.out else (run.parent if run.is_file() else run) / "sim2sim"
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    doc: dict[str, Any] = {"policy": str(policy.path), "config": dataclasses.asdict(cfg)}
    opts = (policy.robot or {}).get("mujoco")
    layout = layout_of(run)
    proto = {"policy": str(policy.path), "simulator": "plain MuJoCo (parkour sim2sim)",
             "trials": cfg.trials, "seed": cfg.seed, "episode_length_s": cfg.episode_s,
             "dr_scale": cfg.dr_scale, "mocap_faults": dataclasses.asdict(faults),
             "mocap_rules": dataclasses.asdict(safety),
             "domain_randomization": (
                 "none (the nominal robot)" if cfg.dr_scale == 0 else
                 f"scale {cfg.dr_scale:g} of the run's Table V ranges")}
    if not cfg.no_height_sweep:
        cells = [{"height_m": h, "orientation": o, "v_target": cfg.v_target}
                 for h in cfg.heights for o in cfg.orientations]
        rows, eps = sweep(policy, params, cells, cfg.trials, cfg.seed, cfg.episode_s, opts,
                          layout, cfg.dr_scale, faults, safety)
        write_sweep(out, run_files.HEIGHT_SWEEP, rows, HEIGHT_COLUMNS,
                    {**proto, "sweep": "box height", "heights_m": list(cfg.heights)})
        doc[run_files.HEIGHT_SWEEP], doc["height_episodes"] = rows, eps
        _print_table(f"box height sweep (DR scale {cfg.dr_scale:g})", rows, HEIGHT_COLUMNS)
        _print_stops(faults, eps)
    if not cfg.no_velocity_sweep:
        cells = [{"height_m": cfg.velocity_height, "orientation": o, "v_target": v}
                 for v in cfg.velocities for o in cfg.orientations]
        rows, eps = sweep(policy, params, cells, cfg.trials, cfg.seed + 1, cfg.episode_s, opts,
                          layout, cfg.dr_scale, faults, safety)
        rows = [_velocity_row(r) for r in rows]
        write_sweep(out, run_files.VELOCITY_SWEEP, rows, VELOCITY_COLUMNS,
                    {**proto, "sweep": "target velocity",
                     "velocities_mps": list(cfg.velocities), "height_m": cfg.velocity_height})
        doc[run_files.VELOCITY_SWEEP], doc["velocity_episodes"] = rows, eps
        _print_table(f"target speed sweep (DR scale {cfg.dr_scale:g})", rows, VELOCITY_COLUMNS)
    doc["wall_s"] = time.perf_counter() - t0
    (out / "sim2sim.json").write_text(json.dumps(doc, indent=1, default=float) + "\n")
    print(f"results: {out} ({doc['wall_s']:.1f} s)")
    return out




def mocap_faults(cfg: Sim2SimConfig) -> MocapFaults:
    """The mocap faults of the flags (a ValueError names a bad one)."""
    try:
        return MocapFaults(delay_s=cfg.mocap_delay_ms / 1e3, dropout=cfg.mocap_dropout,
                           jitter_m=cfg.mocap_jitter_mm / 1e3,
                           pivot_offset_m=cfg.pivot_offset_mm / 1e3,
                           max_age_s=cfg.frozen_ms / 1e3)
    except ValueError as err:
        raise ValueError(f"--mocap-* / --pivot-offset-mm: {err}") from None


def safety_config(cfg: Sim2SimConfig) -> SafetyConfig:
    """parkour deploy's pose thresholds of the flags (a ValueError names a bad one)."""
    try:
        return SafetyConfig(frozen_ms=cfg.frozen_ms, lost_ms=cfg.lost_ms, jump_m=cfg.jump_m)
    except ValueError as err:
        raise ValueError(f"--frozen-ms / --lost-ms / --jump-m: {err}") from None


def _print_stops(faults: MocapFaults, episodes: list[dict[str, Any]]) -> None:
    if faults.any:
        n = sum(bool(e["stop_reason"]) for e in episodes)
        held = sum(e["hold_steps"] > 0 for e in episodes)
        print(f"mocap faults {dataclasses.asdict(faults)}: the last target was held in {held} "
              f"and the robot damped in {n} of {len(episodes)} episodes")


def _velocity_row(row: dict[str, Any]) -> dict[str, Any]:
    """A velocity-sweep row with ``v_target`` renamed to ``v_target_mps`` (evaluate's name)."""
    out = {k: v for k, v in row.items() if k != "v_target"}
    return {"v_target_mps": row["v_target"], **out}


def _argument_problem(
    orientations: Sequence[str], trials: int, episode_s: float, heights: Sequence[float],
    velocities: Sequence[float], velocity_height: float,
) -> str | None:
    """What is wrong with the sweep arguments, or None."""
    positive = lambda x: bool(np.isfinite(x)) and x > 0
    if any(o not in ORIENTATIONS for o in orientations):
        return f"orientations must be in {ORIENTATIONS}, got {list(orientations)}"
    if trials < 1:
        return f"--trials must be >= 1, got {trials}"
    if not positive(episode_s):
        return f"--episode-s must be > 0, got {episode_s}"
    if not all(positive(h) for h in heights):
        return f"--heights must all be > 0, got {list(heights)}"
    if not all(positive(v) for v in velocities):
        return f"--velocities must all be > 0, got {list(velocities)}"
    if not positive(velocity_height):
        return f"--velocity-height must be > 0, got {velocity_height}"
    return None


def _print_table(title: str, rows: list[dict[str, Any]], columns: Collection[str]) -> None:
    print(f"\n{title}")
    print("  ".join(f"{c:>12s}" for c in columns))
    for r in rows:
        print("  ".join(f"{r[c]:>12.3g}" if isinstance(r[c], float) else f"{r[c]!s:>12s}"
                        for c in columns))
