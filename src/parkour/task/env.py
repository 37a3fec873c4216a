"""BoxClimbEnv: the paper's box-climbing task as a pure single-env ``reset`` / ``step``.

One env = one Go2 in its own 6 m x 6 m arena with one box. Everything per env (terrain, DR
sample, commands, curriculum level, noise draws) lives in :class:`EnvState`, so it rides through
``vmap`` / ``lax.scan`` and across auto-resets with nothing on the host. ``step`` auto-resets:
a finished episode updates the env's curriculum level (eq. 4 / 5) and starts a fresh episode with
new terrain, DR sample, commands and initial state drawn at the new level.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from parkour.physics import terrain as tr
from parkour.physics.backends import make_sim, resolve_backend
from parkour.physics.interface import PDParams, PhysicsParams, Readout
from parkour.physics.model import collide_geoms
from parkour.robot import go2
from parkour.task import commands as cmd
from parkour.task import config as tc
from parkour.task import curriculum as cur
from parkour.task import metrics as mt
from parkour.task import observations as ob
from parkour.task import randomization as dr
from parkour.task import rewards as rw
from parkour.task import terminations as term
from parkour.task.config import EnvConfig
from parkour.task.dr_apply import apply_dr


class Carry(struct.PyTreeNode):
    """What an env carries across its auto-resets (a new episode keeps it)."""

    key: jax.Array  # [2] uint32 the env's random stream
    level: jax.Array  # [] int32 curriculum level (eq. 4 / 5 move it at an episode's end)
    episodes: jax.Array  # [] int32 finished episodes
    # the last finished episode (read by evaluation)
    last_waypoints: jax.Array  # [] int32
    last_success: jax.Array  # [] float
    last_height: jax.Array  # [] box height (m)
    last_orientation: jax.Array  # [] int32


class Episode(struct.PyTreeNode):
    """What each episode starts afresh (a new episode replaces it)."""

    step: jax.Array  # [] int32 control steps in this episode
    time_limit: jax.Array  # [] int32 the episode times out at this step (episode_steps, or
    #                        less for a staggered first episode, see BoxClimbEnv.stagger)
    last_action: jax.Array  # [12] policy output of the previous step
    qd_prev: jax.Array  # [12]
    air_time: jax.Array  # [4] s
    foot_pos_prev: jax.Array  # [4, 3]
    dr_scale: jax.Array  # [] this episode's DR scale
    penalty_scale: jax.Array  # [] this episode's RP scale
    delay_prob: jax.Array  # [] action-delay probability (Table V, drawn per episode)
    push_scale: jax.Array  # [] push magnitude scale (Table V, drawn per episode)
    episode_noise: ob.EpisodeNoise
    box_touched: jax.Array  # [] bool: the trunk / lidar has touched the box this episode


class EnvState(struct.PyTreeNode):
    data: Any  # mjx.Data, or the C backend's parkour.physics.mujoco_c.CState
    params: PhysicsParams
    pd: PDParams
    box: tr.Box
    commands: cmd.Commands
    carry: Carry
    episode: Episode
    obs: dict[str, jax.Array]
    final_obs: dict[str, jax.Array]
    reward: jax.Array
    done: jax.Array
    truncation: jax.Array
    metrics: dict[str, jax.Array]


# MJX data fields a reset writes (see BoxClimbEnv._fresh_data); everything else is derived.
_RESET_DATA_FIELDS = ("qpos", "qvel", "time", "qacc_warmstart", "ctrl")


class Forced(struct.PyTreeNode):
    """Values forced on a new episode by :meth:`BoxClimbEnv.reset_with` (negative: not set)."""

    box_height: jax.Array  # [] m
    orientation: jax.Array  # [] int32
    v_target: jax.Array  # [] m/s


def _force_box(box: tr.Box, f: Forced) -> tr.Box:
    """Apply forced height / orientation; swapping orientation swaps the footprint's sides."""
    hx, hy, hz = box.half[0], box.half[1], box.half[2]
    long, short = jnp.maximum(hx, hy), jnp.minimum(hx, hy)
    orient = jnp.where(f.orientation >= 0, f.orientation, box.orientation)
    is_length = orient == tr.ORIENT_LENGTH
    half = jnp.stack([
        jnp.where(is_length, long, short),
        jnp.where(is_length, short, long),
        jnp.where(f.box_height >= 0, f.box_height / 2, hz),
    ])
    return box.replace(
        half=half, orientation=orient.astype(jnp.int32),
        at_max_height=jnp.where(f.box_height >= 0, True, box.at_max_height),
    )



def _pd_params(sample: dr.DRSample) -> PDParams:
    """The PD law's per-episode DR factors (eq. 1 with Table V's motor strength, kp / kd
    factors, asymmetry and joint offsets)."""
    return PDParams(
        motor_strength=sample.motor_strength,
        kp_factor=sample.kp_factor,
        kd_factor=sample.kd_factor,
        asymmetry=sample.asymmetry,
        joint_offset=sample.joint_offset,
    )


def _fresh_carry(key: jax.Array, level: jax.Array, episodes: jax.Array, box: tr.Box,
                 prev: EnvState | None) -> Carry:
    """The carry of a new episode: ``prev``'s last-finished-episode record, or (the first
    episode, none finished yet) zeros with this episode's own box on record."""
    if prev is None:  # the first episode: no finished one yet, its own box on record
        last = (jnp.asarray(0, jnp.int32), jnp.zeros((), jnp.float32), box.height,
                box.orientation)
    else:  # keep the last finished episode's record
        c = prev.carry
        last = (c.last_waypoints, c.last_success, c.last_height, c.last_orientation)
    return Carry(key=key, level=level, episodes=jnp.asarray(episodes, jnp.int32),
                 last_waypoints=last[0], last_success=last[1], last_height=last[2],
                 last_orientation=last[3])


class BoxClimbEnv:
    """The box-climbing environment (protocol of :mod:`parkour.ppo.protocol`)."""

    def __init__(self, cfg: EnvConfig | None = None):
        cfg = cfg or EnvConfig()
        # 'auto' physics is resolved here, so env.cfg (and a run's config.json) says what ran.
        self.cfg = dataclasses.replace(cfg, sim=resolve_backend(cfg.sim))
        self.sim = make_sim(self.cfg.sim, self.cfg.terrain)
        self.ids = self.sim.ids
        self.variant = tc.get_variant(self.cfg.curriculum.variant)
        m = self.sim.mj_model
        self._base_params = self.sim.default_params()
        self._nominal = dr.nominal_from_model(m, self.ids, self.cfg.sim.ctrl_dt)
        self._offsets = jnp.asarray(tr.map_offsets(self.cfg.terrain))
        self._hgrid = jnp.asarray(tr.hfield_grid(self.cfg.terrain))
        self._vel_limit = jnp.asarray(go2.VELOCITY_LIMITS)
        self._q_nom = jnp.asarray(go2.Q_NOM)
        self._jrange = jnp.asarray(self.ids.joint_range)
        # Geoms whose depth below the terrain the below-ground term penalizes: feet, trunk, lidar
        # and the leg capsules (penalized even when SimConfig.leg_collision leaves them inert).
        self._collide = collide_geoms(self.ids)  # [14], the order of Readout.geom_pos
        self._capsule = jnp.asarray(
            m.geom_type[self._collide] == mujoco.mjtGeom.mjGEOM_CAPSULE, jnp.float32
        )  # [14] 1 for capsules (depth taken at both ends of the segment)
        n = self.cfg.terrain.num_map_points
        self._layout = {"actor": (ob.ACTOR_PROPRIO, n), "critic": (ob.CRITIC_PROPRIO, n)}

    # --- protocol ------------------------------------------------------------------------
    @property
    def action_size(self) -> int:
        return go2.NUM_JOINTS

    @property
    def obs_layout(self) -> dict[str, tuple[int, int]]:
        return dict(self._layout)

    @property
    def dt(self) -> float:
        return self.cfg.sim.ctrl_dt

    def reset(self, key: jax.Array, level: jax.Array | int | None = None) -> EnvState:
        """A new episode at curriculum ``level`` (default: the fixed level, or 0)."""
        if level is None:
            level = self.cfg.fixed_level or 0
        return self._new_episode(key, jnp.asarray(level, jnp.int32), episodes=jnp.asarray(0))

    def reset_with(
        self,
        key: jax.Array,
        level: jax.Array | int,
        box_height: jax.Array | float = -1.0,
        orientation: jax.Array | int = -1,
        v_target: jax.Array | float = -1.0,
    ) -> EnvState:
        """A new episode with the box height (m), orientation (0 width / 1 length) and target
        speed (m/s) forced; a negative value keeps the sampled one. The values are traced, so
        one compiled program evaluates any grid of them (one env each; vmap for a batch).
        The episode counts as run at max height (``at_max_height``) whenever the height is set.
        Only the first episode is forced: auto-reset samples normally afterwards."""
        force = Forced(
            box_height=jnp.asarray(box_height, jnp.float32),
            orientation=jnp.asarray(orientation, jnp.int32),
            v_target=jnp.asarray(v_target, jnp.float32),
        )
        return self._new_episode(
            key, jnp.asarray(level, jnp.int32), episodes=jnp.asarray(0), force=force
        )

    def stagger(self, state: EnvState, key: jax.Array) -> EnvState:
        """The same first episode with its time-out drawn uniformly from 1 .. episode_steps
        steps (the trainer's staggered start, ``PPOConfig.stagger_start``), so that the envs
        that survive do not all time out in the same iteration. The time left is not observed
        and a time-out stays a truncation, so the value bootstrap is unchanged."""
        limit = jax.random.randint(key, (), 1, self.cfg.episode_steps + 1, jnp.int32)
        return state.replace(episode=state.episode.replace(time_limit=limit))

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        return self._auto_reset(self._physics_step(state, action))

    def step_batch(self, state: EnvState, action: jax.Array) -> EnvState:
        """``jax.vmap(step)`` over a batch [B], with the auto-reset drawn only where it is used.

        ``step`` draws a whole new episode (DR sample, box, commands, noisy observations) for
        every env and keeps it where the env is done. Here the physics runs for all B envs, then
        the indices of the done envs are gathered into ``K = ceil(reset_fraction * B)`` slots and
        only those K new episodes are drawn and scattered back. A step with more than K done envs
        (e.g. a synchronized time-out) takes the all-envs branch of a ``lax.cond`` instead; both
        branches compute the same per-env function, so the result does not depend on K.
        """
        after = jax.vmap(self._physics_step)(state, action)  # [B]
        after = after.replace(final_obs=after.obs)
        num = int(after.done.shape[0])
        slots = min(num, max(1, int(np.ceil(self.cfg.reset_fraction * num))))
        if slots == num:
            return jax.vmap(self._auto_reset)(after)
        done = after.done > 0  # [B]

        def some(a: EnvState) -> EnvState:
            # Padding repeats index 0; an env that is not done comes back unchanged.
            (idx,) = jnp.nonzero(done, size=slots, fill_value=0)  # [K]
            rows = jax.vmap(self._auto_reset)(jax.tree.map(lambda x: x[idx], a))
            return jax.tree.map(lambda x, r: x.at[idx].set(r), a, rows)

        return jax.lax.cond(jnp.sum(done) <= slots, some, jax.vmap(self._auto_reset), after)

    def _auto_reset(self, after: EnvState) -> EnvState:
        """The state after a step: ``after`` itself, or a new episode where ``after.done``."""
        fresh = self._new_episode(
            after.carry.key, after.carry.level, episodes=after.carry.episodes, prev=after
        )
        done = after.done > 0
        pick = lambda a, b: jnp.where(done, a, b)
        # Only the fields a reset writes are selected: the rest of the MJX data (contacts,
        # constraint rows, kinematics) is recomputed from qpos / qvel by the next mjx.step.
        data = after.data.replace(**{
            k: pick(getattr(fresh.data, k), getattr(after.data, k)) for k in _RESET_DATA_FIELDS
        })
        return after.replace(
            data=data,
            params=jax.tree.map(pick, fresh.params, after.params),
            pd=jax.tree.map(pick, fresh.pd, after.pd),
            box=jax.tree.map(pick, fresh.box, after.box),
            commands=jax.tree.map(pick, fresh.commands, after.commands),
            carry=jax.tree.map(pick, fresh.carry, after.carry),
            episode=jax.tree.map(pick, fresh.episode, after.episode),
            obs=jax.tree.map(pick, fresh.obs, after.obs),
            final_obs=after.obs,
        )

    # --- episode start -------------------------------------------------------------------
    def _new_episode(
        self,
        key: jax.Array,
        level: jax.Array,
        episodes: jax.Array,
        prev: EnvState | None = None,
        force: Forced | None = None,
    ) -> EnvState:
        """A fresh episode at ``level`` (the config's fixed level if set): box, DR sample,
        initial state, commands and noise drawn from ``key``; ``prev`` (an auto-reset) lends its
        data buffers, its last-episode record and its metrics."""
        (k_next, k_box, k_dr, k_init, k_cmd, k_noise, k_obs) = jax.random.split(key, 7)
        level, beta, s_dr, s_rp = self._episode_scales(level)
        box, sample, init, commands = self._draw_episode(k_box, k_dr, k_init, k_cmd, beta, s_dr,
                                                         force)
        params = apply_dr(self._write_box(self._base_params, box), sample, self.ids,
                          self._nominal.trunk_mass)
        pd = _pd_params(sample)
        qpos, qvel = self._initial_pose(commands, init)
        data = self._fresh_data(prev, qpos, qvel)
        noise = ob.sample_episode_noise(k_noise, self.cfg.noise)
        zeros4 = jnp.zeros(4)
        episode = self._fresh_episode(init, sample, s_dr, s_rp, noise, zeros4)
        carry = _fresh_carry(k_next, level, episodes, box, prev)
        obs = self._observe(k_obs, qpos, qvel, box, commands, episode, zeros4)
        zero = jnp.zeros((), jnp.float32)
        metrics = prev.metrics if prev is not None else mt.zero_metrics()
        return EnvState(
            data=data, params=params, pd=pd, box=box, commands=commands, carry=carry,
            episode=episode, obs=obs, final_obs=obs, reward=zero, done=zero, truncation=zero,
            metrics=metrics,
        )

    def _episode_scales(
        self, level: jax.Array
    ) -> tuple[jax.Array, jax.Array, jax.Array | float, jax.Array | float]:
        """(level, beta, s_dr, s_rp) of a new episode: the fixed level if the config sets one,
        beta = beta(level) (section III-D spacing), the variant's DR / RP scales at beta unless
        the config forces them."""
        cfg = self.cfg
        if cfg.fixed_level is not None:
            level = jnp.asarray(cfg.fixed_level, jnp.int32)
        beta = cur.beta_of(level, cfg.curriculum)
        s_dr = cur.dr_scale(beta, self.variant) if cfg.dr_scale is None else cfg.dr_scale
        s_rp = (cur.penalty_scale(beta, self.variant) if cfg.penalty_scale is None
                else cfg.penalty_scale)
        return level, beta, s_dr, s_rp

    def _draw_episode(
        self, k_box: jax.Array, k_dr: jax.Array, k_init: jax.Array, k_cmd: jax.Array,
        beta: jax.Array, s_dr: jax.Array | float, force: Forced | None,
    ) -> tuple[tr.Box, dr.DRSample, dr.InitSample, cmd.Commands]:
        """The episode's draws, each from its own key: the box at ``beta``, the DR sample and
        the initial-state noise at DR scale ``s_dr``, the waypoints and target speed; ``force``
        (reset_with) overrides the box height / orientation and the target speed where set."""
        cfg = self.cfg
        box = tr.sample_box(k_box, beta, cfg.terrain)
        if force is not None:
            box = _force_box(box, force)
        sample = dr.sample_dr(k_dr, cfg.dr, self._nominal, s_dr)
        init = dr.sample_initial_state(k_init, cfg.dr, self._nominal, s_dr)
        commands = cmd.sample_commands(k_cmd, box, cfg.commands)
        if force is not None:
            commands = commands.replace(
                v_target=jnp.where(force.v_target >= 0, force.v_target, commands.v_target)
            )
        return box, sample, init, commands

    def _initial_pose(
        self, commands: cmd.Commands, init: dr.InitSample
    ) -> tuple[jax.Array, jax.Array]:
        """qpos [19], qvel [18] of a new episode: at the start point, facing the first waypoint,
        plus the Table V yaw / roll / pitch noise and the initial joint / trunk velocities.

            yaw_0 = atan2(w_0y - p_y, w_0x - p_x) + dyaw
        """
        to_goal = commands.waypoints[0] - commands.start
        yaw0 = jnp.arctan2(to_goal[1], to_goal[0]) + init.yaw
        quat = ob.euler_to_quat(init.roll, init.pitch, yaw0)
        qpos = jnp.concatenate([
            jnp.stack([commands.start[0], commands.start[1], jnp.asarray(self.cfg.start_height)]),
            quat, init.joint_pos,
        ])
        # qvel[:3] of a free joint is the world-frame linear velocity, qvel[3:6] the body-frame
        # angular velocity.
        qvel = jnp.concatenate([init.lin_vel, init.ang_vel, init.joint_vel])
        return qpos, qvel

    def _fresh_episode(
        self, init: dr.InitSample, sample: dr.DRSample, s_dr: jax.Array | float,
        s_rp: jax.Array | float, noise: ob.EpisodeNoise, zeros4: jax.Array,
    ) -> Episode:
        """The per-episode record at step 0 (no action yet, feet in the air for 0 s)."""
        return Episode(
            step=jnp.asarray(0, jnp.int32),
            time_limit=jnp.asarray(self.cfg.episode_steps, jnp.int32),
            last_action=jnp.zeros(12),
            qd_prev=init.joint_vel,
            air_time=zeros4,
            foot_pos_prev=jnp.zeros((4, 3)),
            dr_scale=jnp.asarray(s_dr, jnp.float32),
            penalty_scale=jnp.asarray(s_rp, jnp.float32),
            delay_prob=sample.delay_prob,
            push_scale=sample.push_scale,
            episode_noise=noise,
            box_touched=jnp.asarray(False),
        )

    def _fresh_data(self, prev: EnvState | None, qpos: jax.Array, qvel: jax.Array) -> Any:
        """Data for a new episode: the fields in ``_RESET_DATA_FIELDS`` rewritten.

        Derived quantities (xpos, contacts) are recomputed by the first ``mjx.step``, so no
        ``mjx.forward`` is needed here; observations at reset are computed from qpos directly.
        """
        d = prev.data if prev is not None else self.sim.make_data()
        return d.replace(
            qpos=qpos, qvel=qvel, time=jnp.zeros_like(d.time),
            qacc_warmstart=jnp.zeros_like(d.qacc_warmstart), ctrl=jnp.zeros_like(d.ctrl),
        )

    def _write_box(self, p: PhysicsParams, box: tr.Box) -> PhysicsParams:
        if self.cfg.sim.terrain == "hfield":
            return p.replace(hfield_data=tr.render_hfield(box, self._hgrid, self.cfg.terrain))
        size, pos = tr.box_geom_fields(box, p.geom_size, p.geom_pos, self.ids.box_geom)
        return p.replace(geom_size=size, geom_pos=pos)

    # --- observations --------------------------------------------------------------------
    def _proprio(self, qpos: jax.Array, qvel: jax.Array, box: tr.Box, commands: cmd.Commands,
                 episode: Episode, contacts: jax.Array) -> ob.Proprio:
        quat = qpos[3:7]
        rot = ob.quat_to_mat(quat)
        yaw = ob.yaw_of(quat)
        h_world = cmd.target_heading(commands, qpos[:2])
        ground = tr.height_at(qpos[:2], box)
        return ob.Proprio(
            joint_pos=qpos[7:] - self._q_nom,
            joint_vel=qvel[6:],
            last_action=episode.last_action,
            ang_vel=qvel[3:6],
            gravity=ob.projected_gravity(quat),
            heading=ob.to_yaw_frame(h_world, yaw),
            v_target=commands.v_target,
            lin_vel=rot.T @ qvel[:3],
            height=qpos[2] - ground,
            contacts=contacts,
        )

    def _observe(self, key: jax.Array, qpos: jax.Array, qvel: jax.Array, box: tr.Box,
                 commands: cmd.Commands, episode: Episode,
                 contacts: jax.Array) -> dict[str, jax.Array]:
        k_p, k_m = jax.random.split(key)
        p = self._proprio(qpos, qvel, box, commands, episode, contacts)
        quat = qpos[3:7]
        yaw = ob.yaw_of(quat)
        lidar = qpos[:3] + ob.quat_to_mat(quat) @ jnp.asarray(
            self.sim.mj_model.site_pos[self.ids.lidar_site], jnp.float32
        )
        tcfg = self.cfg.terrain
        clean_map = tr.height_map(box, lidar[:2], yaw, qpos[2], tcfg)
        # The actor's grid is shifted by the episode's XY offset (in the yaw frame).
        off = self._offsets + episode.episode_noise.map_xy_offset
        pts = tr.map_points(lidar[:2], yaw, off)
        shifted = tr.height_at(pts, box) - (qpos[2] if tcfg.map_relative_to_trunk else 0.0)
        actor_map = ob.noisy_height_map(k_m, shifted, self._offsets, episode.episode_noise,
                                        self.cfg.noise)
        noisy = ob.noisy_proprio(k_p, p, self.cfg.noise)
        return {
            "actor": jnp.concatenate([ob.actor_vector(noisy, self._vel_limit), actor_map]),
            "critic": jnp.concatenate([ob.critic_vector(p, self._vel_limit), clean_map]),
        }

    # --- one control step ----------------------------------------------------------------
    def _contacts(
        self, r: Readout, qpos: jax.Array, box: tr.Box
    ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        """Foot contact flags [4], trunk/lidar-box contact [], trunk/lidar-ground contact [],
        and whether any thigh / shin capsule touches the terrain [] (the box, by default)."""
        feet = r.foot_terrain.astype(jnp.float32)
        legs = jnp.any(r.leg_terrain) if self.cfg.sim.leg_collision != "off" else jnp.asarray(False)
        if self.cfg.sim.terrain == "hfield":
            # One heightfield: the box is wherever the terrain is raised.
            hit = jnp.any(r.body_terrain)
            ground_hit = hit & (tr.height_at(qpos[:2], box) <= 0)
            return feet, hit & ~ground_hit, ground_hit, legs
        return feet, jnp.any(r.body_box), jnp.any(r.body_floor), legs

    def _geom_depth(self, r: Readout, geom_size: jax.Array, box: tr.Box) -> jax.Array:
        """Depth [G] of each penalized geom below the terrain under it (m, >= 0).

        depth_g = max over the segment ends e of max(h(e_xy) - (e_z - r_g), 0), where the ends are
        c_g +- l_g * z_g (centre, half-length l and axis z of a capsule; a sphere's ends are its
        centre). A geom pushed a few mm into the box side keeps its ends outside the footprint.
        """
        centre, axis = r.geom_pos, r.geom_zaxis  # [G, 3], [G, 3]
        size = geom_size[self._collide]  # [G, 3]
        half = (size[:, 1] * self._capsule)[:, None]  # [G, 1]
        ends = jnp.stack([centre + half * axis, centre - half * axis])  # [2, G, 3]
        depth = tr.height_at(ends[..., :2], box) - (ends[..., 2] - size[:, 0])  # [2, G]
        return jnp.maximum(depth.max(axis=0), 0.0)

    def _physics_step(self, state: EnvState, action: jax.Array) -> EnvState:
        """One control step, without the auto-reset: the physics (guarded to finite values),
        the rewards, the episode's end, the curriculum on it, the next observations, the
        step's metrics."""
        cfg = self.cfg
        carry, ep = state.carry, state.episode
        key, k_delay, k_push, k_obs = jax.random.split(carry.key, 4)
        data, qpos, qvel, tau, readout, finite = self._simulate(state, action, k_delay, k_push)
        feet_contact, box_hit, floor_hit, leg_hit = self._contacts(readout, data.qpos, state.box)
        box = state.box
        commands, reached = cmd.advance(state.commands, qpos[:2], cfg.commands)

        inputs, rot, foot_pos, air = self._reward_inputs(
            state, qpos, qvel, tau, readout, finite, feet_contact, box_hit, commands, reached,
            action)
        gravity = inputs.gravity_body
        reward, terms = rw.compute_rewards(inputs, cfg.rewards, ep.penalty_scale)
        # Finite physics can still give a non-finite term (e.g. a huge push squared): such a
        # step is handled like non-finite physics (terms and reward 0, the episode ended and
        # reset, counted in env/nan_resets).
        finite = finite & jnp.all(jnp.stack([jnp.isfinite(v) for v in (reward, *terms.values())]))
        terms = {k: jnp.where(finite, v, 0.0) for k, v in terms.items()}
        clipped = cfg.rewards.clip_negative & (sum(terms.values()) < 0.0)

        step = ep.step + 1
        success = commands.index >= cmd.NUM_WAYPOINTS
        ends = self._ends(state, qpos, rot, gravity, floor_hit, box_hit, finite, success, step)
        fell, box_fail, timeout, done = ends.fell, ends.box_fail, ends.timeout, ends.done
        reward = jnp.where(finite, reward, 0.0)

        touched = ep.box_touched | (box_hit & finite)
        carry, promoted, demoted, ok_success = self._carry_after_step(
            carry, key, ends, success, commands, box, touched)
        ep = ep.replace(step=step, last_action=action, qd_prev=qvel[6:], air_time=air,
                        foot_pos_prev=foot_pos, box_touched=touched)
        obs = self._observe(k_obs, qpos, qvel, box, commands, ep, feet_contact)
        metrics = mt.step_metrics(
            terms, cur.beta_of(carry.level, cfg.curriculum), promoted, demoted, done, ok_success,
            fell, box_fail, timeout, commands.index, finite, leg_hit, box_hit, clipped,
            ep.dr_scale, ep.penalty_scale,
        ) | mt.episode_diagnostics(
            done, ok_success, fell, box_fail, timeout, promoted, demoted, touched, box.height,
            cur.curriculum_gate(commands.v_target, box.at_max_height),
        )
        f = lambda x: jnp.asarray(x, jnp.float32)
        return state.replace(
            data=data.replace(qpos=qpos, qvel=qvel), commands=commands, carry=carry,
            episode=ep, obs=obs,
            reward=reward, done=f(done), truncation=f(timeout), metrics=metrics,
        )

    def _simulate(
        self, state: EnvState, action: jax.Array, k_delay: jax.Array, k_push: jax.Array
    ) -> tuple[Any, jax.Array, jax.Array, jax.Array, Readout, jax.Array]:
        """The physics of one control step: the action delayed with the episode's probability
        (Table V), the PD-driven sim steps (eq. 1), the random push on the trunk velocity.

        Returns (data, qpos [19], qvel [18], tau [12], readout, finite []): ``data`` as the sim
        left it, qpos / qvel / tau guarded: where the physics is non-finite or non-physical
        (finite False), the previous qpos, zero qvel and zero torque."""
        cfg, ep = self.cfg, state.episode
        # No clip here: the policy bounds its actions (NetworkConfig.action_bound) and the
        # joint ranges bound the targets (parkour.physics.mjx.joint_target).
        applied = dr.delay_action(k_delay, action, ep.last_action, ep.delay_prob)
        data, tau, readout = self.sim.step(state.params, state.data, applied, state.pd)
        new_v, _ = dr.maybe_push(k_push, data.qvel[:3], cfg.dr, ep.push_scale, self.dt)
        data = data.replace(qvel=data.qvel.at[:3].set(new_v))
        qpos, qvel = data.qpos, data.qvel
        # physical: |v_trunk| <= max_trunk_speed and max_j |qd_j| <= max_joint_speed (False
        # for NaN): a finite blow-up is handled as non-finite physics
        physical = ((jnp.linalg.norm(qvel[:3]) <= cfg.max_trunk_speed)
                    & (jnp.max(jnp.abs(qvel[6:])) <= cfg.max_joint_speed))
        finite = jnp.all(jnp.isfinite(qpos)) & jnp.all(jnp.isfinite(qvel)) & physical
        # Replace non-finite (or non-physical) physics by the previous state's values so every
        # later number is finite and plausible; the env is then ended and reset (counted in
        # metrics["env/nan_resets"]).
        qpos = jnp.where(finite, qpos, state.data.qpos)
        qvel = jnp.where(finite, qvel, jnp.zeros_like(qvel))
        tau = jnp.where(finite, tau, 0.0)
        return data, qpos, qvel, tau, readout, finite

    def _ends(
        self, state: EnvState, qpos: jax.Array, rot: jax.Array, gravity: jax.Array,
        floor_hit: jax.Array, box_hit: jax.Array, finite: jax.Array, success: jax.Array,
        step: jax.Array,
    ) -> term.Ends:
        """How the episode ends this step (:mod:`parkour.task.terminations`): the fall height is
        measured from the config's fall reference under the trunk (radius, half-length of this
        episode's trunk geom, its heading ``rot[:2, 0]``)."""
        cfg = self.cfg
        trunk = state.params.geom_size[self.ids.trunk_geom]  # [3] radius, half-length, -
        fall_ref = term.fall_reference(qpos[:2], rot[:2, 0], trunk[0], trunk[1], state.box,
                                       cfg.fall_reference)
        return term.episode_ends(gravity, qpos[2], fall_ref, floor_hit, box_hit, finite, success,
                                 step, state.episode.time_limit, cfg)

    def _carry_after_step(
        self, carry: Carry, key: jax.Array, ends: term.Ends, success: jax.Array,
        commands: cmd.Commands, box: tr.Box, touched: jax.Array,
    ) -> tuple[Carry, jax.Array, jax.Array, jax.Array]:
        """The carry after a step: the next key, the level moved by the curriculum (eq. 4 / 5;
        ``touched``: the episode's trunk / lidar touched the box, for
        ``CurriculumConfig.promote_touched``) where the episode ended (pinned levels never move),
        and the finished episode's record.
        Returns (carry, promoted [], demoted [], ok_success []: all waypoints, no termination)."""
        cfg, done = self.cfg, ends.done
        level, promoted, demoted = cur.update_on_done(
            carry.level, done, commands.index, commands.progress, commands.path_length,
            ends.timeout, commands.v_target, box.at_max_height, cfg.curriculum, touched,
        )
        if cfg.fixed_level is not None:
            level = carry.level
        ok_success = success & ~ends.terminated
        carry = carry.replace(
            key=key, level=level,
            last_waypoints=jnp.where(done, commands.index, carry.last_waypoints),
            last_success=jnp.where(done, ok_success.astype(jnp.float32), carry.last_success),
            last_height=jnp.where(done, box.height, carry.last_height),
            last_orientation=jnp.where(done, box.orientation, carry.last_orientation),
            episodes=carry.episodes + done.astype(jnp.int32),
        )
        return carry, promoted, demoted, ok_success

    def _reward_inputs(
        self, state: EnvState, qpos: jax.Array, qvel: jax.Array, tau: jax.Array,
        readout: Readout, finite: jax.Array, feet_contact: jax.Array, box_hit: jax.Array,
        commands: cmd.Commands, reached: jax.Array, action: jax.Array,
    ) -> tuple[rw.RewardInputs, jax.Array, jax.Array, jax.Array]:
        """What the reward terms read after a control step (the state after the physics,
        guarded to finite values), and the trunk rotation [3, 3], foot positions [4, 3] and air
        times [4] the step carries on. Foot clearance = z_foot - r_foot - h(xy_foot); foot
        speed = |xy_foot - xy_foot_prev| / dt (0 on an episode's first step)."""
        ep, box, dt = state.episode, state.box, self.dt
        quat = qpos[3:7]
        rot = ob.quat_to_mat(quat)
        gravity = ob.projected_gravity(quat)
        foot_pos = jnp.where(finite, readout.foot_pos, ep.foot_pos_prev)  # [4, 3]
        foot_r = state.params.geom_size[np.asarray(self.ids.foot_geoms), 0]
        foot_ground = tr.height_at(foot_pos[:, :2], box)
        clearance = foot_pos[:, 2] - foot_r - foot_ground
        foot_speed = jnp.linalg.norm(foot_pos[:, :2] - ep.foot_pos_prev[:, :2], axis=-1) / dt
        foot_speed = jnp.where(ep.step == 0, 0.0, foot_speed)
        air = jnp.where(feet_contact > 0, 0.0, ep.air_time + dt)
        depth = jnp.where(finite, self._geom_depth(readout, state.params.geom_size, box), 0.0)
        ground = tr.height_at(qpos[:2], box)
        height = qpos[2] - ground
        fwd = rot[:2, 0] / jnp.maximum(jnp.linalg.norm(rot[:2, 0]), 1e-6)
        h_t = cmd.target_heading(state.commands, qpos[:2])
        inputs = rw.RewardInputs(
            lin_vel_world=qvel[:3], ang_vel_body=qvel[3:6], gravity_body=gravity,
            forward_xy=fwd, heading_target=h_t, v_target=commands.v_target, q=qpos[7:],
            qd=qvel[6:], qd_prev=ep.qd_prev, joint_range=self._jrange,
            vel_limit=self._vel_limit, torque=tau, action=action, last_action=ep.last_action,
            air_time=air, contacts=feet_contact, foot_clearance=clearance,
            foot_speed_xy=foot_speed, base_height=height, penetration=depth,
            body_box_contact=box_hit.astype(jnp.float32),
            goal_reached=reached.astype(jnp.float32), dt=dt,
        )
        return inputs, rot, foot_pos, air

    # --- optional trainer hooks (parkour.ppo.protocol) --------------------------------------
    def migrate_state(self, saved: dict[str, Any]) -> dict[str, Any]:
        """Read checkpoints of earlier env-state layouts:

        - before the env state was split into carry and episode, one ``info`` record held the
          fields of both :class:`Carry` and :class:`Episode`: split it by field name;
        - before ``Episode.box_touched`` existed: the running episodes start it at False (they
          count as untouched until their next box contact).

        Any other layout is returned unchanged."""
        if "info" in saved and "carry" not in saved:
            info = dict(saved["info"])
            carry = {f.name: info.pop(f.name) for f in dataclasses.fields(Carry)}
            episode = {f.name: info.pop(f.name) for f in dataclasses.fields(Episode)
                       if f.name in info}
            if info:
                raise KeyError(f"unknown env-state fields {sorted(info)}")
            rest = {k: v for k, v in saved.items() if k != "info"}
            saved = {**rest, "carry": carry, "episode": episode}
        ep = saved.get("episode")
        if isinstance(ep, dict) and "box_touched" not in ep and "step" in ep:
            saved = {**saved, "episode": {**ep, "box_touched": np.zeros(np.shape(ep["step"]),
                                                                         bool)}}
        return saved

    count_metrics: tuple[str, ...] = mt.EVENT_METRICS

    def summary_fields(self, state: EnvState) -> dict[str, jax.Array]:
        """Per-env fields [B] the trainer gathers after each rollout."""
        return {"level": state.carry.level}

    def summarize(self, fields: dict[str, jax.Array]) -> dict[str, jax.Array]:
        """Curriculum summary over the whole batch: beta mean / min / max and a 10-bin
        histogram of beta (fraction of envs per bin, ``curriculum/beta_hist/<k>``)."""
        level = fields["level"]
        m = cur.curriculum_metrics(level, jnp.zeros_like(level, bool), jnp.zeros_like(level, bool),
                                   self.cfg.curriculum)
        out = {k: m[k] for k in ("curriculum/beta_mean", "curriculum/beta_min",
                                 "curriculum/beta_max")}
        hist = cur.beta_histogram(cur.beta_of(level, self.cfg.curriculum)) / level.shape[0]
        out.update({f"curriculum/beta_hist/{k}": hist[k] for k in range(hist.shape[0])})
        return out
