"""Device-resident replay of uint8 pixel transitions, each frame stored once.

Frame stacks and n-step transitions are rebuilt by indexing at sample time, which is
what the reference's `EfficientReplayBuffer` does on the host; here everything is a
pytree of device arrays and every function is pure (jit/vmap-able).

Agent buffer (`ReplayBuffer`)
-----------------------------
One ring of `T = capacity // num_worlds` slots per world ([W, T, ...] arrays). A slot is

    (frame [H, W, 3], action [A], reward, first, qpos [Q])

`first=True` marks the first frame of an episode (the reset frame; its action and
reward are 0). Otherwise `frame` is the frame the env produced after taking `action`,
and `reward` is that step's reward. Slots of one world are written in time order.
`qpos` holds the joint positions the frame was rendered from (Q = 0: none kept): a frame
depends on them alone, so a checkpoint keeps them in place of the frames (84x84x3 bytes
against 4*nq) and the env draws the frames again on resume (`envs.core.Env.render_positions`).

Writing, with the env's semantics (see `envs/core.py`: after each step the env reports
`last_frame`, the frame the step ended in before any auto-reset, `reward`, `done`, and,
where done, the new episode's first frame in `pixels[..., -3:]`):

    buf = add_reset(buf, first_frame, qpos=first_qpos)   # once, after env.reset: [W, H, W, 3]
    loop:
        buf = add(buf, action, reward, last_frame, done, reset_frame, last_qpos, reset_qpos)
        # == add_env_step(buf, action, env_state)

`add` writes one step slot (last_frame, action, reward, first=False) for every world
and, for the worlds with `done`, a second slot (reset_frame, 0, 0, first=True). So a
world that ends an episode advances by two slots that step; worlds keep their own write
pointers. Inside a jitted training step the buffer must be donated (or be a loop carry)
so that XLA updates it in place: `jax.jit(add, donate_argnums=0)`.

Sampling rule. A transition is indexed by the slot i of its observation's newest frame:

    obs       = stack(i)                         [H, W, 3*S], oldest frame first
    action    = action[i+1]                      (the action taken at obs)
    reward    = sum_{k<n} gamma^k reward[i+1+k]  (n-step discounted task reward)
    discount  = gamma^n
    next_obs  = stack(i+n)

where stack(j) = frames (j-o_{S-1}, ..., j-o_1, j), o_0 = 0,
o_k = o_{k-1} + (0 if first[j - o_{k-1}] else 1): the frames walk back from j and stop
at the episode's first frame, which is repeated, exactly as the env's observation is
(its first observation is its first frame repeated S times). Slot i is valid when

  - slots i+1..i+n exist (written after i), and none of them is `first`, i.e. the
    n-step window stays inside one episode (the episode's last frame can be `next_obs`);
  - every frame that stack(i) reads is still in the ring (not overwritten, not
    unwritten); stack(i+n) then is too.

`sample` draws B valid slots uniformly (with replacement) over all worlds: the valid
mask is derived from `first`, the write pointers and fill counts at sample time (no
separately maintained mask to get out of sync), and an integer cumsum + searchsorted
picks exactly-uniform indices. The discount is always gamma^n: dm_control tasks only end
by the time limit, which is a truncation (the reference bootstraps through it too).
Capacity counts slots, so an episode of L steps takes L+1 slots.

State buffers (DAC / DACfO / the state-based expert) store the flat state observation
[S] float32 in place of the frame (`create(..., frame_shape=(S,))`, frame_stack 1);
everything else is the same.

Expert buffer (`ExpertBuffer`)
------------------------------
Built from arrays `frames` uint8 [E, L+1, H, W, 3] (frame 0 = reset frame) and optional
`actions` [E, L, A] (actions[e, t] taken at frame t). Transition (e, t), t in [0, L-n],
uniform over all E*(L-n+1): obs = stack(t) (frames max(t-k, 0)), next_obs = stack(t+n),
action = actions[e, t] (None without actions). Same stacking rule as above.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


class Transition(NamedTuple):
    obs: jax.Array  # [B, H, W, 3*S] uint8
    action: jax.Array  # [B, A] float32
    reward: jax.Array  # [B] n-step discounted task reward
    discount: jax.Array  # [B] gamma^n
    next_obs: jax.Array  # [B, H, W, 3*S] uint8, n steps later


class ExpertTransition(NamedTuple):
    obs: jax.Array  # [B, H, W, 3*S] uint8
    next_obs: jax.Array  # [B, H, W, 3*S] uint8, n steps later
    action: Optional[jax.Array]  # [B, A] or None


@struct.dataclass
class ReplayBuffer:
    frames: jax.Array  # [W, T, H, W, C] uint8
    action: jax.Array  # [W, T, A] float32, action that led to the slot's frame
    reward: jax.Array  # [W, T] float32, reward of that step
    first: jax.Array  # [W, T] bool, slot holds an episode's first frame
    qpos: jax.Array  # [W, T, Q] float32 joint positions the slot's frame shows (Q = 0: not kept)
    pos: jax.Array  # [W] int32, next slot to write
    filled: jax.Array  # [W] int32, slots written so far, saturating at T
    frame_stack: int = struct.field(pytree_node=False, default=3)
    n_step: int = struct.field(pytree_node=False, default=3)
    discount: float = struct.field(pytree_node=False, default=0.99)
    frame_ndim: int = struct.field(pytree_node=False, default=3)  # 3: [H, W, C] images; 1: [S] states

    # From `first`, not `frames`: a checkpoint's buffer has no frames (None) until re-rendered.
    @property
    def num_worlds(self) -> int:
        return self.first.shape[-2]

    @property
    def slots_per_world(self) -> int:
        return self.first.shape[-1]


def create(capacity: int, num_worlds: int, action_dim: int, frame_shape=(84, 84, 3),
           frame_stack: int = 3, n_step: int = 3, discount: float = 0.99, qpos_size: int = 0) -> ReplayBuffer:
    """An empty buffer of `capacity` slots in total (capacity // num_worlds per world).

    frame_shape: (H, W, C) uint8 frames, or (S,) float32 state vectors (stacks then
    concatenate along the last axis as well). Memory ~ capacity * prod(frame_shape) bytes
    for frames (1M 84x84x3 frames: 21.2 GB). qpos_size: joint positions kept per slot
    (the model's nq, for frames a checkpoint re-renders; 0: none).
    """
    if num_worlds < 1:
        raise ValueError(f"replay.create: num_worlds must be >= 1, got {num_worlds}.")
    t = capacity // num_worlds
    need = n_step + frame_stack + 1
    if t < need:
        raise ValueError(
            f"replay.create: capacity {capacity} gives {t} slots per world for {num_worlds} worlds; "
            f"need at least n_step + frame_stack + 1 = {need}. Raise capacity (Config.replay_capacity).")
    if frame_stack < 1 or n_step < 1:
        raise ValueError(f"replay.create: frame_stack and n_step must be >= 1, got {frame_stack}, {n_step}.")
    w = num_worlds
    dtype = jnp.uint8 if len(frame_shape) == 3 else jnp.float32
    return ReplayBuffer(
        frames=jnp.zeros((w, t, *frame_shape), dtype),
        action=jnp.zeros((w, t, action_dim), jnp.float32),
        reward=jnp.zeros((w, t), jnp.float32),
        first=jnp.zeros((w, t), bool),
        qpos=jnp.zeros((w, t, qpos_size), jnp.float32),
        pos=jnp.zeros((w,), jnp.int32),
        filled=jnp.zeros((w,), jnp.int32),
        frame_stack=frame_stack, n_step=n_step, discount=float(discount), frame_ndim=len(frame_shape))


def from_config(config, num_worlds: int, action_dim: int, frame_shape=None, qpos_size: int = 0) -> ReplayBuffer:
    """frame_shape: default (frame_size, frame_size, 3); pass (state_dim,) for states."""
    s = config.frame_size
    return create(config.replay_capacity, num_worlds, action_dim, frame_shape or (s, s, 3),
                  config.frame_stack, config.n_step, config.discount, qpos_size)


def _write(buf: ReplayBuffer, mask, frame, action, reward, first, qpos) -> ReplayBuffer:
    """Write one slot for each world where `mask`, at its write pointer."""
    if qpos is None and buf.qpos.shape[-1]:
        raise ValueError("replay: this buffer keeps the joint positions of its frames (qpos_size > 0), "
                         "for checkpoints to re-render them; pass qpos (last_qpos / reset_qpos) with each frame.")
    t = buf.slots_per_world
    w = jnp.arange(buf.num_worlds)
    idx = jnp.where(mask, buf.pos, t)  # out of range -> dropped
    put = lambda arr, val: arr.at[w, idx].set(val.astype(arr.dtype), mode="drop")
    return buf.replace(
        frames=put(buf.frames, frame),
        action=put(buf.action, action),
        reward=put(buf.reward, reward),
        first=put(buf.first, first),
        qpos=buf.qpos if qpos is None else put(buf.qpos, qpos),
        pos=jnp.where(mask, (buf.pos + 1) % t, buf.pos),
        filled=jnp.where(mask, jnp.minimum(buf.filled + 1, t), buf.filled))


def add_reset(buf: ReplayBuffer, first_frame: jax.Array, mask=None, qpos=None) -> ReplayBuffer:
    """Start an episode in every world (or those in `mask`): write its first frame (and
    the joint positions [W, Q] it shows, if the buffer keeps them)."""
    w = buf.num_worlds
    mask = jnp.ones((w,), bool) if mask is None else jnp.asarray(mask, bool)
    a = jnp.zeros((w, buf.action.shape[-1]), jnp.float32)
    return _write(buf, mask, first_frame, a, jnp.zeros((w,)), jnp.ones((w,), bool), qpos)


def add(buf: ReplayBuffer, action, reward, last_frame, done, reset_frame,
        last_qpos=None, reset_qpos=None) -> ReplayBuffer:
    """Record one env step of all worlds.

    action [W, A]: the action taken; reward [W]; last_frame [W, H, W, 3]: the frame the
    step ended in (before any auto-reset); done [W]: the episode ended; reset_frame
    [W, H, W, 3]: the new episode's first frame (read where done only). last_qpos and
    reset_qpos [W, Q]: the joint positions those frames show (for a buffer that keeps them).
    """
    w = buf.num_worlds
    buf = _write(buf, jnp.ones((w,), bool), last_frame, action, reward, jnp.zeros((w,), bool), last_qpos)
    return add_reset(buf, reset_frame, done, reset_qpos)


def add_env_step(buf: ReplayBuffer, action, env_state) -> ReplayBuffer:
    """`add` from an `envs.core.EnvState` returned by `Env.step(state, action)`."""
    if buf.frame_ndim == 1:  # a state buffer stores the flat state observation
        return add(buf, action, env_state.reward, env_state.last_obs, env_state.done, env_state.obs)
    c = buf.frames.shape[-1]
    keeps_qpos = buf.qpos.shape[-1] > 0
    return add(buf, action, env_state.reward, env_state.last_frame, env_state.done,
               env_state.pixels[..., -c:], env_state.last_qpos if keeps_qpos else None,
               env_state.data.qpos if keeps_qpos else None)


def _ages(buf: ReplayBuffer) -> jax.Array:
    """[W, T] how many writes ago each slot was written (0 = newest; >= filled: never)."""
    t = buf.slots_per_world
    return (buf.pos[:, None] - 1 - jnp.arange(t)[None, :]) % t


def written_mask(buf: ReplayBuffer) -> jax.Array:
    """[W, T] bool: the slot holds a written frame (not yet written slots are zeros)."""
    return _ages(buf) < buf.filled[:, None]


def _stack_offsets(first, w, j, frame_stack: int, t: int):
    """[o_0 .. o_{S-1}]: how far back each frame of stack(j) lies (see module doc)."""
    offs = [jnp.zeros_like(j)]
    for _ in range(1, frame_stack):
        cur = offs[-1]
        offs.append(cur + jnp.where(first[w, (j - cur) % t], 0, 1))
    return offs


def valid_mask(buf: ReplayBuffer) -> jax.Array:
    """[W, T] bool: slot i can be sampled as a transition's observation."""
    t, n = buf.slots_per_world, buf.n_step
    w = jnp.arange(buf.num_worlds)[:, None]
    i = jnp.arange(t)[None, :]
    filled = buf.filled[:, None]
    age = _ages(buf)
    ok = (age < filled) & (age >= n)
    for k in range(1, n + 1):
        ok &= ~buf.first[w, (i + k) % t]
    back = _stack_offsets(buf.first, w, i, buf.frame_stack, t)[-1]
    return ok & (age + back < filled)


def num_valid(buf: ReplayBuffer) -> jax.Array:
    """How many transitions `sample` can draw from (sampling needs > 0)."""
    return jnp.sum(valid_mask(buf), dtype=jnp.int32)


def sample_indices(buf: ReplayBuffer, key: jax.Array, batch_size: int):
    """(world [B], slot [B]) uniform over valid slots, with replacement.

    Meaningless while `num_valid(buf) == 0` (returns the last slot then).
    """
    t = buf.slots_per_world
    flat_valid = valid_mask(buf).reshape(-1)
    csum = jnp.cumsum(flat_valid, dtype=jnp.int32)
    total = csum[-1]
    u = jax.random.randint(key, (batch_size,), 0, jnp.maximum(total, 1), dtype=jnp.int32)
    flat = jnp.searchsorted(csum, u, side="right")  # first index with csum > u
    flat = jnp.minimum(flat, flat_valid.shape[0] - 1).astype(jnp.int32)
    return flat // t, flat % t


def _stack_frames(frames, idx_w, slots):
    """frames [W, T, *F], idx_w [B], slots [B, S] -> [B, *F[:-1], S*F[-1]], oldest first."""
    parts = frames[idx_w[:, None], slots]  # [B, S, *F]
    return jnp.concatenate([parts[:, k] for k in range(parts.shape[1])], axis=-1)


def gather(buf: ReplayBuffer, world: jax.Array, slot: jax.Array) -> Transition:
    """The transitions at the given (world, slot) pairs (see the module's sampling rule)."""
    t, n, s = buf.slots_per_world, buf.n_step, buf.frame_stack

    def stack(j):
        offs = _stack_offsets(buf.first, world, j, s, t)
        slots = jnp.stack([(j - offs[s - 1 - k]) % t for k in range(s)], axis=1)
        return _stack_frames(buf.frames, world, slots)

    steps = jnp.stack([(slot + 1 + k) % t for k in range(n)], axis=1)  # [B, n]
    gammas = jnp.asarray(np.power(buf.discount, np.arange(n)).astype(np.float32))
    reward = jnp.sum(buf.reward[world[:, None], steps] * gammas, axis=1)
    discount = jnp.full(world.shape, np.float32(buf.discount ** n))
    return Transition(obs=stack(slot), action=buf.action[world, (slot + 1) % t], reward=reward,
                      discount=discount, next_obs=stack((slot + n) % t))


def sample(buf: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
    """B transitions uniform over the valid ones (see the module's sampling rule)."""
    world, slot = sample_indices(buf, key, batch_size)
    return gather(buf, world, slot)


# ---------------------------------------------------------------------------------------
# Expert buffer


@struct.dataclass
class ExpertBuffer:
    frames: jax.Array  # [E, L+1, H, W, C] uint8 (or [E, L+1, S] float32 states)
    action: Optional[jax.Array]  # [E, L, A] float32 or None
    frame_stack: int = struct.field(pytree_node=False, default=3)
    n_step: int = struct.field(pytree_node=False, default=3)
    frame_ndim: int = struct.field(pytree_node=False, default=3)

    @property
    def num_episodes(self) -> int:
        return self.frames.shape[-2 - self.frame_ndim]

    @property
    def episode_steps(self) -> int:
        return self.frames.shape[-1 - self.frame_ndim] - 1


def create_expert(frames, actions=None, frame_stack: int = 3, n_step: int = 3) -> ExpertBuffer:
    """An expert buffer on the default device from frames uint8 [E, L+1, H, W, 3] or
    states float32 [E, L+1, S] (+ actions [E, L, A])."""
    shape = tuple(np.shape(frames))
    dtype = np.dtype(frames.dtype) if hasattr(frames, "dtype") else np.asarray(frames).dtype
    is_states = len(shape) == 3 and dtype.kind == "f"
    if not is_states and (len(shape) != 5 or dtype != np.uint8):
        raise ValueError(f"create_expert: need frames uint8 [E, L+1, H, W, C] or states float "
                         f"[E, L+1, S], got {dtype} {shape}.")
    e, l1 = shape[:2]
    if l1 - 1 < n_step:
        raise ValueError(f"create_expert: episodes have {l1 - 1} steps, fewer than n_step={n_step}.")
    if actions is not None:
        ashape = tuple(np.shape(actions))
        if len(ashape) != 3 or ashape[:2] != (e, l1 - 1):
            raise ValueError(f"create_expert: actions must be [E, L, A] = [{e}, {l1 - 1}, A] to match "
                             f"frames {shape}, got {ashape}.")
        actions = jnp.asarray(actions, jnp.float32)
    frames = jnp.asarray(frames, jnp.float32) if is_states else jnp.asarray(frames)
    return ExpertBuffer(frames=frames, action=actions, frame_stack=frame_stack, n_step=n_step,
                        frame_ndim=1 if is_states else 3)


def expert_from_config(config, frames, actions=None) -> ExpertBuffer:
    return create_expert(frames, actions, config.frame_stack, config.n_step)


def expert_sample_indices(buf: ExpertBuffer, key: jax.Array, batch_size: int):
    """(episode [B], t [B]) uniform over the E * (L - n + 1) transitions."""
    ke, kt = jax.random.split(key)
    e = jax.random.randint(ke, (batch_size,), 0, buf.num_episodes, dtype=jnp.int32)
    t = jax.random.randint(kt, (batch_size,), 0, buf.episode_steps - buf.n_step + 1, dtype=jnp.int32)
    return e, t


def expert_gather(buf: ExpertBuffer, episode: jax.Array, t: jax.Array) -> ExpertTransition:
    s = buf.frame_stack

    def stack(j):
        slots = jnp.stack([jnp.maximum(j - (s - 1 - k), 0) for k in range(s)], axis=1)
        return _stack_frames(buf.frames, episode, slots)

    action = None if buf.action is None else buf.action[episode, t]
    return ExpertTransition(obs=stack(t), next_obs=stack(t + buf.n_step), action=action)


def expert_sample(buf: ExpertBuffer, key: jax.Array, batch_size: int) -> ExpertTransition:
    e, t = expert_sample_indices(buf, key, batch_size)
    return expert_gather(buf, e, t)
