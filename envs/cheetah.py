"""Cheetah domain (dm_control `suite/cheetah.py`): run."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs import core, rewards

_RUN_SPEED = 10


class Run(core.Task):
    name = "cheetah_run"
    suite = ("cheetah", "run")
    n_substeps = 1  # dm_control: control timestep = physics timestep = 0.01 s
    contacts_per_world = 12

    def __init__(self):
        super().__init__()
        m = self.model
        assert m.nq == m.njnt
        self._limited = np.flatnonzero(m.jnt_limited == 1)
        self._speed_adr = m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "torso_subtreelinvel")]

    def initialize(self, physics, keys):
        lower, upper = self.model.jnt_range[self._limited].T
        qpos0 = jnp.asarray(self.model.qpos0, jnp.float32)
        qpos = jax.vmap(lambda k: qpos0.at[self._limited].set(
            jax.random.uniform(k, (len(self._limited),), minval=lower, maxval=upper)))(keys)
        d = physics.forward(physics.set_state(qpos=qpos))
        # dm_control lets the cheetah settle for 200 physics steps, then zeroes time.
        d = physics.forward(physics.step(d, 200))
        return d.replace(time=jnp.zeros_like(d.time))

    def observation(self, data):
        return {"position": data.qpos[1:], "velocity": data.qvel}

    def speed(self, data):
        return data.sensordata[self._speed_adr]

    def reward(self, data):
        return rewards.tolerance(self.speed(data), bounds=(_RUN_SPEED, float("inf")),
                                 margin=_RUN_SPEED, value_at_margin=0, sigmoid="linear")


TASKS = {"cheetah_run": Run}
