"""The batched env's pixel observations, frame stacking, auto-reset and NaN handling."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs

N_WORLDS = 2


@pytest.fixture(scope="module")
def env():
    # Short episodes so the auto-reset happens within a few steps.
    return envs.make("cheetah_run", N_WORLDS, episode_steps=4)


@pytest.fixture(scope="module")
def rollout(env):
    """The reset state and 6 steps of random actions (crossing one episode end)."""
    keys = jax.random.split(jax.random.key(1), 6)
    states = [env.reset(jax.random.key(0))]
    for k in keys:
        a = jax.random.uniform(k, (N_WORLDS, env.action_size), minval=-1, maxval=1)
        states.append(env.step(states[-1], a))
    return [_numpy(s) for s in states]


def _numpy(tree):
    is_key = lambda x: jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)
    return jax.tree.map(lambda x: x if is_key(x) else np.asarray(x), tree)


def _frames(pixels):
    """[..., 84, 84, 9] -> the 3 stacked [..., 84, 84, 3] frames, oldest first."""
    return [pixels[..., 3 * i:3 * i + 3] for i in range(3)]


def test_shapes_and_dtypes(env, rollout):
    s = rollout[0]
    assert s.pixels.shape == (N_WORLDS, 84, 84, 9) and s.pixels.dtype == np.uint8
    assert s.last_frame.shape == (N_WORLDS, 84, 84, 3) and s.last_frame.dtype == np.uint8
    assert s.obs.shape == (N_WORLDS, env.observation_size) and s.obs.dtype == np.float32
    assert env.observation_size == 17 and env.action_size == 6


def test_episode_start_repeats_the_first_frame(rollout):
    oldest, middle, newest = _frames(rollout[0].pixels)
    np.testing.assert_array_equal(oldest, newest)
    np.testing.assert_array_equal(middle, newest)


def test_stack_holds_the_last_three_frames_oldest_first(rollout):
    s1, s2, s3 = rollout[1:4]
    oldest, middle, newest = _frames(s3.pixels)
    np.testing.assert_array_equal(newest, s3.last_frame)
    np.testing.assert_array_equal(middle, s2.last_frame)
    np.testing.assert_array_equal(oldest, s1.last_frame)
    # one step after reset the stack is [first, first, new]
    first = _frames(rollout[0].pixels)[2]
    np.testing.assert_array_equal(_frames(s1.pixels)[0], first)
    np.testing.assert_array_equal(_frames(s1.pixels)[2], s1.last_frame)


def test_auto_reset_at_the_time_limit(rollout):
    steps = [s.step_count for s in rollout]
    assert [int(c[0]) for c in steps] == [0, 1, 2, 3, 0, 1, 2]
    ended = rollout[4]
    assert ended.done.all() and not ended.nan.any()
    assert not any(s.done.any() for s in rollout[1:4] + rollout[5:])
    # after the reset the agent acts on the new episode's first frame, repeated;
    # the frame the episode ended in is kept in last_frame
    oldest, middle, newest = _frames(ended.pixels)
    np.testing.assert_array_equal(oldest, newest)
    np.testing.assert_array_equal(middle, newest)
    assert not np.array_equal(newest, ended.last_frame)
    assert not np.array_equal(ended.obs, ended.last_obs)


def test_frames_depend_only_on_the_state(env):
    qpos = np.zeros((N_WORLDS, env.task.model.nq), np.float32)
    same = env.physics.forward(env.physics.set_state(jnp.asarray(qpos)))
    frames, _ = env.render(same)
    frames = np.asarray(frames)
    np.testing.assert_array_equal(frames[0], frames[1])
    again, _ = env.render(same)
    np.testing.assert_array_equal(np.asarray(again), frames)
    qpos[1, 2] = 0.8  # pitch the second cheetah's torso
    moved, _ = env.render(env.physics.forward(env.physics.set_state(jnp.asarray(qpos))))
    moved = np.asarray(moved)
    np.testing.assert_array_equal(moved[0], frames[0])
    assert np.abs(moved[1].astype(int) - frames[1]).sum(-1).astype(bool).mean() > 0.01


def test_the_agent_is_visible(rollout):
    frame = rollout[0].last_frame[0].astype(int)
    assert frame.std() > 10
    # the cheetah's body is orange (rgb 0.7, 0.5, 0.3) against a blue sky and floor
    orange = (frame[..., 0] > frame[..., 2] + 40).mean()
    assert 0.01 < orange < 0.5


def test_nan_physics_resets_that_world_only(env, rollout):
    s = jax.tree.map(jnp.asarray, rollout[1])
    s = s.replace(data=s.data.replace(qvel=s.data.qvel.at[0, 0].set(jnp.nan)))
    out = _numpy(env.step(s, jnp.zeros((N_WORLDS, env.action_size))))
    assert out.nan.tolist() == [True, False] and out.done.tolist() == [True, False]
    assert out.nan_count.tolist() == [1, 0] and out.step_count.tolist() == [0, 2]
    assert out.reward[0] == 0
    assert np.isfinite(out.obs).all() and np.isfinite(out.last_obs).all()
    assert np.isfinite(out.data.qpos).all() and np.isfinite(out.data.qvel).all()
    oldest, _, newest = _frames(out.pixels)
    np.testing.assert_array_equal(oldest[0], newest[0])
