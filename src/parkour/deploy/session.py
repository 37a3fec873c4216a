"""``parkour deploy`` as a state machine: bring-up, the policy run, lie-down, and the e-stop.

    CONNECT -> WAIT_STATE -> RELEASE_SPORT -> STAND_UP -> WAIT_START -> RUN <-> HOLD
            -> LIE_DOWN -> DONE                      (any state) -> DAMP -> (process ends)

- CONNECT: build the robot (``connect()``: the DDS transport, or the simulator).
- WAIT_STATE: read the robot state until it answers (``wait_state_s``; no command is sent).
- RELEASE_SPORT: release the robot's own controller (:class:`~parkour.deploy.operator.
  SportMode`); skipped by ``dry_run``.
- STAND_UP: joint targets ramp linearly from the measured q to q_nom over ``stand_s`` at the
  stand gains (kp 40, kd 1), then q_nom is held for ``settle_s`` while the gains go to the
  policy's (kp 20, kd 0.5), so the policy starts from the stance it was trained from.
- WAIT_START: q_nom held until the operator's START (remote start button, Enter, or
  ``AutoStart``); a START while the mocap pose is not fresh and valid is refused with a line.
- RUN: the policy at 50 Hz. The waypoints are laid from the box pose and the robot's position
  at the start, as training lays them (:func:`box_waypoints`). It ends when the last waypoint
  is reached or after ``run_s``. HOLD: a short mocap loss (``monitor``): the last policy
  target is held at the policy's gains; back to RUN at the next fresh frame.
- LIE_DOWN: targets ramp from the measured q to ``go2.Q_LIE`` over ``lie_s`` (gains back to
  the stand gains).
- DONE: damping for ``damp_hold_s``, exit code 0.
- DAMP: the e-stop: kp 0, kd ``damping_kd`` (8) at the last q, sent every tick for
  ``damp_hold_s`` (a second Ctrl-C ends it early, after one damping command) until the process
  ends. Entered from every state on: the operator's e-stop (remote select, ``q``), Ctrl-C,
  SIGTERM, any exception, an unreadable robot state, and every damp fault of
  :mod:`parkour.deploy.monitor`.

Every transition and fault is printed as one line and written to the log
(:mod:`parkour.deploy.log`) with every step. ``dry_run`` runs all of it and sends nothing
(sport mode included). The same code drives the real Go2 (``Go2DdsRobot``) and the plain
MuJoCo robot (``parkour.sim2sim.robot.MujocoRobot``): only ``connect`` and ``clock`` differ.
"""

from __future__ import annotations

import enum
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from parkour.common import checks
from parkour.common.cliargs import first_line
from parkour.deploy.controller import Controller, ControlParams, Policy
from parkour.deploy.interfaces import (
    BoxPose,
    HeightMapSource,
    JointCommand,
    PoseSource,
    RobotInterface,
    RobotState,
)
from parkour.deploy.log import DeployLog
from parkour.deploy.monitor import Fault, Response, SafetyConfig, SafetyMonitor
from parkour.deploy.observation import WaypointCommander
from parkour.deploy.operator import ESTOP, START, OperatorInput, SportMode
from parkour.deploy.safety import DAMPING_KD, clamp_targets, damping_command
from parkour.robot import go2
from parkour.task.config import CommandConfig


class Phase(enum.Enum):
    CONNECT = "CONNECT"
    WAIT_STATE = "WAIT_STATE"
    RELEASE_SPORT = "RELEASE_SPORT"
    STAND_UP = "STAND_UP"
    WAIT_START = "WAIT_START"
    RUN = "RUN"
    HOLD = "HOLD"
    LIE_DOWN = "LIE_DOWN"
    DONE = "DONE"
    DAMP = "DAMP"


EXIT_OK, EXIT_FAULT, EXIT_NO_ROBOT, EXIT_INTERRUPT, EXIT_SIGTERM = 0, 1, 2, 130, 143


@dataclass(frozen=True)
class SessionConfig:
    """The timing of the bring-up and the run (seconds), the e-stop, the safety rules."""

    dry_run: bool = False
    """Run every state, compute every command, send none (sport mode is left as it is)."""
    wait_state_s: float = 5.0
    """Longest wait for the first robot state."""
    stand_s: float = 3.0
    """Stand-up ramp from the measured pose to q_nom."""
    settle_s: float = 1.0
    """After the ramp, q_nom is held while the gains go linearly from the stand gains to the
    policy's (kp 20, kd 0.5), before START is accepted."""
    stand_kp: float = 40.0
    stand_kd: float = 1.0
    """PD gains of the stand-up and lie-down ramps. At the policy's kp 20 the simulated Go2
    did not rise from the lying pose (it slid back and sank to 0.11 m); at kp 40 / kd 1 it
    stood at 0.30 m and settled at 0.265 m once the gains reached kp 20 / kd 0.5 (training
    starts at q_nom, kp 20: 0.27-0.28 m)."""
    run_s: float = 14.0
    """Longest policy run (an episode of training)."""
    lie_s: float = 2.0
    """Lie-down ramp to go2.Q_LIE."""
    damp_hold_s: float = 2.0
    """Damping is sent this long at the end (DONE) or after an e-stop (DAMP)."""
    damping_kd: float = DAMPING_KD
    v_target: float = 0.5
    """Target speed of the run (m/s); training samples U(0.4, 1.0)."""
    commands: CommandConfig = field(default_factory=CommandConfig)
    """Waypoint layout (beyond_box, final_gap) and reach radius, as training's."""
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def __post_init__(self) -> None:
        checks.require_finite(self)
        checks.positive(self, "wait_state_s", "stand_s", "lie_s", "run_s", "damping_kd",
                        "v_target", "stand_kp", "stand_kd")
        checks.non_negative(self, "settle_s", "damp_hold_s")


@dataclass
class RobotSide:
    """What the session drives: ``connect()`` returns the robot (raises to refuse)."""

    connect: Callable[[], RobotInterface]
    pose_source: PoseSource
    height_map: HeightMapSource
    box: Callable[[], BoxPose]
    """The box pose when the run starts (a known box, or a tracked one)."""
    operator: OperatorInput
    sport: SportMode
    clock: Callable[[], float] = time.monotonic
    """Time of the pose ages and the printed lines (the simulator's: its sim time)."""
    work_timer: Callable[[], float] = time.perf_counter
    """Wall time of a tick's work, for the overrun rule (a test's own, so that a loaded
    machine's slow ticks do not count)."""
    close: Callable[[], None] = lambda: None
    """Release what ``connect`` and the pose source hold (sockets, threads) at the end."""


class Estop(Exception):
    """Raised inside a tick to enter DAMP."""

    def __init__(self, fault: Fault, exit_code: int = EXIT_FAULT):
        super().__init__(fault.message)
        self.fault, self.exit_code = fault, exit_code


class SignalStop(BaseException):
    """SIGTERM, raised in the main thread by the session's handler."""


def fault_of(err: BaseException) -> tuple[Fault, int]:
    """The fault and exit code of what ended a session early."""
    if isinstance(err, Estop):
        return err.fault, err.exit_code
    if isinstance(err, KeyboardInterrupt):
        return Fault("interrupt", Response.DAMP, "Ctrl-C"), EXIT_INTERRUPT
    if isinstance(err, SignalStop):
        return Fault("sigterm", Response.DAMP, "SIGTERM"), EXIT_SIGTERM
    return Fault("exception", Response.DAMP,
                 f"{type(err).__name__}: {first_line(err)}"), EXIT_FAULT


def box_waypoints(box: BoxPose, start_xy: np.ndarray,
                  commands: CommandConfig | None = None) -> np.ndarray:
    """The three waypoints [3, 2] of training's layout for a robot at ``start_xy``: the box
    top centre, ``beyond_box`` past the far face and ``final_gap`` further, along the line
    from the robot to the box centre. The far face's distance from the centre along that
    direction u is the box's half extent |u . x_box| sx / 2 + |u . y_box| sy / 2 (sx / 2 for
    training's axis-aligned approach)."""
    c = commands or CommandConfig()
    centre = np.asarray(box.center, np.float64)
    d = centre - np.asarray(start_xy, np.float64)
    if np.linalg.norm(d) < 1e-6:
        raise ValueError("the robot stands on the box centre: no approach direction")
    u = d / np.linalg.norm(d)
    ax = np.array([np.cos(box.yaw), np.sin(box.yaw)])
    ay = np.array([-ax[1], ax[0]])
    half = abs(u @ ax) * box.size[0] / 2 + abs(u @ ay) * box.size[1] / 2
    far = half + c.beyond_box
    return np.stack([centre, centre + far * u, centre + (far + c.final_gap) * u]).astype(
        np.float32)


class DeploySession:
    """See the module docstring. ``run()`` returns the exit code."""

    def __init__(self, policy: Policy, params: ControlParams, side: RobotSide,
                 cfg: SessionConfig | None = None, log: DeployLog | None = None,
                 say: Callable[[str], None] | None = None):
        self.policy, self.params, self.side = policy, params, side
        self.cfg = cfg or SessionConfig()
        self.log = log or DeployLog(None)
        self._say = say or (lambda line: print(line, flush=True))
        self.monitor = SafetyMonitor(self.cfg.safety)
        self.phase = Phase.CONNECT
        self.robot: RobotInterface | None = None
        self.controller: Controller | None = None
        self.last_state: RobotState | None = None
        self.hold_target: JointCommand | None = None
        self.steps = self.sent = 0
        self._row: dict[str, Any] = {}
        self._robot_overruns = 0
        self._started_at = side.clock()

    # --- output ----------------------------------------------------------------------------
    def now(self) -> float:
        return self.side.clock() - self._started_at

    def say(self, line: str) -> None:
        self._say(f"deploy {self.now():8.2f} s  {line}")

    def enter(self, phase: Phase, message: str) -> None:
        old, self.phase = self.phase, phase
        self.say(f"{old.value} -> {phase.value}: {message}")
        self.log.write("transition", t=self.now(), **{"from": old.value}, to=phase.value,
                       message=message)

    def report(self, fault: Fault) -> None:
        self.say(fault.line())
        self.log.write("fault", t=self.now(), rule=fault.rule, response=fault.response.value,
                       message=fault.message)
        self._row["fault"] = fault.rule

    # --- the whole sequence ----------------------------------------------------------------
    def run(self) -> int:
        code, reason = EXIT_OK, "done"
        with self._signals():
            try:
                self._connect()
                self._sequence()
            except (Exception, KeyboardInterrupt, SignalStop) as err:
                fault, code = fault_of(err)
                self.report(fault)
                reason = fault.message
                if self.robot is None:
                    code = EXIT_NO_ROBOT if code == EXIT_FAULT else code
                else:
                    self._hold_damping(Phase.DAMP, f"{fault.rule}")
        self.log.write("summary", exit_code=code, reason=reason, steps=self.steps,
                       sent=self.sent, overruns=self.monitor.overruns, t=self.now())
        self.say(f"end: {reason} (exit code {code}; {self.steps} steps, {self.sent} commands "
                 f"sent, {self.monitor.overruns} loop overruns)")
        return code

    def _sequence(self) -> None:
        c, p = self.cfg, self.params
        stand = ((c.stand_kp, c.stand_kp), (c.stand_kd, c.stand_kd))
        self._wait_state()
        self._release_sport()
        self.enter(Phase.STAND_UP, f"ramp to q_nom over {c.stand_s:g} s (kp {c.stand_kp:g}, "
                                   f"kd {c.stand_kd:g}), then {c.settle_s:g} s to the "
                                   f"policy's gains (kp {p.kp:g}, kd {p.kd:g})")
        self._ramp(p.q_nom, c.stand_s, *stand)
        self._ramp(p.q_nom, c.settle_s, (c.stand_kp, p.kp), (c.stand_kd, p.kd), True)
        box = self._wait_start()
        self._run_policy(box)
        self.enter(Phase.LIE_DOWN, f"ramp to the lying pose over {c.lie_s:g} s")
        self._ramp(go2.Q_LIE, c.lie_s, (p.kp, c.stand_kp), (p.kd, c.stand_kd))
        self._hold_damping(Phase.DONE, "lying down")

    @contextmanager
    def _signals(self) -> Iterator[None]:
        """SIGTERM raises :class:`SignalStop` in the main thread (Ctrl-C is Python's own
        KeyboardInterrupt) while the session runs."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def stop(signum: int, frame: Any) -> None:
            raise SignalStop()

        old = signal.signal(signal.SIGTERM, stop)
        try:
            yield
        finally:
            signal.signal(signal.SIGTERM, old)

    # --- states ----------------------------------------------------------------------------
    def _connect(self) -> None:
        self.robot = self.side.connect()
        self.controller = Controller(self.policy, self.robot, self.side.pose_source,
                                     self.side.height_map, WaypointCommander(
                                         np.zeros((3, 2)), self.cfg.v_target), self.params)
        self.enter(Phase.WAIT_STATE, f"connected; waiting up to {self.cfg.wait_state_s:g} s "
                                     "for the robot state")

    def _wait_state(self) -> None:
        assert self.robot is not None
        t0 = time.monotonic()
        while True:
            try:
                self.last_state = self.robot.read_state()
                break
            except RuntimeError as err:
                if time.monotonic() - t0 > self.cfg.wait_state_s:
                    raise Estop(Fault("no_state", Response.DAMP,
                                      f"no robot state within {self.cfg.wait_state_s:g} s: "
                                      f"{first_line(err)}")) from None
        q = self.last_state.q
        self.enter(Phase.RELEASE_SPORT, "first robot state: q = "
                   + " ".join(f"{x:+.2f}" for x in q))

    def _release_sport(self) -> None:
        if self.cfg.dry_run:
            self.say("dry run: sport mode left as it is; no command will be sent")
            return
        try:
            self.say(self.side.sport.release())
        except RuntimeError as err:
            raise Estop(Fault("sport_mode", Response.DAMP, first_line(err))) from None

    def _ramp(self, goal: np.ndarray, seconds: float, kp: tuple[float, float],
              kd: tuple[float, float], from_target: bool = False) -> None:
        """Targets from the measured q (``from_target``: ``goal`` itself) to ``goal``, and the
        gains from kp[0] / kd[0] to kp[1] / kd[1], linearly over ``seconds``."""
        assert self.last_state is not None
        goal = np.asarray(goal, np.float32)
        start = goal if from_target else np.asarray(self.last_state.q, np.float32)
        n = max(1, int(round(seconds / self.params.control_dt)))
        for i in range(n):
            a = (i + 1) / n
            self._tick(self._pd_to(start + a * (goal - start), kp[0] + a * (kp[1] - kp[0]),
                                   kd[0] + a * (kd[1] - kd[0])))

    def _wait_start(self) -> BoxPose:
        """Hold q_nom until a START that finds a fresh robot pose and a box (a tracked box is
        read here, once); returns the box."""
        self.enter(Phase.WAIT_START, "standing; press START on the remote (or Enter) to run "
                                     "the policy, SELECT (or q, Ctrl-C) to stop")
        while True:
            requests = self._tick(self._pd_to(self.params.q_nom), check_pose=True)
            fault = self._row.get("pose_fault")
            if START not in requests:
                continue
            if fault is not None:
                self.say(f"START refused: {fault.line()}")
                continue
            try:
                return self.side.box()
            except (RuntimeError, ValueError) as err:
                self.say(f"START refused: the box: {first_line(err)}")

    def _run_policy(self, box: BoxPose) -> None:
        assert self.controller is not None
        pose = self._row["pose_obj"]
        wps = box_waypoints(box, pose.position[:2], self.cfg.commands)
        self.controller.reset(WaypointCommander(wps, self.cfg.v_target,
                                                self.cfg.commands.reach_radius))
        self.hold_target = self._pd(self.params.q_nom)
        self.log.write("box", t=self.now(), center=list(box.center), size=list(box.size),
                       yaw=box.yaw)
        self.enter(Phase.RUN, f"policy at 50 Hz, box at ({box.center[0]:.2f}, "
                              f"{box.center[1]:.2f}) yaw {box.yaw:.2f} rad, waypoints "
                   + ", ".join(f"({x:.2f}, {y:.2f})" for x, y in wps))
        n = int(round(self.cfg.run_s / self.params.control_dt))
        for _ in range(n):
            self._tick(self._policy_command, check_pose=True)
            if self.controller.commander.done:
                self.say(f"all {len(wps)} waypoints reached")
                return
        self.say(f"run time {self.cfg.run_s:g} s is over "
                 f"(waypoint {self.controller.commander.index + 1} of {len(wps)} next)")

    # --- one control tick ------------------------------------------------------------------
    def _tick(self, command: Callable[[RobotState, set[str]], JointCommand],
              check_pose: bool = False) -> set[str]:
        """Poll the operator, read and check the robot state (and the pose), compute, send and
        log the command, check the timing, let ``control_dt`` pass."""
        assert self.robot is not None
        t0 = self.side.work_timer()
        self._row = {"t": self.now(), "phase": self.phase.value, "fault": ""}
        requests = self.side.operator.poll()
        if ESTOP in requests:
            raise Estop(Fault("estop", Response.DAMP, "e-stop from the operator"))
        state = self._read_state()
        fault = self.monitor.check_state(state)
        if fault is not None:
            raise Estop(fault)
        if check_pose:
            self._check_pose()
        cmd = command(state, requests)
        self._send(cmd)
        self._finish_tick(state, cmd, self.side.work_timer() - t0)
        self.robot.step_time(self.params.control_dt)
        return requests

    def _read_state(self) -> RobotState:
        assert self.robot is not None
        try:
            state = self.robot.read_state()
        except RuntimeError as err:
            raise Estop(Fault("no_state", Response.DAMP,
                              f"no robot state: {first_line(err)}")) from None
        self.last_state = state
        return state

    def _check_pose(self) -> None:
        """The mocap rules; a damp fault raises, a hold fault is kept for the command."""
        now = self.side.clock()
        pose, fault = self.monitor.read_pose(self.side.pose_source, now)
        age = self.monitor.pose_age_s(now)
        self._row.update(pose_obj=pose, pose_fault=fault,
                         pose_age_ms=1e3 * age if np.isfinite(age) else None,
                         pose=[] if pose is None else np.concatenate([pose.position,
                                                                      pose.quat]))
        if fault is not None and (fault.response is Response.DAMP
                                  and self.phase in (Phase.RUN, Phase.HOLD)):
            raise Estop(fault)

    def _policy_command(self, state: RobotState, requests: set[str]) -> JointCommand:
        assert self.controller is not None and self.hold_target is not None
        fault: Fault | None = self._row["pose_fault"]
        if fault is not None:  # a hold fault (damp ones raised)
            if self.phase is Phase.RUN:
                self.report(fault)
                self.enter(Phase.HOLD, "holding the last policy target until mocap is back")
            return self.hold_target
        if self.phase is Phase.HOLD:
            self.enter(Phase.RUN, "mocap back; the policy resumes")
        ctl = self.controller
        out = ctl.policy_command(state, self._row["pose_obj"], self.monitor)
        if isinstance(out, Fault):
            raise Estop(out)
        self.hold_target = out.command
        self._row.update(obs=out.obs, action=out.action, waypoint=ctl.commander.index)
        return self.hold_target

    def _pd_to(self, target: np.ndarray, kp: float | None = None, kd: float | None = None
               ) -> Callable[[RobotState, set[str]], JointCommand]:
        """The tick command that holds ``target`` (at the policy's gains by default)."""
        cmd = self._pd(target, kp, kd)
        return lambda state, requests: cmd

    def _pd(self, target: np.ndarray, kp: float | None = None, kd: float | None = None
            ) -> JointCommand:
        p = self.params
        q = clamp_targets(np.asarray(target, np.float32), p.joint_range)
        return JointCommand(q_target=q, kp=np.full(12, p.kp if kp is None else kp, np.float32),
                            kd=np.full(12, p.kd if kd is None else kd, np.float32))

    def _send(self, cmd: JointCommand) -> None:
        assert self.robot is not None
        if not self.cfg.dry_run:
            self.robot.send_command(cmd)
            self.sent += 1

    def _finish_tick(self, state: RobotState, cmd: JointCommand, work_s: float) -> None:
        robot_overruns = int(getattr(self.robot, "overruns", 0))
        late = work_s > self.params.control_dt or robot_overruns > self._robot_overruns
        self._robot_overruns = robot_overruns
        fault = self.monitor.check_timing(late)
        self.steps += 1
        row = {k: v for k, v in self._row.items() if k not in ("pose_obj", "pose_fault")}
        row["phase"] = self.phase.value  # the phase that made the command (RUN -> HOLD ...)
        self.log.write("step", **row, q=state.q, qd=state.qd, q_target=cmd.q_target,
                       kp=cmd.kp, kd=cmd.kd, sent=not self.cfg.dry_run,
                       work_ms=1e3 * work_s, overrun=late)
        if late:
            self.say(f"loop overrun: the tick took {1e3 * work_s:.1f} ms "
                     f"({self.monitor.overruns_in_a_row} in a row, {self.monitor.overruns} "
                     "in all)")
        if fault is not None:
            raise Estop(fault)

    # --- the end ---------------------------------------------------------------------------
    def _hold_damping(self, phase: Phase, reason: str) -> None:
        """Send damping every tick for ``damp_hold_s`` (at least once); a Ctrl-C or SIGTERM
        here ends the hold early. Errors of the robot are reported, not raised."""
        assert self.robot is not None
        self.enter(phase, f"{reason}: damping kd {self.cfg.damping_kd:g} for "
                          f"{self.cfg.damp_hold_s:g} s")
        q = self.last_state.q if self.last_state is not None else self.params.q_nom
        n = max(1, int(round(self.cfg.damp_hold_s / self.params.control_dt)))
        try:
            for _ in range(n):
                try:
                    q = self.robot.read_state().q
                except RuntimeError:
                    pass  # damping has kp 0: the last known q only labels the command
                cmd = damping_command(q, self.cfg.damping_kd)
                self._send(cmd)
                self.log.write("step", t=self.now(), phase=phase.value, q=q, q_target=q,
                               kp=cmd.kp, kd=cmd.kd, sent=not self.cfg.dry_run, fault="")
                self.steps += 1
                self.robot.step_time(self.params.control_dt)
        except (KeyboardInterrupt, SignalStop):
            self.say("interrupted again: the damping command stays the last one sent")
        except Exception as err:
            self.say(f"the robot failed while damping: {type(err).__name__}: "
                     f"{first_line(err)}")
