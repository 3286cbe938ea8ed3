"""Ball-in-Cup domain (dm_control `suite/ball_in_cup.py`): catch."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs import core

_CONTROL_TIMESTEP = 0.02  # seconds
_XZ = np.array([0, 2])


class Catch(core.Task):
    name = "cup_catch"
    suite = ("ball_in_cup", "catch")
    n_substeps = 10  # dm_control: control timestep 0.02 s / physics timestep 0.002 s
    contacts_per_world = 16  # ball against the five cup capsules and the ground
    constraints_per_world = 48  # a few frictional contacts plus the string's tendon limit

    def __init__(self):
        super().__init__()
        m = self.model
        assert np.isclose(self.n_substeps * m.opt.timestep, _CONTROL_TIMESTEP)
        joint = lambda name: m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]
        self._ball_x, self._ball_z = joint("ball_x"), joint("ball_z")
        self._target = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "target")
        self._ball = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "ball")
        ball_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ball")
        # in_target's per-axis margin: target half-size (x, z) less the ball radius
        self._room = np.asarray(m.site_size[self._target, _XZ] - m.geom_size[ball_geom, 0], np.float32)

    def initialize(self, physics, keys):
        # dm_control redraws the ball position until nothing is in contact; the cup stays
        # at its origin and everything starts at rest.
        qpos0 = jnp.asarray(self.model.qpos0, jnp.float32)

        def one_world(k):
            kx, kz = jax.random.split(k)
            qpos = qpos0.at[self._ball_x].set(jax.random.uniform(kx, minval=-0.2, maxval=0.2))
            return qpos.at[self._ball_z].set(jax.random.uniform(kz, minval=0.2, maxval=0.5))

        return physics.sample_without_contact(keys, lambda ks: physics.set_state(qpos=jax.vmap(one_world)(ks)))

    # dm_control's Physics helpers
    def ball_to_target(self, data):
        target = data.site_xpos[self._target, _XZ]
        ball = data.xpos[self._ball, _XZ]
        return target - ball

    def in_target(self, data):
        return jnp.all(jnp.abs(self.ball_to_target(data)) < self._room).astype(jnp.float32)

    def observation(self, data):
        return {"position": data.qpos, "velocity": data.qvel}

    def reward(self, data):
        return self.in_target(data)  # sparse: 1 while the ball is inside the cup


TASKS = {"cup_catch": Catch}
