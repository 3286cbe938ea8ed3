"""Planar walker domain (dm_control `suite/walker.py`): stand, walk, run."""

import mujoco

from envs import core, rewards

_CONTROL_TIMESTEP = 0.025

# Minimal height of torso over foot above which stand reward is 1.
_STAND_HEIGHT = 1.2

# Horizontal speeds (meters/second) above which move reward is 1.
_WALK_SPEED = 1
_RUN_SPEED = 8


class PlanarWalker(core.Task):
    """dm_control's `PlanarWalker`; `move_speed` 0 rewards standing only."""

    move_speed: float
    n_substeps = 10  # dm_control: control timestep 0.025 s / physics timestep 0.0025 s
    # Only the floor collides (the body geoms have conaffinity 0): 7 capsules on a
    # plane make at most 14 contacts of 4 pyramidal rows each, plus 6 joint limits.
    contacts_per_world = 16
    constraints_per_world = 80

    def __init__(self):
        super().__init__()
        m = self.model
        assert round(_CONTROL_TIMESTEP / m.opt.timestep) == self.n_substeps
        self._torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
        self._subtreelinvel_adr = m.sensor_adr[
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "torso_subtreelinvel")]

    def initialize(self, physics, keys):
        # dm_control: randomize_limited_and_rotational_joints, then forward; no settling
        # and no penetration check.
        return physics.forward(physics.randomized_joints(keys))

    # dm_control's walker `Physics` helpers, on one world's data.
    def torso_upright(self, data):
        """Projection from the torso's z-axis to the world's z-axis (xmat 'zz')."""
        return data.xmat[self._torso, 2, 2]

    def torso_height(self, data):
        return data.xpos[self._torso, 2]

    def horizontal_velocity(self, data):
        """Horizontal velocity of the torso subtree's centre of mass."""
        return data.sensordata[self._subtreelinvel_adr]

    def orientations(self, data):
        """Planar orientations of all bodies: xmat 'xx' and 'xz' of bodies 1.."""
        return data.xmat[1:, 0, ::2].ravel()  # [xx, xz] per body

    def observation(self, data):
        return {
            "orientations": self.orientations(data),
            "height": self.torso_height(data),
            "velocity": data.qvel,
        }

    def reward(self, data):
        standing = rewards.tolerance(self.torso_height(data),
                                     bounds=(_STAND_HEIGHT, float("inf")),
                                     margin=_STAND_HEIGHT / 2)
        upright = (1 + self.torso_upright(data)) / 2
        stand_reward = (3 * standing + upright) / 4
        if self.move_speed == 0:
            return stand_reward
        move_reward = rewards.tolerance(self.horizontal_velocity(data),
                                        bounds=(self.move_speed, float("inf")),
                                        margin=self.move_speed / 2,
                                        value_at_margin=0.5,
                                        sigmoid="linear")
        return stand_reward * (5 * move_reward + 1) / 6


class Stand(PlanarWalker):
    name = "walker_stand"
    suite = ("walker", "stand")
    move_speed = 0


class Walk(PlanarWalker):
    name = "walker_walk"
    suite = ("walker", "walk")
    move_speed = _WALK_SPEED


class Run(PlanarWalker):
    name = "walker_run"
    suite = ("walker", "run")
    move_speed = _RUN_SPEED


TASKS = {"walker_stand": Stand, "walker_walk": Walk, "walker_run": Run}
