"""Hopper domain (dm_control `suite/hopper.py`): stand, hop."""

import jax.numpy as jnp
import mujoco

from envs import core, rewards

_CONTROL_TIMESTEP = 0.02

# Minimal height of torso over foot above which stand reward is 1.
_STAND_HEIGHT = 0.6

# Hopping speed above which hop reward is 1.
_HOP_SPEED = 2


class Hopper(core.Task):
    """dm_control's `Hopper`: balance upright (`hopping` False) or hop forward."""

    hopping: bool
    n_substeps = 4  # dm_control: control timestep 0.02 s / physics timestep 0.005 s
    # The floor and the non-adjacent body geoms collide; random rollouts peak near 6
    # contacts (25 rows), so these leave ample room (4 pyramidal rows per contact).
    contacts_per_world = 16
    constraints_per_world = 96

    def __init__(self):
        super().__init__()
        m = self.model
        assert round(_CONTROL_TIMESTEP / m.opt.timestep) == self.n_substeps
        body = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        sensor_adr = lambda name: m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, name)]
        self._torso, self._foot = body("torso"), body("foot")
        self._speed_adr = sensor_adr("torso_subtreelinvel")
        self._touch_adr = jnp.array([sensor_adr("touch_toe"), sensor_adr("touch_heel")])

    def initialize(self, physics, keys):
        # dm_control: randomize_limited_and_rotational_joints, then forward; no settling
        # and no penetration check.
        return physics.forward(physics.randomized_joints(keys))

    # dm_control's hopper `Physics` helpers, on one world's data.
    def height(self, data):
        """Height of the torso's centre of mass over the foot's."""
        return data.xipos[self._torso, 2] - data.xipos[self._foot, 2]

    def speed(self, data):
        """Horizontal speed of the torso subtree's centre of mass."""
        return data.sensordata[self._speed_adr]

    def touch(self, data):
        """The two foot touch sensors, log1p-squashed."""
        return jnp.log1p(data.sensordata[self._touch_adr])

    def observation(self, data):
        return {
            # Ignores horizontal position to maintain translational invariance.
            "position": data.qpos[1:],
            "velocity": data.qvel,
            "touch": self.touch(data),
        }

    def reward(self, data):
        standing = rewards.tolerance(self.height(data), (_STAND_HEIGHT, 2))
        if self.hopping:
            hopping = rewards.tolerance(self.speed(data),
                                        bounds=(_HOP_SPEED, float("inf")),
                                        margin=_HOP_SPEED / 2,
                                        value_at_margin=0.5,
                                        sigmoid="linear")
            return standing * hopping
        small_control = rewards.tolerance(data.ctrl, margin=1, value_at_margin=0,
                                          sigmoid="quadratic").mean()
        small_control = (small_control + 4) / 5
        return standing * small_control


class Stand(Hopper):
    name = "hopper_stand"
    suite = ("hopper", "stand")
    hopping = False


class Hop(Hopper):
    name = "hopper_hop"
    suite = ("hopper", "hop")
    hopping = True


TASKS = {"hopper_stand": Stand, "hopper_hop": Hop}
