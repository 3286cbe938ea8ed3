"""Humanoid domain (dm_control `suite/humanoid.py`): stand, walk, run.

The default (pure_state=False) observation: joint angles, head height, extremities in
the torso frame, torso vertical orientation, centre-of-mass velocity and qvel.

Known physics deviation (MuJoCo Warp, not this module): for a capsule-floor contact MuJoCo C
takes the capsule axis projected on the floor as the first tangent of the contact frame,
while Warp falls back to a fixed world axis when that projection is shorter than 0.5 (the
capsule is steeper than 60 degrees). With dm_control's pyramidal friction cones the pyramid
then points another way, so trajectories drift apart (max |qpos| error 0.4 after 20 control
steps in tests/test_parity.py; 7e-5 on the same states with elliptic cones).
"""

import jax.numpy as jnp
import mujoco
import numpy as np

from envs import core, rewards

# Height of head above which stand reward is 1.
_STAND_HEIGHT = 1.4

# Horizontal speeds above which move reward is 1.
_WALK_SPEED = 1
_RUN_SPEED = 10


class _Humanoid(core.Task):
    """dm_control's `Humanoid(move_speed, pure_state=False)` task."""

    move_speed: float
    n_substeps = 5  # dm_control: control timestep 0.025 s, physics timestep 0.005 s
    # Random-action rollouts peak at 9 contacts and 37 constraint rows per world; a contact
    # with the floor (condim 3, pyramidal cone) takes 4 rows, each active joint limit 1.
    # The bounds leave room for a humanoid lying flat (two contacts per floor capsule).
    contacts_per_world = 32
    constraints_per_world = 128

    def __init__(self):
        super().__init__()
        m = self.model
        body = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        self._torso = body("torso")
        self._head = body("head")
        self._extremities = np.array([body(side + limb) for side in ("left_", "right_")
                                      for limb in ("hand", "foot")])
        sensor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "torso_subtreelinvel")
        self._com_vel_adr = int(m.sensor_adr[sensor])

    def initialize(self, physics, keys):
        # dm_control resamples a random configuration until it is contact-free
        # (`while penetrating:` with `physics.data.ncon > 0`); qvel stays zero.
        return physics.sample_without_contact(keys, physics.randomized_joints)

    # dm_control's humanoid Physics helpers.
    def torso_upright(self, data):
        return data.xmat[self._torso, 2, 2]

    def head_height(self, data):
        return data.xpos[self._head, 2]

    def center_of_mass_velocity(self, data):
        return data.sensordata[self._com_vel_adr:self._com_vel_adr + 3]

    def torso_vertical_orientation(self, data):
        return data.xmat[self._torso, 2, :]  # zx, zy, zz

    def joint_angles(self, data):
        return data.qpos[7:]  # skip the 7 DoFs of the free root joint

    def extremities(self, data):
        """Hand and foot positions relative to the torso, in the torso frame."""
        torso_frame = data.xmat[self._torso]
        torso_to_limb = data.xpos[self._extremities] - data.xpos[self._torso]
        return jnp.ravel(torso_to_limb @ torso_frame)  # row vector . frame, as dm_control

    def observation(self, data):
        return {
            "joint_angles": self.joint_angles(data),
            "head_height": self.head_height(data),
            "extremities": self.extremities(data),
            "torso_vertical": self.torso_vertical_orientation(data),
            "com_velocity": self.center_of_mass_velocity(data),
            "velocity": data.qvel,
        }

    def reward(self, data):
        standing = rewards.tolerance(self.head_height(data), bounds=(_STAND_HEIGHT, float("inf")),
                                     margin=_STAND_HEIGHT / 4)
        upright = rewards.tolerance(self.torso_upright(data), bounds=(0.9, float("inf")),
                                    sigmoid="linear", margin=1.9, value_at_margin=0)
        stand_reward = standing * upright
        small_control = rewards.tolerance(data.ctrl, margin=1, value_at_margin=0,
                                          sigmoid="quadratic").mean()
        small_control = (4 + small_control) / 5
        horizontal_velocity = self.center_of_mass_velocity(data)[:2]
        if self.move_speed == 0:
            dont_move = rewards.tolerance(horizontal_velocity, margin=2).mean()
            return small_control * stand_reward * dont_move
        com_velocity = jnp.linalg.norm(horizontal_velocity)
        move = rewards.tolerance(com_velocity, bounds=(self.move_speed, float("inf")),
                                 margin=self.move_speed, value_at_margin=0, sigmoid="linear")
        move = (5 * move + 1) / 6
        return small_control * stand_reward * move


class Stand(_Humanoid):
    name = "humanoid_stand"
    suite = ("humanoid", "stand")
    move_speed = 0


class Walk(_Humanoid):
    name = "humanoid_walk"
    suite = ("humanoid", "walk")
    move_speed = _WALK_SPEED


class Run(_Humanoid):
    name = "humanoid_run"
    suite = ("humanoid", "run")
    move_speed = _RUN_SPEED


TASKS = {"humanoid_stand": Stand, "humanoid_walk": Walk, "humanoid_run": Run}
