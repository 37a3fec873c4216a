"""Every value the paper states, read from ``preset("paper")`` and checked against the paper's
own numbers, transcribed here from its text and tables (../shared/seed; not from the code):
Table II, eq. 1, the curriculum of section III-D, Table III (all 17 rows), Table IV and Table V.
Change one value in the code's defaults and the matching line here fails."""

import jax.numpy as jnp
import pytest

from parkour.task import config as tc
from parkour.task import metrics as mt
from parkour.task import rewards as rw
from parkour.training.config import preset
from tests.task.test_env import _inputs

PAPER = preset("paper")

TABLE_II = {  # Hyperparameter: value
    "Batch Size": 480_000, "Learning Rate": 0.0004, "Training steps": 3_000_000_000,
    "Number of Parallel Environments": 8000, "Minibatch Size": 48_000,
    "Discount Factor": 0.99, "Number of Updates Per Batch": 10, "Entropy Cost": 0.0007,
    "lambda_GAE": 0.8, "eps_clip": 0.2,
}

TABLE_III = {  # Name: coefficient (all multiplied by dt = 0.02 s)
    "Vertical Velocity Penalty": 2, "Pitch/Roll Angular Velocity Penalty": 0.05,
    "Pitch/Roll Angular Position Penalty": 10.0, "Joint Position Limit Penalty": 100.0,
    "Joint Velocity Penalty": 5.0, "Joint Acceleration Penalty": 0.00000025,
    "Joint Torque Penalty": 0.0002, "Action Rate Penalty": 0.1, "Air Time Penalty": 1.0,
    "Base Height Penalty": 30.0, "Symmetry Air Penalty": 1.0, "Feet Clearance Penalty": 3.0,
    "Geometry Below Ground Penalty": 100.0, "Yaw Angular Velocity Penalty": 0.4,
    "Front Heading Penalty": 0.8, "Reached Goal Reward": 60.0, "Lidar Contact Penalty": 10.0,
}
TABLE_III_FIELD = {  # the paper's row -> the RewardConfig field that holds it
    "Vertical Velocity Penalty": "vertical_velocity",
    "Pitch/Roll Angular Velocity Penalty": "ang_vel_xy",
    "Pitch/Roll Angular Position Penalty": "orientation",
    "Joint Position Limit Penalty": "joint_limits", "Joint Velocity Penalty": "joint_velocity",
    "Joint Acceleration Penalty": "joint_acceleration", "Joint Torque Penalty": "torque",
    "Action Rate Penalty": "action_rate", "Air Time Penalty": "air_time",
    "Base Height Penalty": "base_height", "Symmetry Air Penalty": "symmetry_air",
    "Feet Clearance Penalty": "feet_clearance", "Geometry Below Ground Penalty": "below_ground",
    "Yaw Angular Velocity Penalty": "yaw_rate", "Front Heading Penalty": "heading",
    "Reached Goal Reward": "goal_reached", "Lidar Contact Penalty": "lidar_contact",
}


def test_table_ii_learning_setup() -> None:
    p = PAPER.ppo
    got = {
        "Batch Size": p.num_envs * p.unroll_length, "Learning Rate": p.learning_rate,
        "Training steps": p.total_env_steps, "Number of Parallel Environments": p.num_envs,
        "Minibatch Size": p.num_envs * p.unroll_length // p.num_minibatches,
        "Discount Factor": p.gamma, "Number of Updates Per Batch": p.num_updates_per_batch,
        "Entropy Cost": p.entropy_cost, "lambda_GAE": p.gae_lambda, "eps_clip": p.clip_eps,
    }
    assert got == pytest.approx(TABLE_II)


def test_table_iii_all_17_coefficients() -> None:
    assert len(TABLE_III) == 17 and set(TABLE_III_FIELD) == set(TABLE_III)
    r = PAPER.env.rewards
    got = {row: getattr(r, field) for row, field in TABLE_III_FIELD.items()}
    assert got == pytest.approx(TABLE_III, rel=0, abs=0)
    # every penalty row is one reward term of the env, and nothing else is (plus eq. 3)
    assert set(TABLE_III_FIELD.values()) | {"tracking"} == set(tc.term_names())
    assert PAPER.env.sim.ctrl_dt == 0.02  # "multiplied by the simulation time step dt = 0.02"


def test_the_reward_table_is_the_single_source_of_the_terms() -> None:
    """REWARD_TERMS holds eq. 3 and each Table III row exactly once, with the paper's
    coefficient (read through the row's RewardConfig field) and its kind; the raw functions, the
    weighted terms of compute_rewards and the env's reward/<name> metrics are exactly the table's
    names, in its order."""
    table = tc.REWARD_TERMS
    assert sorted(t.source for t in table) == sorted(["eq. 3", *TABLE_III])  # each row once
    r = PAPER.env.rewards
    for t in table:
        if t.source == "eq. 3":
            assert (t.name, t.coef, t.kind, getattr(r, t.coef)) == (
                "tracking", "tracking", "tracking", 1.0)
            continue
        assert t.coef == TABLE_III_FIELD[t.source], t.source
        assert getattr(r, t.coef) == TABLE_III[t.source], t.source
        assert t.kind == ("goal" if t.source == "Reached Goal Reward" else "penalty"), t.source
    names = [t.name for t in table]
    _, terms = rw.compute_rewards(_inputs(), r, jnp.asarray(1.0))
    assert list(terms) == list(rw.FUNCTIONS) == names
    assert [m for m in mt.STEP_METRICS if m.startswith("reward/")] == [f"reward/{n}" for n in names]


def test_eq1_pd_law_and_curriculum_of_section_iii() -> None:
    sim, ter, cur = PAPER.env.sim, PAPER.env.terrain, PAPER.env.curriculum
    assert (sim.kp, sim.kd, sim.action_scale) == (20.0, 0.5, 0.3)  # eq. 1: p, d, s
    # the paper scales its action (s = 0.3) and bounds none; the preset's c = 4 (+- 1.2 rad)
    # lets a front foot reach its boxes (c = 1 caps it at 10.6 cm; docs/choices.md)
    assert PAPER.ppo.network.action_bound == 4.0
    assert ter.min_height == 0.02 and ter.min_height + ter.height_range == pytest.approx(0.45)
    assert ter.max_height_prob == 0.7  # "selected with a probability of 70 %"
    assert cur.num_levels == 200 and cur.spacing == "linear"  # delta beta = 1 / 200
    assert cur.success_fraction == 0.9  # demotion below 0.9 D
    assert PAPER.env.curriculum.variant == "dr_rp"  # the paper's method


def test_table_iv_observation_noise() -> None:
    n = PAPER.env.noise
    assert (n.joint_pos, n.joint_vel, n.ang_vel, n.gravity) == (0.01, 0.5, 0.2, 0.05)
    assert (n.map_z_offset, n.map_tilt_roll, n.map_tilt_pitch, n.map_z_std) == (
        0.005, 0.005, 0.005, 0.005)


def _range(r) -> tuple[float, float]:
    return (r.lo, r.hi)


def test_table_v_domain_randomization() -> None:
    d = PAPER.env.dr
    assert (d.action_delay_steps, d.delay_probability) == (1, 0.05)
    ranges = {  # Table V "Predefined Range" rows
        "motor_strength": (0.5, 1.5), "kp_factor": (0.8, 1.2), "kd_factor": (0.8, 1.2),
        "asymmetry": (0.98, 1.02), "joint_offset": (-0.02, 0.02),
        "trunk_mass_delta": (-2.0, 2.0), "com_offset": (-0.01, 0.01),
        "foot_radius": (0.018, 0.026), "joint_damping": (0.0, 0.1),
        "joint_armature": (0.005, 0.015), "joint_stiffness": (0.0, 0.0),
        "joint_frictionloss": (0.0, 0.4), "trunk_radius": (0.05, 0.1),
        "trunk_half_length": (0.05, 0.15), "push_vel_x": (-0.7, 0.7),
        "push_vel_y": (-0.7, 0.7), "push_vel_z": (-0.7, 0.7),
    }
    assert {k: _range(getattr(d, k)) for k in ranges} == ranges
    factors = {  # Table V "Factor" rows
        "friction_tangential": 1.0, "friction_torsional": 1.0, "friction_rolling": 1.0,
        "solref_dampratio": 0.6, "solref_timeconst": 0.5, "impratio": 1.0, "gravity_z": 0.1,
        "lidar_radius": 0.5, "init_joint_pos_noise": 0.5,
    }
    assert {k: getattr(d, k).f for k in factors} == factors
    assert _range(d.gravity_xy) == (-0.5, 0.5)  # "XY Gravity 0.5"
    assert (d.push_add_probability, d.push_add_multiplier) == (0.5, 1.5)
    init = {"init_joint_pos_offset": 0.01, "init_joint_vel": 0.5, "init_lin_vel": 0.5,
            "init_ang_vel": 0.5, "init_roll": 0.15, "init_pitch": 0.15, "init_yaw": 3.14}
    assert {k: _range(getattr(d, k)) for k in init} == {k: (-v, v) for k, v in init.items()}


# --- --semantics paper: every addition the paper does not state, off ------------------------

ADDITIONS = {  # config path -> (the project's default, the paper-literal value)
    "env.rewards.clip_negative": (True, False),
    "env.fall_reference": ("footprint", "terrain"),
    "env.terminate_on_box_contact": (False, True),
    "env.commands.stand_prob": (0.05, 0.0),
    "ppo.stagger_start": (True, False),
    "ppo.obs_clip": (100.0, None),
    "semantics": ("project", "paper"),
}


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


@pytest.mark.parametrize("name", ["paper", "cpu", "climb"])
def test_paper_semantics_turn_off_exactly_the_listed_additions(name) -> None:
    """``--semantics paper`` on any preset changes the listed switches, each to the paper's
    reading, and nothing else; the documented list in docs/choices.md names each one."""
    from pathlib import Path

    from parkour.training.config import base_config, to_dict

    project, rest = base_config(["--preset", name, "--seeds", "2"])
    literal, rest2 = base_config(["--semantics", "paper", "--preset", name, "--seeds", "2"])
    assert rest == rest2 == ["--seeds", "2"]
    a, b = _flat(to_dict(project)), _flat(to_dict(literal))
    changed = {k: (a[k], b[k]) for k in a if a[k] != b[k]}
    assert changed == ADDITIONS
    doc = (Path(__file__).resolve().parents[2] / "docs" / "choices.md").read_text()
    section = doc[doc.index("## Paper semantics"):]
    for path in ADDITIONS:
        if path != "semantics":
            assert f"`{path.split('.', 1)[1]}`" in section, path
    with pytest.raises(ValueError, match="unknown semantics 'literal'; valid: project, paper"):
        base_config(["--semantics", "literal"])
