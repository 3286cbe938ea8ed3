"""Quadruped domain (dm_control `suite/quadruped.py`): walk and run.

The observation includes acceleration-stage sensors (the IMU's accelerometer, the toe
force/torque sensors), which depend on the constraint solve. `Env.step` keeps the last
substep's values for them, as dm_control's episodes do (`core.acceleration_sensor_mask`);
at one state they agree with MuJoCo C to float32 precision (about 1e-4 relative at
worst, on readings near zero), the rest of the observation to 1e-6.
"""

import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs import core, rewards

_DEFAULT_TIME_LIMIT = 20  # seconds; dm_control sizes the floor from it
_RUN_SPEED = 5
_WALK_SPEED = 0.5
_WALLS = ("wall_px", "wall_py", "wall_nx", "wall_ny")
HEIGHT_STEP = 0.01  # dm_control raises the body in 1 cm steps until it touches nothing


def make_model(floor_size: float | None = None) -> mujoco.MjModel:
    """The quadruped model as dm_control's `make_model(floor_size)` builds it for walk/run.

    Starting from the package's quadruped.xml: set the floor size, remove the walls,
    the ball, the target site, the heightfield terrain and all rangefinder sensors.
    """
    from dm_control.suite import common

    root = ET.fromstring(common.read_model("quadruped.xml"))
    parent = {child: p for p in root.iter() for child in p}

    def remove(tag, name):
        (element,) = [e for e in root.iter(tag) if e.get("name") == name]
        parent[element].remove(element)

    if floor_size is not None:
        (floor,) = [e for e in root.iter("geom") if e.get("name") == "floor"]
        floor.set("size", f"{floor_size} {floor_size} .5")
    for wall in _WALLS:
        remove("geom", wall)
    remove("body", "ball")
    remove("site", "target")
    remove("geom", "terrain")
    for rangefinder in list(root.iter("rangefinder")):
        parent[rangefinder].remove(rangefinder)
    return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"), common.ASSETS)


class Move(core.Task):
    """Move forward at `desired_speed` while staying upright (dm_control's `Move`)."""

    desired_speed: float
    n_substeps = 4  # dm_control: control timestep 0.02 s, physics timestep 0.005 s
    camera = 2  # the pixel benchmarks render quadruped from camera 2 ("y", a side view)
    # Random-action episodes make at most 4 contacts and 21 constraint rows per world
    # (MuJoCo C, 8 episodes). The reset search starts with the body sunk into the floor:
    # up to 27 contacts and 112 rows in a world, 21 contacts per world on average (the
    # contact buffer is shared by all worlds). Rows past njmax would only be dropped
    # during that search, which reads contacts alone.
    contacts_per_world = 32
    constraints_per_world = 128

    def __init__(self):
        super().__init__()
        m = self.model
        name2id = lambda kind, name: mujoco.mj_name2id(m, kind, name)
        self._torso = name2id(mujoco.mjtObj.mjOBJ_BODY, "torso")
        root = name2id(mujoco.mjtObj.mjOBJ_JOINT, "root")
        assert m.jnt_type[root] == mujoco.mjtJoint.mjJNT_FREE
        self._root_qpos = m.jnt_qposadr[root]
        hinges = np.flatnonzero(m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)
        self._hinge_qpos = m.jnt_qposadr[hinges]
        self._hinge_qvel = m.jnt_dofadr[hinges]

        def sensor_slice(*types):  # dm_control's `_get_sensor_names`: model order
            ids = np.flatnonzero(np.isin(m.sensor_type, types))
            return np.concatenate([m.sensor_adr[i] + np.arange(m.sensor_dim[i]) for i in ids])

        S = mujoco.mjtSensor
        self._velocimeter = sensor_slice(S.mjSENS_VELOCIMETER)
        self._imu = sensor_slice(S.mjSENS_GYRO, S.mjSENS_ACCELEROMETER)
        self._force_torque = sensor_slice(S.mjSENS_FORCE, S.mjSENS_TORQUE)

    def build_model(self):
        return make_model(floor_size=_DEFAULT_TIME_LIMIT * self.desired_speed)

    # -- reset -------------------------------------------------------------------------

    def initialize(self, physics, keys):
        # dm_control: a uniformly random orientation (normalised randn(4)), the body
        # at x = y = 0, raised from z = 0 in 1 cm steps until it makes no contact.
        quat = jax.vmap(lambda k: jax.random.normal(k, (4,)))(keys)
        quat = quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)
        return find_non_contacting_height(physics, quat, self._root_qpos)

    # -- observation and reward --------------------------------------------------------

    def torso_upright(self, data):
        return data.xmat[self._torso, 2, 2]

    def torso_velocity(self, data):
        return data.sensordata[self._velocimeter]

    def egocentric_state(self, data):
        return jnp.concatenate([data.qpos[self._hinge_qpos], data.qvel[self._hinge_qvel], data.act])

    def imu(self, data):
        return data.sensordata[self._imu]

    def force_torque(self, data):
        return jnp.arcsinh(data.sensordata[self._force_torque])

    def observation(self, data):
        return {
            "egocentric_state": self.egocentric_state(data),
            "torso_velocity": self.torso_velocity(data),
            "torso_upright": self.torso_upright(data),
            "imu": self.imu(data),
            "force_torque": self.force_torque(data),
        }

    def upright_reward(self, data, deviation_angle=0):
        deviation = np.cos(np.deg2rad(deviation_angle))
        return rewards.tolerance(self.torso_upright(data), bounds=(deviation, float("inf")),
                                 sigmoid="linear", margin=1 + deviation, value_at_margin=0)

    def reward(self, data):
        move_reward = rewards.tolerance(
            self.torso_velocity(data)[0], bounds=(self.desired_speed, float("inf")),
            margin=self.desired_speed, value_at_margin=0.5, sigmoid="linear")
        return self.upright_reward(data) * move_reward


def find_non_contacting_height(physics: core.Physics, quat: jax.Array, root_qpos: int = 0,
                               coarse: int = 10, max_steps: int = 10000):
    """Batched dm_control `_find_non_contacting_height` at x = y = 0.

    Every world sets its free joint to (0, 0, k * 1 cm) with orientation `quat[w]`, the
    rest of the state at its defaults, and takes the smallest k >= 0 whose forward pass
    has no contact, as dm_control's loop does. Only the floor contact depends on the
    height and it vanishes monotonically as the body rises, so the search first steps
    in `coarse` cm and then refines within the last coarse step: the same k, with far
    fewer forward passes. Returns the forwarded data.
    """
    n = physics.num_worlds
    qpos0 = jnp.tile(jnp.asarray(physics.model.qpos0, jnp.float32), (n, 1))
    qpos0 = qpos0.at[:, root_qpos + 3:root_qpos + 7].set(quat)

    def at(k):
        qpos = qpos0.at[:, root_qpos + 2].set(k.astype(jnp.float32) * HEIGHT_STEP)
        return physics.forward(physics.set_state(qpos=qpos))

    def search(k, stride):
        # Raise each world by `stride` until it is contact-free; returns the last k and data.
        d = at(k)
        touching = physics.in_contact(d)

        def cond(carry):
            k, _, touching = carry
            return jnp.any(touching) & (jnp.max(k) < max_steps)

        def body(carry):
            k, _, touching = carry
            k = k + stride * touching.astype(k.dtype)
            d = at(k)
            return k, d, physics.in_contact(d)

        k, d, _ = jax.lax.while_loop(cond, body, (k, d, touching))
        return k, d

    k, _ = search(jnp.zeros(n, jnp.int32), coarse)
    _, d = search(jnp.maximum(k - coarse + 1, 0), 1)
    return d


class Walk(Move):
    name = "quadruped_walk"
    suite = ("quadruped", "walk")
    desired_speed = _WALK_SPEED


class Run(Move):
    name = "quadruped_run"
    suite = ("quadruped", "run")
    desired_speed = _RUN_SPEED


TASKS = {"quadruped_walk": Walk, "quadruped_run": Run}
