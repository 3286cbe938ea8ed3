"""The on-device training loop: act, env step, replay write and update in one jitted chunk.

K lanes train in lockstep in one compiled program. A lane is a seed, or a (seed, swept
value) pair: `lanes(num_seeds, sweep)`. The agent state, the replay buffer and the keys
carry a leading [K] axis and every per-lane function is vmapped; the env holds K*W worlds
(W = `Config.num_worlds` per lane) as one flat batch, because MuJoCo Warp's ray tracer
renders a fixed number of worlds.

One env step of a lane gives W frames; the lane's frame counter is what the paper calls
frames (action repeat 1). After `seed_frames` frames the lane does one update per
`update_every` frames: W // update_every updates per env step, or one update every
update_every // W env steps. Python only runs between chunks (`Trainer.train_chunk`, a
`lax.scan` over env steps) for evaluation and logging: see `train`.

Several devices (`Trainer(..., num_devices=D)`): the lane axis is split over a `Mesh` of
D local devices and each jitted piece runs under `shard_map`, so each device holds K/D
lanes' agents and replay buffers and steps and renders its own K/D*W worlds; the
expert buffer is replicated. A lane's randomness (parameters, env episodes, sampling)
comes from its own key, so a lane's run does not depend on which device, or which
other lanes, it shares (tests/test_sharding.py). With D = 1 nothing is sharded.

    trainer = Trainer(config, num_lanes=2)
    ts = trainer.init(key, lane_hparams)
    ts, log = trainer.train_chunk(ts, expert, num_steps)   # jitted, ts donated
    returns = trainer.evaluate(ts.agent, key).returns      # [K, num_eval_episodes]
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import functools
import io
import itertools
import json
import math
import os
import signal
import sys
import threading
import time
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

import envs
from envs.core import EnvState
from laifo_jax import agent as agent_lib
from laifo_jax import replay as replay_lib
from laifo_jax import video
from laifo_jax.agent import SWEEPABLE, AgentState
from laifo_jax.atomic import write_text_atomic
from laifo_jax.config import NEEDS_EXPERT_ACTIONS, Config
from laifo_jax.provenance import code_version, cpu_identity, device_description, package_versions
from laifo_jax.replay import ExpertBuffer, ReplayBuffer


@struct.dataclass
class TrainState:
    agent: AgentState  # leaves [K, ...]
    replay: ReplayBuffer  # leaves [K, W, T, ...]
    env: EnvState  # K*W worlds, lane-major (world k*W + w belongs to lane k); on D devices,
    # leaves [D, ...] of each device's K/D*W worlds (a Warp batch is not split by slicing)
    episode_return: jax.Array  # [K*W] return of each world's running episode so far
    frame: jax.Array  # () int32 frames per lane so far (all lanes in lockstep)
    key: jax.Array  # [K] one key per lane


# A mean action component this close to -1 or 1 counts as at the bound (tanh(2.65) = 0.99).
AT_BOUND = 0.99


class Evaluation(NamedTuple):
    """What `Trainer.evaluate` measures of each lane's mean-action policy over full episodes.
    `action_at_bound` near 1 marks a bang-bang policy; two such lanes can play the episodes they
    share alike, to the same return."""

    returns: jax.Array  # [K, num_eval_episodes]
    action_at_bound: jax.Array  # [K] share of the action components with |a| >= AT_BOUND


class StepLog(NamedTuple):
    """What one scanned env step reports (stacked over the chunk by `lax.scan`)."""

    metrics: dict  # name -> [K], of this step's last update (zeros where `updated` is False)
    updated: jax.Array  # () bool: updates ran at this step
    episode_return: jax.Array  # [K, W] return of the episodes that ended at this step
    episode_done: jax.Array  # [K, W] bool


def lanes(num_seeds: int, sweep: Optional[dict] = None) -> list[dict]:
    """One dict per lane, {"seed": s, name: value, ...}: every seed x every swept combination.

    `sweep` maps names of `laifo_jax.agent.SWEEPABLE` to lists of values; a lane's seed
    fixes its initial parameters and its randomness, so lanes that share a seed differ
    only in the swept values.
    """
    sweep = dict(sweep or {})
    unknown = sorted(set(sweep) - set(SWEEPABLE))
    if unknown:
        raise ValueError(f"sweep: {unknown} cannot be swept; sweepable hyperparameters: {', '.join(SWEEPABLE)}.")
    if num_seeds < 1:
        raise ValueError(f"num_seeds must be >= 1, got {num_seeds}.")
    for name, values in sweep.items():
        if not values:
            raise ValueError(f"sweep: no values given for {name!r}.")
    names = sorted(sweep)
    return [{"seed": s, **dict(zip(names, combo))}
            for s in range(num_seeds) for combo in itertools.product(*(sweep[n] for n in names))]


def device_memory_bytes() -> Optional[int]:
    """Memory of the default device: the allocator's limit on a GPU, physical RAM on a CPU."""
    stats = jax.devices()[0].memory_stats() or {}
    if "bytes_limit" in stats:
        return int(stats["bytes_limit"])
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def lane_keys_and_hparams(key: jax.Array, lane_info: list[dict]) -> tuple[jax.Array, dict]:
    """[K] lane keys (each folds in its lane's seed) and name -> [K] swept values."""
    keys = jnp.stack([jax.random.fold_in(key, info["seed"]) for info in lane_info])
    hparams = {name: jnp.asarray([info[name] for info in lane_info], jnp.float32)
               for name in SWEEPABLE if name in lane_info[0]}
    return keys, hparams


# How a device runs its lanes' updates: vmapped into one batched program, or one lane after
# the other (`lax.map`). Same results. Vmapped per-lane conv weights become grouped
# convolutions: the H200 ran 4 vmapped updates at half the speed of 4 separate ones, and the
# H100 4 vmapped ones at half the speed of 4 by lax.map (BENCHMARKS.md).
LANE_UPDATES = ("vmap", "map")
RERENDER_WORLDS = 256  # worlds one call draws when a checkpoint's replay frames are rendered again


def default_lane_updates(config: Config) -> str:
    """lax.map for agents with convolutions (pixels), vmap for the MLP-only state agents."""
    return "map" if config.observation == "pixels" else "vmap"


def over_lanes(fn: Callable, lane_updates: str) -> Callable:
    """`fn` over the leading (lane) axis of each of its arguments, as `lane_updates` says:
    vmapped, or one lane after the other by `lax.map`."""
    if lane_updates == "map":
        return lambda *args: jax.lax.map(lambda a: fn(*a), args)
    return jax.vmap(fn)


def _updates_schedule(config: Config) -> tuple[int, int]:
    """(updates per update step, env steps between update steps)."""
    w, ue = config.num_worlds, config.update_every
    return (w // ue, 1) if w % ue == 0 else (1, ue // w)


def default_num_devices(num_lanes: int) -> int:
    """The most local devices that split `num_lanes` lanes evenly."""
    n = len(jax.local_devices())
    return max(d for d in range(1, n + 1) if num_lanes % d == 0)


# Where each part of the state lives on a mesh of devices: the lane axis is split.
_LANES = P("lanes")
_STATE_SPEC = TrainState(agent=_LANES, replay=_LANES, env=_LANES, episode_return=_LANES, frame=P(), key=_LANES)
_LOG_SPEC = StepLog(metrics=P(None, "lanes"), updated=P(), episode_return=P(None, "lanes"),
                    episode_done=P(None, "lanes"))


class Trainer:
    """The jitted pieces of a run of `config` with `num_lanes` lanes on `num_devices`
    local devices (see module doc)."""

    def __init__(self, config: Config, num_lanes: int, num_devices: int = 1, lane_updates: Optional[str] = None):
        lane_updates = default_lane_updates(config) if lane_updates is None else lane_updates
        if lane_updates not in LANE_UPDATES:
            raise ValueError(f"lane_updates={lane_updates!r}; use one of {', '.join(LANE_UPDATES)}.")
        if config.task_name not in envs.TASKS:
            raise ValueError(f"Unknown task {config.task_name!r}. Valid tasks: {', '.join(sorted(envs.TASKS))}.")
        available = jax.local_devices()
        if not 1 <= num_devices <= len(available):
            raise ValueError(f"num_devices={num_devices}, but JAX sees {len(available)} local device(s): {available}.")
        if num_lanes % num_devices:
            raise ValueError(f"{num_lanes} lanes cannot be split evenly over {num_devices} devices; run a "
                             f"multiple of {num_devices} lanes (--num-seeds x swept values) or fewer devices.")
        w = config.num_worlds
        if config.seed_frames < w * (config.n_step + 1):
            raise ValueError(
                f"Config.seed_frames={config.seed_frames} is too small to sample {config.n_step}-step "
                f"transitions from {w} worlds; use seed_frames >= {w * (config.n_step + 1)}.")
        self.config = config
        self.num_lanes = num_lanes
        self.num_devices = num_devices
        self.lane_updates = lane_updates
        self.local_lanes = num_lanes // num_devices  # lanes on each device
        self.mesh = Mesh(np.array(available[:num_devices]), ("lanes",)) if num_devices > 1 else None
        self.pixels = config.observation == "pixels"
        on_mesh = dict(devices=list(self.mesh.devices), axis_name="lanes") if self.mesh is not None else {}
        make = lambda n: envs.make(config.task_name, n, render=self.pixels, frame_size=config.frame_size,
                                   frame_stack=config.frame_stack, episode_steps=config.episode_steps,
                                   physics_impl=config.physics, **on_mesh)
        # Each device steps and renders only its own lanes' worlds.
        self.env = make(self.local_lanes * w)
        self.eval_env = make(self.local_lanes * config.num_eval_episodes)
        if self.pixels and self.env.task.camera != config.camera:
            raise ValueError(f"Config.camera={config.camera} but task {config.task_name} renders camera "
                             f"{self.env.task.camera}; use Config.for_task({config.task_name!r}).")
        self.action_dim = self.env.action_size
        self.obs_shape = config.obs_shape if self.pixels else (self.env.observation_size,)
        # A pixel replay keeps each frame's joint positions: checkpoints hold those, not frames.
        self.qpos_size = self.env.task.model.nq if self.pixels else 0
        self.updates_per_step, self.update_period = _updates_schedule(config)
        self._init_agent = jax.jit(self._init_agent_fn)
        self._metric_names = None
        self._init_rest = jax.jit(self._on_devices(self._init_rest_fn, (_LANES, _LANES, _LANES), _STATE_SPEC))
        self.train_chunk = jax.jit(self._on_devices(self._train_chunk, (_STATE_SPEC, P()), (_STATE_SPEC, _LOG_SPEC),
                                                    static=1), static_argnums=2, donate_argnums=0)
        self.evaluate = jax.jit(self._on_devices(self._evaluate, (_LANES, P()), _LANES))
        self.evaluate_recording = jax.jit(self._on_devices(
            functools.partial(self._evaluate, record=True), (_LANES, P()), (_LANES, _LANES)))

    def _on_devices(self, fn, in_specs, out_specs, static: int = 0):
        """`fn` as it runs on the mesh: each device sees its lanes (shard_map); the env
        state's [D] device axis is dropped inside. On one device, `fn` itself. `static`:
        trailing arguments passed through unsharded (python values)."""
        if self.mesh is None:
            return fn
        squeeze = lambda x: jax.tree_util.tree_map(lambda a: a[0], x)
        expand = lambda x: jax.tree_util.tree_map(lambda a: a[None], x)
        local = lambda t: t.replace(env=squeeze(t.env)) if isinstance(t, TrainState) else t
        stacked = lambda t: t.replace(env=expand(t.env)) if isinstance(t, TrainState) else t

        def wrapped(*args):
            dynamic, fixed = args[:len(args) - static], args[len(args) - static:]

            def body(*dyn):
                out = fn(*map(local, dyn), *fixed)
                # each TrainState in the output gets its env's device axis back; the rest keeps its
                # structure (an Evaluation stays one, not a plain tuple)
                return jax.tree_util.tree_map(stacked, out, is_leaf=lambda t: isinstance(t, TrainState))

            return jax.shard_map(body, mesh=self.mesh, in_specs=in_specs, out_specs=out_specs,
                                 check_vma=False)(*dynamic)

        return wrapped

    # -- per-lane helpers -------------------------------------------------------------

    def _per_lane(self, x):
        return x.reshape(self.local_lanes, -1, *x.shape[1:])

    def _flat(self, x):
        return x.reshape(-1, *x.shape[2:])

    def _agent_obs(self, s: EnvState):
        """What the agent acts on: frame stacks, or flat states."""
        return s.pixels if self.pixels else s.obs

    def _newest(self, s: EnvState):
        """What a replay slot stores of the current observation: its newest frame, or the state."""
        return s.pixels[..., -3:] if self.pixels else s.obs

    def _qpos(self, qpos):
        """[K, W, nq] joint positions for a pixel replay to keep beside its frames; None for states."""
        return self._per_lane(qpos) if self.qpos_size else None

    # -- init -------------------------------------------------------------------------

    def replay_bytes(self) -> int:
        """Bytes of one device's replay buffers, its K/D lanes' (frames or states, actions,
        rewards, flags)."""
        cfg = self.config
        frame = cfg.frame_size * cfg.frame_size * 3 if self.pixels else 4 * self.obs_shape[0]
        return self.local_lanes * cfg.replay_capacity * (frame + 4 * self.action_dim + 4 + 1 + 4 * self.qpos_size)

    def check_memory(self) -> None:
        """Refuse, before allocating, replay buffers that cannot fit the device (MemoryError)."""
        need, have = self.replay_bytes(), device_memory_bytes()
        if have is None or need <= 0.9 * have:
            return
        cfg, k = self.config, self.local_lanes
        fits = int(0.8 * have * cfg.replay_capacity / need)
        raise MemoryError(
            f"the replay buffers need {need / 1e9:.1f} GB per device ({k} lane(s) x {cfg.replay_capacity:,} "
            f"slots) but {jax.devices()[0].device_kind} has {have / 1e9:.1f} GB; lower --replay-capacity (to "
            f"about {fits:,} with {k} lane(s) per device) or run fewer lanes (--num-seeds, --sweep).")

    def init(self, key: jax.Array, lane_hparams: Optional[dict] = None) -> TrainState:
        """Fresh state. key: [K] lane keys; lane_hparams: name -> [K] values of SWEEPABLE."""
        self.check_memory()
        k = self.num_lanes
        if key.shape != (k,):
            raise ValueError(f"Trainer.init: need one key per lane, shape ({k},), got {key.shape}.")
        split = jax.vmap(lambda kk: jax.random.split(kk, 3))(key)
        # One jitted single-lane init, called per lane and stacked: jit(vmap(init)) hangs
        # in XLA's CPU runtime (jax 0.10.2), and this costs nothing measurable.
        agents = [self._init_agent(kk) for kk in split[:, 1]]
        agents = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *agents)
        for name, values in (lane_hparams or {}).items():
            agents = agents.replace(hparams={**agents.hparams, name: jnp.asarray(values, jnp.float32)})
        return self._init_rest(agents, split[:, 0], split[:, 2])

    def _init_agent_fn(self, key):
        cfg = self.config
        return agent_lib.init(cfg, key, self.obs_shape, self.action_dim)

    def _init_rest_fn(self, agents, lane_key, env_key):
        cfg, k = self.config, self.local_lanes
        # A lane's worlds draw their episodes from the lane's env key alone.
        env_state = self.env.reset(self._flat(jax.vmap(lambda kk: jax.random.split(kk, cfg.num_worlds))(env_key)))
        shape = None if self.pixels else self.obs_shape
        buf = jax.vmap(lambda _: replay_lib.from_config(cfg, cfg.num_worlds, self.action_dim, shape,
                                                        self.qpos_size))(jnp.arange(k))
        buf = jax.vmap(replay_lib.add_reset)(buf, self._per_lane(self._newest(env_state)), None,
                                             self._qpos(env_state.data.qpos))
        return TrainState(agent=agents, replay=buf, env=env_state,
                          episode_return=jnp.zeros((k * cfg.num_worlds,), jnp.float32),
                          frame=jnp.zeros((), jnp.int32), key=lane_key)

    # -- training ---------------------------------------------------------------------

    def _updates(self, agents, buf, expert: ExpertBuffer, keys, frame):
        """`updates_per_step` fused updates of every lane; metrics of the last one."""
        cfg = self.config

        def one(agents, keys):
            ks = jax.vmap(lambda kk: jax.random.split(kk, 3))(keys)
            batch = jax.vmap(replay_lib.sample, (0, 0, None))(buf, ks[:, 0], cfg.batch_size)
            expert_batch = None if expert is None else jax.vmap(
                replay_lib.expert_sample, (None, 0, None))(expert, ks[:, 1], cfg.batch_size)
            update = over_lanes(lambda a, b, e, k: agent_lib.update(a, b, e, k, frame), self.lane_updates)
            return update(agents, batch, expert_batch, ks[:, 2])

        keys = jax.vmap(lambda kk: jax.random.split(kk, self.updates_per_step))(keys)  # [K, U]
        agents, metrics = jax.lax.scan(one, agents, jnp.swapaxes(keys, 0, 1))
        return agents, jax.tree_util.tree_map(lambda m: m[-1], metrics)

    def _env_step(self, ts: TrainState, expert: ExpertBuffer):
        cfg, w = self.config, self.config.num_worlds
        ks = jax.vmap(lambda kk: jax.random.split(kk, 3))(ts.key)
        obs = self._per_lane(self._agent_obs(ts.env))
        action = jax.vmap(agent_lib.act, (0, 0, 0, None))(ts.agent, obs, ks[:, 1], ts.frame)  # [K, W, A]
        env_state = self.env.step(ts.env, self._flat(action))
        last = env_state.last_frame if self.pixels else env_state.last_obs
        buf = jax.vmap(replay_lib.add)(
            ts.replay, action, self._per_lane(env_state.reward), self._per_lane(last),
            self._per_lane(env_state.done), self._per_lane(self._newest(env_state)),
            self._qpos(env_state.last_qpos), self._qpos(env_state.data.qpos))
        frame = ts.frame + w
        episode_return = ts.episode_return + env_state.reward

        do_update = (frame >= cfg.seed_frames) & ((frame // w) % self.update_period == 0)
        run = lambda a: self._updates(a, buf, expert, ks[:, 2], frame)
        metrics_shape = jax.eval_shape(run, ts.agent)[1]
        skip = lambda a: (a, jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), metrics_shape))
        agents, metrics = jax.lax.cond(do_update, run, skip, ts.agent)

        log = StepLog(metrics=metrics, updated=do_update,
                      episode_return=self._per_lane(jnp.where(env_state.done, episode_return, 0.0)),
                      episode_done=self._per_lane(env_state.done))
        ts = TrainState(agent=agents, replay=buf, env=env_state,
                        episode_return=jnp.where(env_state.done, 0.0, episode_return),
                        frame=frame, key=ks[:, 0])
        return ts, log

    # -- checkpoints ------------------------------------------------------------------

    def for_checkpoint(self, ts: TrainState) -> TrainState:
        """`ts` as a checkpoint keeps it: a pixel replay without its frames (21 GB per 1M
        slots), which `from_checkpoint` renders again from the joint positions kept beside them
        (4 * nq bytes a slot)."""
        return ts.replace(replay=ts.replay.replace(frames=None)) if self.qpos_size else ts

    def frames_like(self, ts: TrainState) -> Optional[jax.ShapeDtypeStruct]:
        """Shape, dtype and placement of the replay frames `from_checkpoint` restores (None: kept)."""
        f = ts.replay.frames
        return jax.ShapeDtypeStruct(f.shape, f.dtype, sharding=f.sharding) if self.qpos_size else None

    def from_checkpoint(self, saved: TrainState, frames_like: Optional[jax.ShapeDtypeStruct]) -> TrainState:
        """A restored `for_checkpoint` state with every written replay slot's frame rendered
        again from its joint positions, placed as `frames_like`; unwritten slots are zeros, as
        in the running buffer."""
        if frames_like is None:
            return saved
        cfg = self.config
        written = np.nonzero(np.asarray(jax.vmap(replay_lib.written_mask)(saved.replay)))  # [K, W, T] -> indices
        qpos = np.asarray(saved.replay.qpos)[written]
        frames = np.zeros(frames_like.shape, frames_like.dtype)
        n = len(qpos)
        if n:
            worlds = min(n, RERENDER_WORLDS)
            env = envs.make(cfg.task_name, worlds, render=True, frame_size=cfg.frame_size, physics_impl=cfg.physics)
            for i in range(0, n, worlds):
                part = qpos[i:i + worlds]
                fill = np.repeat(part[:1], worlds - len(part), axis=0)  # the last call's spare worlds
                drawn = np.asarray(env.render_positions(jnp.asarray(np.concatenate([part, fill]))))
                frames[tuple(ix[i:i + worlds] for ix in written)] = drawn[:len(part)]
        return saved.replace(replay=saved.replay.replace(frames=jax.device_put(frames, frames_like.sharding)))

    def metric_names(self, ts: TrainState, expert: ExpertBuffer) -> list[str]:
        """Names of the update metrics (traces one update; no compilation)."""
        if self._metric_names is None:
            shapes = jax.eval_shape(lambda a: self._updates(a, ts.replay, expert, ts.key, ts.frame), ts.agent)
            self._metric_names = sorted(shapes[1])
        return self._metric_names

    def _train_chunk(self, ts: TrainState, expert: ExpertBuffer, num_steps: int):
        """`num_steps` env steps (num_steps * W frames per lane) as one lax.scan."""
        return jax.lax.scan(lambda s, _: self._env_step(s, expert), ts, None, length=num_steps)

    # -- evaluation -------------------------------------------------------------------

    def _evaluate(self, agents: AgentState, key: jax.Array, record: bool = False):
        """An `Evaluation` of full episodes with the mean action; every lane plays the same
        episodes (the same initial states). `record`: (Evaluation, frames of each lane's first
        `video.EPISODES_PER_VIDEO` episodes, [K, V, episode_steps + 1, H, W, 3])."""
        cfg, k = self.config, self.local_lanes
        v = min(video.EPISODES_PER_VIDEO, cfg.num_eval_episodes)
        state = self.eval_env.reset(jnp.tile(jax.random.split(key, cfg.num_eval_episodes), k))
        shown = lambda frames: self._per_lane(frames)[:, :v]  # [K, V, H, W, 3]

        def body(carry, _):
            s, ret, at_bound = carry
            act = jax.vmap(lambda a, o: agent_lib.act(a, o, jax.random.key(0), 0, eval_mode=True))
            action = act(agents, self._per_lane(self._agent_obs(s)))  # [K, E, A]
            at_bound = at_bound + jnp.mean(jnp.abs(action) >= AT_BOUND, axis=(1, 2))
            s = self.eval_env.step(s, self._flat(action))
            return (s, ret + s.reward, at_bound), (shown(s.last_frame) if record else None)

        init = (state, jnp.zeros((k * cfg.num_eval_episodes,)), jnp.zeros((k,)))
        (_, ret, at_bound), frames = jax.lax.scan(body, init, None, length=cfg.episode_steps)
        evaluation = Evaluation(ret.reshape(k, cfg.num_eval_episodes), at_bound / cfg.episode_steps)
        if not record:
            return evaluation
        frames = jnp.concatenate([shown(state.pixels[..., -3:])[None], frames])  # [T+1, K, V, ...]
        return evaluation, jnp.moveaxis(frames, 0, 2)


# ---------------------------------------------------------------------------------------
# The host loop


def _summarise(log: StepLog) -> dict:
    """Per-lane means over a chunk: update metrics and finished training episodes ([K] each)."""
    updated = np.asarray(log.updated)
    out = {}
    n_updates = int(updated.sum())
    for name, values in log.metrics.items():
        v = np.asarray(values)  # [steps, K]
        out[name] = v[updated].mean(axis=0) if n_updates else np.full(v.shape[1], np.nan)
    done = np.asarray(log.episode_done)  # [steps, K, W]
    returns = np.asarray(log.episode_return)
    count = done.sum(axis=(0, 2))
    out["train_episodes"] = count
    with np.errstate(invalid="ignore", divide="ignore"):
        out["train_return"] = np.where(count > 0, returns.sum(axis=(0, 2)) / np.maximum(count, 1), np.nan)
    return out


class RunLog:
    """`metrics.csv` (one row per lane per evaluation), TensorBoard events (`tensorboard/laneK/`,
    one run per lane, so lanes overlay in one chart), `config.json` (config, lanes, command,
    device, code and package versions) and `command.txt`.

    Rows are appended and flushed as they come, so a killed run keeps every row written.
    `run_options`: how train.py runs it (devices, checkpoint and video intervals), which
    `--resume` reuses. `resume=True` reopens the run in `out_dir` (its config.json is kept);
    `keep_until(frame)` then drops the rows after the checkpoint it goes on from, which the
    resumed run writes again (TensorBoard is told to purge its events after that frame too).
    """

    def __init__(self, out_dir: str, config: Config, lane_info: list[dict], command: str,
                 overwrite: bool = False, expert_path: Optional[str] = None, resume: bool = False,
                 run_options: Optional[dict] = None):
        self.out_dir = out_dir
        self.path = os.path.join(out_dir, "metrics.csv")
        self.lane_info = lane_info
        self.command = command
        self._writer = None
        self._boards = None  # one tensorboardX SummaryWriter per lane, opened at the first row
        self._purge_step = None
        if resume:
            self._file = open(self.path, "a", newline="")
            return
        os.makedirs(out_dir, exist_ok=True)
        if os.path.exists(self.path) and not overwrite:
            raise FileExistsError(
                f"{out_dir!r} already holds a run ({self.path} exists); choose another --out-dir, "
                "pass --resume to go on with it or --overwrite to replace it.")
        write_text_atomic(os.path.join(out_dir, "config.json"), json.dumps(
            {"config": dataclasses.asdict(config), "lanes": lane_info, "command": command,
             "expert": expert_path, "device": device_description(), "run_options": run_options or {},
             "code_version": code_version(), "packages": package_versions(), "cpu": cpu_identity(),
             "started": datetime.datetime.now().isoformat(timespec="seconds")}, indent=2) + "\n")
        write_text_atomic(os.path.join(out_dir, "command.txt"), command + "\n")
        self._file = open(self.path, "w", newline="")

    def keep_until(self, frame: int):
        """Drop the rows after `frame` (atomically) and append from there; config.json's
        `resumes` records where the run went on (frame, device, code version), since a run
        carried from one lent machine to the next may go on on another card."""
        self._file.close()
        config_path = os.path.join(self.out_dir, "config.json")
        with open(config_path) as f:
            saved = json.load(f)
        saved.setdefault("resumes", []).append(
            {"frame": frame, "device": device_description(), "cpu": cpu_identity(),
             "code_version": code_version(), "at": datetime.datetime.now().isoformat(timespec="seconds")})
        write_text_atomic(config_path, json.dumps(saved, indent=2) + "\n")
        with open(self.path, newline="") as f:
            reader = csv.DictReader(f)
            fields, rows = reader.fieldnames, [r for r in reader if r.get("frame", "").isdigit()
                                                and int(r["frame"]) <= frame]
        with open(self.path, newline="") as f:
            head = f.readline()
        body = io.StringIO()
        writer = csv.DictWriter(body, fieldnames=fields, restval="")
        for r in rows:
            writer.writerow(r)
        write_text_atomic(self.path, head + body.getvalue())
        with open(os.path.join(self.out_dir, "command.txt"), "a") as f:
            f.write(f"# resumed from frame {frame}: {self.command}\n")
        self._purge_step = frame + 1
        self._file = open(self.path, "a", newline="")
        # a run begun before a column existed goes on without it, its header and rows unchanged
        self._writer = csv.DictWriter(self._file, fieldnames=fields, restval="", extrasaction="ignore")

    def write(self, frame: int, elapsed: float, fps: float, eval_returns: np.ndarray, summary: dict,
              metric_names: list[str], action_at_bound: Optional[np.ndarray] = None):
        """One row per lane. `action_at_bound` ([K], `Evaluation.action_at_bound`): a column of its
        own, from the first row on, where the caller measures it."""
        if self._writer is None:
            fields = (["frame", "lane", *self.lane_info[0], "eval_return", "eval_return_std"]
                      + (["eval_action_at_bound"] if action_at_bound is not None else [])
                      + ["elapsed_s", "frames_per_s", "train_return", "train_episodes"] + list(metric_names))
            self._writer = csv.DictWriter(self._file, fieldnames=fields, restval="")
            self._writer.writeheader()
        for lane, info in enumerate(self.lane_info):
            row = {"frame": frame, "lane": lane, **info,
                   "eval_return": float(eval_returns[lane].mean()),
                   "eval_return_std": float(eval_returns[lane].std()),
                   "elapsed_s": round(elapsed, 3), "frames_per_s": round(fps, 2)}
            if action_at_bound is not None:
                row["eval_action_at_bound"] = float(action_at_bound[lane])
            row.update({name: np.asarray(v[lane]).item() for name, v in summary.items()})
            self._writer.writerow(row)
            self._board(lane, row, frame)
        self._file.flush()

    def _board(self, lane: int, row: dict, frame: int):
        if self._boards is None:
            from tensorboardX import SummaryWriter

            self._boards = [SummaryWriter(os.path.join(self.out_dir, "tensorboard", f"lane{k}"),
                                          purge_step=self._purge_step, flush_secs=30)
                            for k in range(len(self.lane_info))]
        board = self._boards[lane]
        for name, value in row.items():
            if name not in ("frame", "lane", *self.lane_info[lane]) and np.isfinite(value):
                board.add_scalar(name, value, frame)
        board.flush()

    def close(self):
        self._file.close()
        for board in self._boards or []:
            board.close()


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--:--"
    m, sec = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m:02d}:{sec:02d}"


class _StopRequests:
    """SIGINT / SIGTERM while training: finish the chunk, checkpoint, stop (then default)."""

    def __init__(self):
        self.requested = False
        self._old = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        self.requested = True
        signal.signal(signum, self._old[signum])  # a second signal acts at once

    def __exit__(self, *exc):
        for sig, handler in self._old.items():
            signal.signal(sig, handler)


class RunComplete(Exception):
    """`train(resume=True)` on a run whose newest checkpoint is its last frame."""


def train(config: Config, expert: ExpertBuffer, key: jax.Array, lane_info: list[dict],
          log: Optional[RunLog] = None, progress: Callable[[str], None] = None,
          on_eval: Optional[Callable[[AgentState, int, np.ndarray], None]] = None,
          trainer: Optional[Trainer] = None, run_dir: Optional[str] = None,
          checkpoint_every: int = 0, resume: bool = False, video_every: int = 0):
    """Train all lanes for `config.num_train_frames` frames each; evaluate every
    `eval_every_frames` (and at frame 0). `on_eval(agents, frame, returns [K, E])` runs after
    each evaluation (train.py saves the policies there, so a run cut short keeps them).
    `trainer`: a `Trainer(config, len(lane_info))` to reuse (default: a new one).

    Checkpoints (laifo_jax/checkpoint.py) go to `run_dir` after the evaluation at every
    multiple of `checkpoint_every` frames (0: never) and when SIGINT or SIGTERM asks the
    run to stop, which it then does after that checkpoint. `resume`: go on from the newest
    checkpoint in `run_dir`, exactly as the run would have gone on.

    Videos (laifo_jax/video.py, pixel runs with a `run_dir`): the evaluations at every
    multiple of `video_every` frames and the last one are recorded to RUN_DIR/videos/, each
    lane's episodes beside the expert's (0: no videos). Recording does not change the
    evaluation: same episodes, same returns.
    Returns (final TrainState, list of eval dicts, stopped: bool).
    """
    from laifo_jax import checkpoint

    progress = progress or (lambda msg: print(msg, file=sys.stderr, flush=True))
    cfg, k = config, len(lane_info)
    trainer = trainer or Trainer(cfg, k)
    lane_keys, hparams = lane_keys_and_hparams(key, lane_info)
    ts = trainer.init(lane_keys, hparams)
    eval_key = jax.random.fold_in(key, 1 << 30)
    w = cfg.num_worlds
    chunk = max(cfg.eval_every_frames // w, 1)  # env steps per chunk
    total_steps = math.ceil(cfg.num_train_frames / w)

    names = trainer.metric_names(ts, expert)
    history = []
    start, frames_timed, time_timed = time.perf_counter(), 0, 0.0
    elapsed_before = 0.0  # wall-clock of the run before a resume
    summary = {}  # nothing trained before the first evaluation
    steps, evaluate_now, last_checkpoint = 0, True, None
    if resume:
        like = {"train": trainer.for_checkpoint(ts), "eval_key": eval_key, "elapsed_s": jnp.zeros((), jnp.float32)}
        frames_like = trainer.frames_like(ts)
        del ts  # the fresh replay's frames go before the restored ones are drawn
        restored = checkpoint.restore_latest(run_dir, like)
        if restored is None:
            raise FileNotFoundError(f"no checkpoint to resume from in {checkpoint.directory(run_dir)!r}; "
                                    "start the run afresh (without --resume).")
        last_checkpoint, state = restored
        if last_checkpoint // w >= total_steps:
            raise RunComplete(f"the run in {run_dir!r} is complete (its newest checkpoint is at frame "
                              f"{last_checkpoint:,} of {cfg.num_train_frames:,}); there is nothing to resume.")
        ts = trainer.from_checkpoint(state["train"], frames_like)
        eval_key, elapsed_before = state["eval_key"], float(state["elapsed_s"])
        steps, evaluate_now = last_checkpoint // w, False  # that frame's evaluation is logged
        if log is not None:
            log.keep_until(last_checkpoint)
        progress(f"resumed from the checkpoint at frame {last_checkpoint:,}")

    videos = run_dir is not None and trainer.pixels and video_every > 0
    expert_clips = None if expert is None or expert.frame_ndim != 3 else np.asarray(
        expert.frames[:video.EPISODES_PER_VIDEO])
    if videos and expert_clips is not None:
        video.write_expert_video(run_dir, expert_clips)

    def save(frame, elapsed):
        checkpoint.save(run_dir, frame, {"train": trainer.for_checkpoint(ts), "eval_key": eval_key,
                                         "elapsed_s": jnp.asarray(elapsed, jnp.float32)})
        return frame

    stopped, first_chunk = False, True
    with _StopRequests() as stop:
        while True:
            frame = steps * w
            if evaluate_now:
                eval_key, sub = jax.random.split(eval_key)
                if videos and (frame % video_every == 0 or steps >= total_steps):
                    evaluation, clips = trainer.evaluate_recording(ts.agent, sub)
                    video.write_eval_videos(run_dir, frame, clips, None if expert_clips is None else expert_clips[0])
                else:
                    evaluation = trainer.evaluate(ts.agent, sub)
                returns, at_bound = np.asarray(evaluation.returns), np.asarray(evaluation.action_at_bound)
                elapsed = elapsed_before + time.perf_counter() - start
                fps = frames_timed / time_timed if time_timed else float("nan")
                if log is not None:
                    log.write(frame, elapsed, fps, returns, summary, names, action_at_bound=at_bound)
                history.append({"frame": frame, "eval_return": returns.mean(axis=1),
                                "eval_action_at_bound": at_bound, **summary})
                if on_eval is not None:
                    on_eval(ts.agent, frame, returns)
                eta = (cfg.num_train_frames - frame) / fps if fps > 0 else float("nan")
                progress(f"frame {frame:>9,}/{cfg.num_train_frames:,}  {fps:7.1f} frames/s per lane  "
                         f"ETA {_duration(eta)}  eval return per lane: "
                         + " ".join(f"{r:.1f}" for r in returns.mean(axis=1)))
                periodic = (checkpoint_every > 0 and frame > 0
                            and frame // checkpoint_every > (last_checkpoint or 0) // checkpoint_every)
                if run_dir is not None and (periodic or (stop.requested and steps < total_steps)):
                    last_checkpoint = save(frame, elapsed)
                if stop.requested and steps < total_steps:
                    where = (f"checkpoint at frame {frame:,}; go on with --resume {run_dir}" if run_dir
                             else "no checkpoint (no run directory)")
                    progress(f"stopped by a signal after the evaluation at frame {frame:,}: {where}")
                    stopped = True
                    break
            evaluate_now = True
            if steps >= total_steps:
                break
            n = min(chunk, total_steps - steps)
            t0 = time.perf_counter()
            ts, step_log = trainer.train_chunk(ts, expert, n)
            step_log = jax.device_get(step_log)  # also waits for the chunk
            dt = time.perf_counter() - t0
            if not first_chunk:  # the first chunk of a process includes compilation
                frames_timed, time_timed = frames_timed + n * w, time_timed + dt
            first_chunk = False
            summary = _summarise(step_log)
            losses = np.asarray(step_log.metrics["critic_loss"])[np.asarray(step_log.updated)]  # [updates, K]
            bad = [i for i in range(k) if not np.all(np.isfinite(losses[:, i]))]
            if bad:
                kept = (f"the last checkpoint (frame {last_checkpoint:,}) is kept" if last_checkpoint is not None
                        else "no checkpoint was written")
                raise FloatingPointError(
                    f"non-finite critic loss in lane(s) {bad} ({[lane_info[i] for i in bad]}) before frame "
                    f"{(steps + n) * w}; {kept}. Lower the learning rate or check the data.")
            steps += n
    return ts, history, stopped


def default_expert_path(config: Config) -> str:
    """experts/TASK_{episodes}x{steps}_{size}px.npz: named by what it holds, so a small-scale
    cache is never mistaken for the paper's 100 episodes of 1000 steps."""
    return os.path.join("experts", f"{config.task_name}_{config.num_expert_episodes}x{config.episode_steps}_"
                                   f"{config.frame_size}px.npz")


def load_expert_buffer(config: Config, path: str, progress: Callable[[str], None] = None) -> ExpertBuffer:
    """The first `num_expert_episodes` episodes of an expert file, on the device: frames
    (observation="pixels") or states, with actions for algo="lail"."""
    from laifo_jax.expert_data import ExpertDataError, load_expert_data
    from laifo_jax.experts import note_if_rendered_from_another_expert

    pixels = config.observation == "pixels"
    data = load_expert_data(path, task=config.task_name, frame_size=config.frame_size if pixels else None,
                            require_actions=config.algo in NEEDS_EXPERT_ACTIONS)
    if not pixels and data.states is None:
        raise ExpertDataError(f"{path}: has no 'states', which state-based imitation (DAC / DACfO) "
                              "needs; collect the expert data with states.")
    if data.episode_steps <= config.n_step:
        raise ValueError(f"{path}: episodes of {data.episode_steps} steps are too short for "
                         f"n_step={config.n_step}; collect longer episodes.")
    if data.policy == "random" and progress is not None:
        progress(f"WARNING: {path} holds random-policy episodes, not an expert's: fine to test the "
                 "pipeline, meaningless as imitation results.")
    if progress is not None:
        note_if_rendered_from_another_expert(data.policy, path, config.task_name, progress)
    e = min(config.num_expert_episodes, data.num_episodes)
    actions = None if data.actions is None or config.algo not in NEEDS_EXPERT_ACTIONS else data.actions[:e]
    observations = data.frames[:e] if pixels else data.states[:e]
    return replay_lib.expert_from_config(config, observations, actions)
