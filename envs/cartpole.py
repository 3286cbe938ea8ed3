"""Cartpole domain (dm_control `suite/cartpole.py`): balance and swingup (smooth rewards)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs import core, rewards


class _Cartpole(core.Task):
    """dm_control's `Balance` task with `sparse=False`; subclasses pick `swing_up`."""

    swing_up: bool
    n_substeps = 1  # dm_control: control timestep = physics timestep = 0.01 s
    contacts_per_world = 1  # the model disables contacts
    constraints_per_world = 8  # the slider's joint limit is the only constraint

    def __init__(self):
        super().__init__()
        m = self.model
        self._slider = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "slider")]
        self._hinge = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "hinge_1")]

    def build_model(self):
        # The XML enables energy computation, which MJX rejects and no task reads.
        return core.disable_energy(core.load_suite_model(self.suite[0]))

    def initialize(self, physics, keys):
        nv = self.model.nv

        def one_world(key):
            k_slider, k_poles, k_vel = jax.random.split(key, 3)
            qpos = jnp.zeros((self.model.nq,), jnp.float32)
            if self.swing_up:
                # cart near the middle, pole hanging down (extra poles, none here, near straight)
                qpos = qpos.at[self._slider].set(0.01 * jax.random.normal(k_slider))
                qpos = qpos.at[self._hinge].set(np.pi + 0.01 * jax.random.normal(k_poles))
            else:
                # cart anywhere near the middle, pole(s) near vertical
                qpos = qpos.at[self._slider].set(jax.random.uniform(k_slider, minval=-0.1, maxval=0.1))
                qpos = qpos.at[1:].set(jax.random.uniform(k_poles, (nv - 1,), minval=-0.034, maxval=0.034))
            return qpos, 0.01 * jax.random.normal(k_vel, (nv,))

        qpos, qvel = jax.vmap(one_world)(keys)
        return physics.forward(physics.set_state(qpos=qpos, qvel=qvel))

    # dm_control's Physics helpers
    def cart_position(self, data):
        return data.qpos[self._slider]

    def angular_vel(self, data):
        return data.qvel[1:]

    def pole_angle_cosine(self, data):
        return data.xmat[2:, 2, 2]  # xmat[2:, 'zz']: every pole body

    def bounded_position(self, data):
        zz_xz = jnp.stack([data.xmat[2:, 2, 2], data.xmat[2:, 0, 2]], axis=-1).ravel()
        return jnp.concatenate([self.cart_position(data)[None], zz_xz])

    def observation(self, data):
        return {"position": self.bounded_position(data), "velocity": data.qvel}

    def reward(self, data):
        upright = (self.pole_angle_cosine(data) + 1) / 2
        centered = rewards.tolerance(self.cart_position(data), margin=2)
        centered = (1 + centered) / 2
        small_control = rewards.tolerance(data.ctrl, margin=1, value_at_margin=0, sigmoid="quadratic")[0]
        small_control = (4 + small_control) / 5
        small_velocity = rewards.tolerance(self.angular_vel(data), margin=5).min()
        small_velocity = (1 + small_velocity) / 2
        return upright.mean() * small_control * small_velocity * centered


class Balance(_Cartpole):
    name = "cartpole_balance"
    suite = ("cartpole", "balance")
    swing_up = False


class Swingup(_Cartpole):
    name = "cartpole_swingup"
    suite = ("cartpole", "swingup")
    swing_up = True


TASKS = {"cartpole_balance": Balance, "cartpole_swingup": Swingup}
