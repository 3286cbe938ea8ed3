"""Finger domain (dm_control `suite/finger.py`): spin."""

import jax.numpy as jnp
import mujoco
import numpy as np

from envs import core

_CONTROL_TIMESTEP = 0.02  # seconds
_SPIN_VELOCITY = 15.0


class Spin(core.Task):
    name = "finger_spin"
    suite = ("finger", "spin")
    n_substeps = 2  # dm_control: control timestep 0.02 s / physics timestep 0.01 s
    contacts_per_world = 16  # finger capsules against the two spinner capsules (and ground)
    constraints_per_world = 64  # elliptic contacts take 3 rows each, plus limits and frictionloss

    def __init__(self):
        super().__init__()
        m = self.model
        assert np.isclose(self.n_substeps * m.opt.timestep, _CONTROL_TIMESTEP)

        def sensor(name):
            i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, name)
            return np.arange(m.sensor_adr[i], m.sensor_adr[i] + m.sensor_dim[i])

        self._touch = np.concatenate([sensor("touchtop"), sensor("touchbottom")])
        self._joint_pos = np.concatenate([sensor("proximal"), sensor("distal")])
        self._velocity = np.concatenate([sensor("proximal_velocity"), sensor("distal_velocity"),
                                         sensor("hinge_velocity")])
        self._hinge_velocity = sensor("hinge_velocity")[0]
        self._tip_xz = sensor("tip")[[0, 2]]
        self._spinner_xz = sensor("spinner")[[0, 2]]

    def build_model(self):
        m = core.load_suite_model(self.suite[0])
        # dm_control's Spin.initialize_episode edits the model before every episode:
        # the target and tip sites become invisible and the spinner's damping drops.
        site = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
        m.site_rgba[site("target"), 3] = 0
        m.site_rgba[site("tip"), 3] = 0
        hinge = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "hinge")
        m.dof_damping[m.jnt_dofadr[hinge]] = 0.03
        return m

    def initialize(self, physics, keys):
        # dm_control's _set_random_joint_angles: randomize limited and rotational joints
        # until the finger touches nothing; everything starts at rest.
        return physics.sample_without_contact(keys, physics.randomized_joints)

    # dm_control's Physics helpers
    def touch(self, data):
        return jnp.log1p(data.sensordata[self._touch])

    def hinge_velocity(self, data):
        return data.sensordata[self._hinge_velocity]

    def tip_position(self, data):
        return data.sensordata[self._tip_xz] - data.sensordata[self._spinner_xz]

    def bounded_position(self, data):
        return jnp.concatenate([data.sensordata[self._joint_pos], self.tip_position(data)])

    def velocity(self, data):
        return data.sensordata[self._velocity]

    def observation(self, data):
        return {"position": self.bounded_position(data), "velocity": self.velocity(data),
                "touch": self.touch(data)}

    def reward(self, data):
        return (self.hinge_velocity(data) <= -_SPIN_VELOCITY).astype(jnp.float32)


TASKS = {"finger_spin": Spin}
