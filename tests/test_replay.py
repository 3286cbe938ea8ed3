"""Replay and expert buffers against a plain NumPy reference of the env's semantics.

The reference keeps, per world, every slot ever written together with the frame stack
the env itself would show (a deque: reset -> first frame x S; step -> drop oldest, append
the new frame), so the expected observations do not reuse the buffer's index arithmetic.
"""

from collections import namedtuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from laifo_jax import replay

GAMMA = 0.9


class RefWorld:
    """One world's full history (never overwritten) plus the env-style frame stack."""

    def __init__(self, frame_stack):
        self.s = frame_stack
        self.slots = []  # dicts: frame, action, reward, first, stack (tuple of slot ids)
        self.stack = None

    def _append(self, frame, action, reward, first):
        sid = len(self.slots)
        self.stack = [sid] * self.s if first else self.stack[1:] + [sid]
        self.slots.append(dict(frame=frame, action=action, reward=reward, first=first,
                               stack=tuple(self.stack)))

    def reset(self, frame, action_dim):
        self._append(frame, np.zeros(action_dim, np.float32), 0.0, True)

    def step(self, frame, action, reward):
        self._append(frame, action, reward, False)

    def valid(self, a, n, t_cap):
        c = len(self.slots)
        lo = max(0, c - t_cap)
        if a < lo or a + n > c - 1:
            return False
        if any(self.slots[a + k]["first"] for k in range(1, n + 1)):
            return False
        return min(self.slots[a]["stack"]) >= lo

    def obs(self, a):
        return np.concatenate([self.slots[i]["frame"] for i in self.slots[a]["stack"]], axis=-1)

    def transition(self, a, n):
        reward = sum(np.float32(GAMMA ** k) * np.float32(self.slots[a + 1 + k]["reward"]) for k in range(n))
        return self.obs(a), self.slots[a + 1]["action"], reward, GAMMA ** n, self.obs(a + n)


def run_episodes(rng, num_worlds, t_cap, steps, n_step, frame_stack, frame_shape=(4, 5, 3),
                 action_dim=2, max_len=6, check_every=None):
    """Drive both buffers with random episodes; yield (buf, refs) at checkpoints."""
    buf = replay.create(num_worlds * t_cap, num_worlds, action_dim, frame_shape, frame_stack, n_step, GAMMA)
    add = jax.jit(replay.add)
    refs = [RefWorld(frame_stack) for _ in range(num_worlds)]
    frames = rng.integers(0, 256, (num_worlds, *frame_shape), dtype=np.uint8)
    buf = replay.add_reset(buf, frames)
    for w in range(num_worlds):
        refs[w].reset(frames[w], action_dim)
    lengths = rng.integers(1, max_len + 1, num_worlds)
    count = np.zeros(num_worlds, int)
    for step in range(1, steps + 1):
        action = rng.uniform(-1, 1, (num_worlds, action_dim)).astype(np.float32)
        reward = rng.uniform(0, 1, num_worlds).astype(np.float32)
        last = rng.integers(0, 256, (num_worlds, *frame_shape), dtype=np.uint8)
        count += 1
        done = count >= lengths
        fresh = rng.integers(0, 256, (num_worlds, *frame_shape), dtype=np.uint8)
        buf = add(buf, action, reward, last, done, fresh)
        for w in range(num_worlds):
            refs[w].step(last[w], action[w], reward[w])
            if done[w]:
                refs[w].reset(fresh[w], action_dim)
                count[w] = 0
                lengths[w] = rng.integers(1, max_len + 1)
        if check_every is None or step % check_every == 0 or step == steps:
            yield step, buf, refs


def expected_mask(refs, n, t_cap):
    mask = np.zeros((len(refs), t_cap), bool)
    for w, ref in enumerate(refs):
        c = len(ref.slots)
        for a in range(max(0, c - t_cap), c):
            mask[w, a % t_cap] = ref.valid(a, n, t_cap)
    return mask


def ring_to_absolute(ref, r, t_cap):
    c = len(ref.slots)
    return max(a for a in range(max(0, c - t_cap), c) if a % t_cap == r)


@pytest.mark.parametrize("n_step,frame_stack", [(3, 3), (1, 3), (2, 1)])
def test_matches_numpy_reference(n_step, frame_stack):
    rng = np.random.default_rng(n_step * 10 + frame_stack)
    t_cap = 13
    checked = 0
    valid_mask, gather = jax.jit(replay.valid_mask), jax.jit(replay.gather)
    for step, buf, refs in run_episodes(rng, 3, t_cap, 45, n_step, frame_stack, check_every=4):
        mask = np.asarray(valid_mask(buf))
        np.testing.assert_array_equal(mask, expected_mask(refs, n_step, t_cap), err_msg=f"step {step}")
        w_idx, r_idx = np.nonzero(mask)
        if len(w_idx) == 0:
            continue
        pad = mask.size - len(w_idx)  # fixed-size index arrays: one compile of gather
        got = gather(buf, jnp.asarray(np.pad(w_idx, (0, pad)), jnp.int32),
                     jnp.asarray(np.pad(r_idx, (0, pad)), jnp.int32))
        got = replay.Transition(*map(np.asarray, got))
        for b, (w, r) in enumerate(zip(w_idx, r_idx)):
            a = ring_to_absolute(refs[w], r, t_cap)
            obs, action, reward, discount, next_obs = refs[w].transition(a, n_step)
            np.testing.assert_array_equal(got.obs[b], obs)
            np.testing.assert_array_equal(got.next_obs[b], next_obs)
            np.testing.assert_array_equal(got.action[b], action)
            np.testing.assert_allclose(got.reward[b], reward, rtol=1e-6)
            np.testing.assert_allclose(got.discount[b], discount, rtol=1e-6)
            checked += 1
    # The ring wrapped several times (45 steps + resets into 13 slots) and many
    # transitions were compared, including ones whose stacks start at an episode start.
    assert checked > 50


def test_episode_start_repeats_first_frame_like_the_env():
    rng = np.random.default_rng(0)
    *_, (_, buf, refs) = run_episodes(rng, 1, 40, 6, 1, 3, max_len=100)
    f = [s["frame"] for s in refs[0].slots]  # one episode: f0 (reset), f1..f6
    got = replay.gather(buf, jnp.zeros(3, jnp.int32), jnp.array([0, 1, 2], jnp.int32))
    np.testing.assert_array_equal(np.asarray(got.obs[0]), np.concatenate([f[0]] * 3, -1))
    np.testing.assert_array_equal(np.asarray(got.obs[1]), np.concatenate([f[0], f[0], f[1]], -1))
    np.testing.assert_array_equal(np.asarray(got.obs[2]), np.concatenate([f[0], f[1], f[2]], -1))
    np.testing.assert_array_equal(np.asarray(got.next_obs[0]), np.concatenate([f[0], f[0], f[1]], -1))


def test_done_boundaries():
    """No transition crosses an episode end; the last frame can be next_obs."""
    w, t_cap, n = 1, 64, 3
    buf = replay.create(t_cap, w, 1, (2, 2, 3), 3, n, GAMMA)
    frame = lambda v: jnp.full((w, 2, 2, 3), v, jnp.uint8)
    buf = replay.add_reset(buf, frame(0))  # slot 0
    for i in range(1, 6):  # slots 1..5, the step into slot 5 ends the episode
        buf = replay.add(buf, jnp.full((w, 1), i, jnp.float32), jnp.full((w,), i, jnp.float32),
                         frame(i), jnp.array([i == 5]), frame(100))  # slot 6 = reset frame
    buf = replay.add(buf, jnp.zeros((w, 1)), jnp.ones((w,)), frame(101), jnp.array([False]), frame(0))
    mask = np.asarray(replay.valid_mask(buf))[0]
    # Episode 1: slots 0..5 (6 frames, 5 steps) -> obs slots 0, 1, 2 (2 + 3 = 5 is last).
    # Episode 2: slots 6, 7 -> nothing yet with n = 3.
    np.testing.assert_array_equal(np.nonzero(mask)[0], [0, 1, 2])
    got = replay.gather(buf, jnp.zeros(1, jnp.int32), jnp.array([2], jnp.int32))
    assert int(got.next_obs[0, 0, 0, -1]) == 5
    np.testing.assert_allclose(float(got.reward[0]), 3 + 4 * GAMMA + 5 * GAMMA ** 2, rtol=1e-6)
    assert float(got.action[0, 0]) == 3.0


def test_empty_and_reset_only_buffers_have_nothing_to_sample():
    buf = replay.create(40, 2, 3, (2, 2, 3), 3, 3, GAMMA)
    assert int(replay.num_valid(buf)) == 0
    buf = replay.add_reset(buf, jnp.zeros((2, 2, 2, 3), jnp.uint8))
    assert int(replay.num_valid(buf)) == 0


def test_sampling_is_uniform_over_valid_and_equals_gather():
    rng = np.random.default_rng(3)
    *_, (_, buf, refs) = run_episodes(rng, 3, 11, 30, 2, 3)
    mask = np.asarray(replay.valid_mask(buf))
    nv = int(mask.sum())
    assert nv > 5 and int(replay.num_valid(buf)) == nv
    key = jax.random.key(0)
    w, r = replay.sample_indices(buf, key, 20000)
    w, r = np.asarray(w), np.asarray(r)
    assert mask[w, r].all()
    counts = np.zeros_like(mask, int)
    np.add.at(counts, (w, r), 1)
    expect = 20000 / nv
    assert np.all(np.abs(counts[mask] - expect) < 0.25 * expect), counts[mask]
    small = replay.sample(buf, key, 7)
    wi, ri = replay.sample_indices(buf, key, 7)
    ref = replay.gather(buf, wi, ri)
    for x, y in zip(small, ref):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_real_size_shapes_and_jit_vmap():
    w, a = 2, 6
    buf = replay.create(64, w, a)
    buf = replay.add_reset(buf, jnp.ones((w, 84, 84, 3), jnp.uint8))
    add = jax.jit(replay.add, donate_argnums=0)
    for i in range(5):
        buf = add(buf, jnp.zeros((w, a)), jnp.ones((w,)), jnp.full((w, 84, 84, 3), i, jnp.uint8),
                  jnp.zeros((w,), bool), jnp.zeros((w, 84, 84, 3), jnp.uint8))
    batch = jax.jit(replay.sample, static_argnums=2)(buf, jax.random.key(0), 4)
    assert batch.obs.shape == (4, 84, 84, 9) and batch.obs.dtype == jnp.uint8
    assert batch.next_obs.shape == (4, 84, 84, 9)
    assert batch.action.shape == (4, a) and batch.reward.shape == (4,) and batch.discount.shape == (4,)
    np.testing.assert_allclose(np.asarray(batch.discount), 0.99 ** 3, rtol=1e-6)
    # a stack of buffers (one per seed) samples under vmap
    bufs = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), buf)
    keys = jax.random.split(jax.random.key(1), 2)
    vb = jax.vmap(replay.sample, in_axes=(0, 0, None))(bufs, keys, 4)
    assert vb.obs.shape == (2, 4, 84, 84, 9)


def test_add_env_step_reads_env_state():
    Env = namedtuple("Env", "reward last_frame done pixels")
    w = 2
    buf = replay.create(40, w, 1, (2, 2, 3), 3, 1, GAMMA)
    buf = replay.add_reset(buf, jnp.zeros((w, 2, 2, 3), jnp.uint8))
    pixels = jnp.concatenate([jnp.full((w, 2, 2, 3), 9, jnp.uint8)] * 2 + [jnp.full((w, 2, 2, 3), 7, jnp.uint8)], -1)
    env = Env(jnp.array([1.0, 2.0]), jnp.full((w, 2, 2, 3), 5, jnp.uint8), jnp.array([True, False]), pixels)
    buf = replay.add_env_step(buf, jnp.ones((w, 1)), env)
    np.testing.assert_array_equal(np.asarray(buf.pos), [3, 2])
    assert int(buf.frames[0, 1, 0, 0, 0]) == 5 and int(buf.frames[0, 2, 0, 0, 0]) == 7
    assert bool(buf.first[0, 2]) and not bool(buf.first[1, 2])
    np.testing.assert_array_equal(np.asarray(buf.reward[:, 1]), [1.0, 2.0])


def test_a_buffer_keeping_joint_positions_writes_them_beside_each_frame():
    Env = namedtuple("Env", "reward last_frame done pixels last_qpos data")
    Data = namedtuple("Data", "qpos")
    w = 2
    buf = replay.create(40, w, 1, (2, 2, 3), 3, 1, GAMMA, qpos_size=2)
    with pytest.raises(ValueError, match="keeps the joint positions.*pass qpos"):
        replay.add_reset(buf, jnp.zeros((w, 2, 2, 3), jnp.uint8))
    buf = replay.add_reset(buf, jnp.zeros((w, 2, 2, 3), jnp.uint8), qpos=jnp.full((w, 2), 1.0))
    frames = jnp.zeros((w, 2, 2, 9), jnp.uint8)
    env = Env(jnp.zeros(w), frames[..., :3], jnp.array([True, False]), frames, jnp.full((w, 2), 2.0),
              Data(jnp.full((w, 2), 3.0)))
    buf = replay.add_env_step(buf, jnp.ones((w, 1)), env)
    # world 0: reset (1), the step's last positions (2), the new episode's (3); world 1 did not reset
    np.testing.assert_array_equal(np.asarray(buf.qpos[0, :3, 0]), [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(np.asarray(buf.qpos[1, :3, 0]), [1.0, 2.0, 0.0])
    np.testing.assert_array_equal(np.asarray(replay.written_mask(buf))[:, :4], [[1, 1, 1, 0], [1, 1, 0, 0]])


def test_capacity_too_small_is_a_clear_error():
    with pytest.raises(ValueError, match="capacity"):
        replay.create(10, 4, 1)


# ---------------------------------------------------------------------------------------
# Expert buffer


def expert_reference(frames, actions, e, t, n, s):
    obs = np.concatenate([frames[e, max(t - k, 0)] for k in reversed(range(s))], -1)
    nxt = np.concatenate([frames[e, max(t + n - k, 0)] for k in reversed(range(s))], -1)
    return obs, nxt, None if actions is None else actions[e, t]


@pytest.mark.parametrize("n_step,with_actions", [(3, True), (1, False)])
def test_expert_buffer_matches_numpy(n_step, with_actions):
    rng = np.random.default_rng(7)
    e_, l_ = 3, 6
    frames = rng.integers(0, 256, (e_, l_ + 1, 4, 5, 3), dtype=np.uint8)
    actions = rng.uniform(-1, 1, (e_, l_, 2)).astype(np.float32) if with_actions else None
    buf = replay.create_expert(frames, actions, frame_stack=3, n_step=n_step)
    ee, tt = np.meshgrid(np.arange(e_), np.arange(l_ - n_step + 1), indexing="ij")
    ee, tt = ee.ravel(), tt.ravel()
    got = replay.expert_gather(buf, jnp.asarray(ee), jnp.asarray(tt))
    assert (got.action is None) == (not with_actions)
    got = jax.tree_util.tree_map(np.asarray, got)
    for b, (e, t) in enumerate(zip(ee, tt)):
        obs, nxt, act = expert_reference(frames, actions, e, t, n_step, 3)
        np.testing.assert_array_equal(got.obs[b], obs)
        np.testing.assert_array_equal(got.next_obs[b], nxt)
        if with_actions:
            np.testing.assert_array_equal(got.action[b], act)
    e_s, t_s = replay.expert_sample_indices(buf, jax.random.key(0), 5000)
    t_s = np.asarray(t_s)
    assert t_s.min() == 0 and t_s.max() == l_ - n_step  # last valid: next_obs = last frame
    assert set(np.asarray(e_s)) == set(range(e_))
    sample = replay.expert_sample(buf, jax.random.key(0), 4)
    assert sample.obs.shape == (4, 4, 5, 9)


def test_expert_buffer_real_size_and_errors():
    frames = np.zeros((2, 5, 84, 84, 3), np.uint8)
    buf = replay.create_expert(frames, np.zeros((2, 4, 6), np.float32))
    s = jax.jit(replay.expert_sample, static_argnums=2)(buf, jax.random.key(0), 4)
    assert s.obs.shape == (4, 84, 84, 9) and s.next_obs.shape == (4, 84, 84, 9) and s.action.shape == (4, 6)
    with pytest.raises(ValueError, match="uint8"):
        replay.create_expert(frames.astype(np.float32))
    with pytest.raises(ValueError, match="actions"):
        replay.create_expert(frames, np.zeros((2, 5, 6), np.float32))
    with pytest.raises(ValueError, match="n_step"):
        replay.create_expert(frames[:, :3], n_step=3)
