"""Pendulum domain (dm_control `suite/pendulum.py`): swingup."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs import core, rewards

_ANGLE_BOUND = 8
_COSINE_BOUND = np.cos(np.deg2rad(_ANGLE_BOUND))


class SwingUp(core.Task):
    name = "pendulum_swingup"
    suite = ("pendulum", "swingup")
    n_substeps = 1  # dm_control: control timestep = physics timestep = 0.02 s
    contacts_per_world = 1  # the model disables contacts
    constraints_per_world = 4  # and has no limits or equalities

    def __init__(self):
        super().__init__()
        m = self.model
        self._hinge = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "hinge")]
        self._hinge_dof = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "hinge")]
        self._pole = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "pole")

    def build_model(self):
        # The XML enables energy computation, which MJX rejects and no task reads.
        return core.disable_energy(core.load_suite_model(self.suite[0]))

    def initialize(self, physics, keys):
        # pole at a uniformly random angle in [-pi, pi), at rest
        qpos0 = jnp.asarray(self.model.qpos0, jnp.float32)
        qpos = jax.vmap(lambda k: qpos0.at[self._hinge].set(
            jax.random.uniform(k, minval=-np.pi, maxval=np.pi)))(keys)
        return physics.forward(physics.set_state(qpos=qpos))

    # dm_control's Physics helpers
    def pole_vertical(self, data):
        return data.xmat[self._pole, 2, 2]  # xmat['pole', 'zz']

    def angular_velocity(self, data):
        return data.qvel[self._hinge_dof:self._hinge_dof + 1]  # qvel['hinge'], shape (1,)

    def pole_orientation(self, data):
        return jnp.stack([data.xmat[self._pole, 2, 2], data.xmat[self._pole, 0, 2]])  # ['zz', 'xz']

    def observation(self, data):
        return {"orientation": self.pole_orientation(data), "velocity": self.angular_velocity(data)}

    def reward(self, data):
        return rewards.tolerance(self.pole_vertical(data), (_COSINE_BOUND, 1))


TASKS = {"pendulum_swingup": SwingUp}
