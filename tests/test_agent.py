"""Agent steps, losses and the fused update on real 84x84x9 inputs, batch 4 (CPU).

hidden_dim is shrunk to 32 to keep compile times low; shapes elsewhere are the real ones.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import laifo_jax as lj
from laifo_jax import losses
from laifo_jax.distributions import linear_schedule, truncated_normal_sample

B, A = 4, 2
CFG = lj.Config(hidden_dim=32, batch_size=B)


def tree_equal(a, b):
    return all(jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda x, y: bool(jnp.array_equal(x, y)), a, b)))


def tree_allclose(a, b, rtol=1e-4, atol=1e-5):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


def make_batches(key, with_actions=True):
    k = jax.random.split(key, 6)
    img = lambda kk: jax.random.randint(kk, (B, 84, 84, 9), 0, 256).astype(jnp.uint8)
    agent = lj.Transition(obs=img(k[0]), action=jax.random.uniform(k[1], (B, A), minval=-1, maxval=1),
                          reward=jax.random.uniform(k[2], (B,)), discount=jnp.full((B,), 0.99 ** 3),
                          next_obs=img(k[3]))
    expert = lj.ExpertTransition(obs=img(k[4]), next_obs=img(k[5]),
                                 action=jnp.zeros((B, A)) + 0.5 if with_actions else None)
    return agent, expert


@pytest.fixture(scope="module")
def state():
    return lj.init(CFG, jax.random.key(0), CFG.obs_shape, A)


@pytest.fixture(scope="module")
def batches():
    return make_batches(jax.random.key(1))


@pytest.fixture(scope="module")
def jit_update():
    return jax.jit(lj.update)


@pytest.fixture(scope="module")
def features():
    k1, k2 = jax.random.split(jax.random.key(5))
    return jnp.tanh(jax.random.normal(k1, (B, 50))), jnp.tanh(jax.random.normal(k2, (B, 50)))


# ---------------------------------------------------------------------------------------
# which step changes what


def test_discriminator_step_changes_only_the_discriminator(state, features):
    za, ze = features
    batch = lj.DiscriminatorBatch(agent=jnp.concatenate([za, ze], -1), expert=jnp.concatenate([ze, za], -1))
    new, metrics = jax.jit(lj.discriminator_step)(state, batch, jax.random.key(2))
    for name in ("encoder", "actor", "critic", "critic_target", "encoder_opt", "actor_opt", "critic_opt"):
        assert tree_equal(getattr(new, name), getattr(state, name)), name
    assert not tree_equal(new.discriminator, state.discriminator)
    for key in ("discriminator_loss", "discriminator_grad_penalty", "discriminator_expert_accuracy",
                "discriminator_agent_accuracy"):
        assert np.isfinite(float(metrics[key]))


def test_actor_step_changes_only_the_actor(state, features):
    batch = lj.ActorBatch(features=features[0], std=jnp.float32(0.5))
    new, metrics = jax.jit(lj.actor_step)(state, batch, jax.random.key(3))
    for name in ("encoder", "critic", "critic_target", "discriminator", "encoder_opt", "critic_opt"):
        assert tree_equal(getattr(new, name), getattr(state, name)), name
    assert not tree_equal(new.actor, state.actor)
    assert np.isfinite(float(metrics["actor_loss"]))


@pytest.fixture(scope="module")
def critic_batch(batches):
    agent, _ = batches
    return lj.CriticBatch(obs=agent.obs, action=agent.action, reward=agent.reward,
                          discount=agent.discount, next_obs=agent.next_obs, std=jnp.float32(0.5))


def test_critic_step_changes_only_critic_and_encoder(state, critic_batch):
    new, metrics = jax.jit(lj.critic_step)(state, critic_batch, jax.random.key(4))
    for name in ("actor", "critic_target", "discriminator", "actor_opt", "discriminator_opt"):
        assert tree_equal(getattr(new, name), getattr(state, name)), name
    assert not tree_equal(new.critic, state.critic)
    assert not tree_equal(new.encoder, state.encoder)  # the critic loss trains the encoder
    assert np.isfinite(float(metrics["critic_loss"]))
    assert float(metrics["encoder_latent_std"]) > 0.01


def test_encoder_latent_std_is_zero_when_every_frame_is_the_same(state, critic_batch):
    same = jnp.broadcast_to(critic_batch.obs[:1], critic_batch.obs.shape)
    batch = critic_batch._replace(obs=same, next_obs=same)
    _, metrics = jax.jit(lj.critic_step)(state, batch, jax.random.key(4))
    assert float(metrics["encoder_latent_std"]) < 1e-5


def test_target_update_obeys_tau(state):
    target = jax.tree_util.tree_map(lambda x: x + 1.0, state.critic)
    s = state.replace(critic_target=target)
    new = lj.target_update(s)
    tau = CFG.critic_target_tau
    tree_allclose(new.critic_target, jax.tree_util.tree_map(lambda c, t: tau * c + (1 - tau) * t, s.critic, target),
                  rtol=1e-6, atol=1e-7)
    assert tree_equal(new.critic, s.critic)


# ---------------------------------------------------------------------------------------
# losses


def test_imitation_reward_is_binary(state, features):
    logits = jnp.array([-50.0, -1.0, -1e-9, 0.0, 1e-9, 1e-3, 2.0, 50.0])
    r = np.asarray(losses.imitation_reward(logits))
    np.testing.assert_array_equal(r, [0, 0, 0, 0, 0, 1, 1, 1])  # sigmoid(0)=0.5 rounds to 0, as torch
    r = np.asarray(lj.imitation_reward(state, features[0], features[1], None))
    assert r.shape == (B,) and set(np.unique(r)) <= {0.0, 1.0}


def test_gradient_penalty_matches_closed_form_for_linear_discriminator():
    rng = np.random.default_rng(0)
    d = 7
    w = jnp.asarray(rng.normal(size=d), jnp.float32)
    bias = jnp.float32(0.3)
    agent_x = jnp.asarray(rng.normal(size=(B, d)), jnp.float32)
    expert_x = jnp.asarray(rng.normal(size=(B, d)), jnp.float32)
    alpha = jnp.asarray(rng.uniform(size=B), jnp.float32)
    lam = 10.0

    def ours(w):
        return losses.gradient_penalty(lambda x: x @ w + bias, agent_x, expert_x, alpha, lam)

    def closed(w):
        x = alpha[:, None] * agent_x + (1 - alpha[:, None]) * expert_x
        s = jax.nn.sigmoid(x @ w + bias)
        return lam * jnp.mean((s * (1 - s) * jnp.linalg.norm(w) - 1) ** 2)

    np.testing.assert_allclose(float(ours(w)), float(closed(w)), rtol=1e-5)
    # its gradient w.r.t. the discriminator's weights (double backprop) too
    np.testing.assert_allclose(np.asarray(jax.grad(ours)(w)), np.asarray(jax.grad(closed)(w)), rtol=1e-4, atol=1e-6)
    # a discriminator with zero input gradient: penalty lam * 1, finite gradient (no NaN)
    flat = lambda p: losses.gradient_penalty(lambda x: 0.0 * x @ p + 1.0, agent_x, expert_x, alpha, lam)
    np.testing.assert_allclose(float(flat(w)), lam, rtol=1e-6)
    assert np.all(np.isfinite(np.asarray(jax.grad(flat)(w))))


def test_discriminator_loss_is_bce_plus_penalty():
    rng = np.random.default_rng(1)
    d = 5
    w = jnp.asarray(rng.normal(size=d), jnp.float32)
    ax, ex = (jnp.asarray(rng.normal(size=(B, d)), jnp.float32) for _ in range(2))
    alpha = jnp.full((B,), 0.5)
    fn = lambda x: x @ w
    loss, m = losses.discriminator_loss(fn, ax, ex, alpha, 10.0)
    pe = 1 / (1 + np.exp(-np.asarray(ex @ w)))
    pa = 1 / (1 + np.exp(-np.asarray(ax @ w)))
    bce = -np.mean(np.log(pe)) - np.mean(np.log(1 - pa))
    gp = float(losses.gradient_penalty(fn, ax, ex, alpha, 10.0))
    np.testing.assert_allclose(float(loss), bce + gp, rtol=1e-5)
    np.testing.assert_allclose(float(m["discriminator_expert_accuracy"]), np.mean(pe > 0.5))
    np.testing.assert_allclose(float(m["discriminator_agent_accuracy"]), np.mean(pa < 0.5))


def test_discriminator_input():
    z, zn, a = jnp.ones((B, 3)), jnp.zeros((B, 3)), jnp.full((B, 2), 2.0)
    assert losses.discriminator_input("laifo", z, zn, a).shape == (B, 6)
    np.testing.assert_array_equal(np.asarray(losses.discriminator_input("lail", z, zn, a))[:, 3:], 2.0)
    with pytest.raises(ValueError, match="lail"):
        losses.discriminator_input("lail", z, zn, None)


def test_critic_and_actor_losses():
    q1, q2 = jnp.array([1.0, 4.0]), jnp.array([2.0, 3.0])
    y = losses.td_target(jnp.array([1.0, 0.0]), jnp.array([0.5, 0.5]), q1, q2)
    np.testing.assert_allclose(np.asarray(y), [1.5, 1.5])
    np.testing.assert_allclose(float(losses.critic_loss(q1, q2, y)), (0.25 + 6.25) / 2 + (0.25 + 2.25) / 2)
    np.testing.assert_allclose(float(losses.actor_loss(q1, q2)), -2.0)


def test_truncated_normal_and_schedule():
    mean = jnp.zeros(10000)
    x = truncated_normal_sample(jax.random.key(0), mean, 10.0, clip=None)
    assert float(jnp.max(jnp.abs(x))) <= 1 - 1e-6 + 1e-7
    x = truncated_normal_sample(jax.random.key(0), mean, 10.0, clip=0.3)
    assert float(jnp.max(jnp.abs(x))) <= 0.3 + 1e-6
    g = jax.grad(lambda m: jnp.sum(truncated_normal_sample(jax.random.key(0), m, 10.0)))(mean)
    np.testing.assert_array_equal(np.asarray(g), 1.0)  # straight-through clamp
    vals = [float(linear_schedule(1.0, 0.1, 100, s)) for s in (0, 50, 100, 500)]
    np.testing.assert_allclose(vals, [1.0, 0.55, 0.1, 0.1], rtol=1e-6)


# ---------------------------------------------------------------------------------------
# acting


def test_act(state, batches):
    obs = batches[0].obs
    act = jax.jit(lj.act)
    key = jax.random.key(9)
    mean = act(state, obs, key, 10**6, True)
    want = state.networks.actor.apply(state.actor, state.networks.encoder.apply(state.encoder, obs))
    np.testing.assert_allclose(np.asarray(mean), np.asarray(want), rtol=1e-5, atol=1e-6)
    early = act(state, obs, key, 0, False)  # uniform exploration
    late = act(state, obs, key, 10**6, False)  # mean + N(0, 0.1^2)
    for a in (early, late):
        assert a.shape == (B, A) and float(jnp.max(jnp.abs(a))) < 1
    assert not np.allclose(np.asarray(early), np.asarray(late))
    assert float(jnp.max(jnp.abs(late - mean))) < 1.0
    assert lj.act(state, obs[0], key, 10**6, True).shape == (A,)


def test_act_without_explore_noise_collects_with_the_mean_after_the_uniform_steps(state, batches):
    obs, key = batches[0].obs, jax.random.key(9)
    quiet = state.replace(config=dataclasses.replace(CFG, explore_noise=False))
    mean = lj.act(state, obs, key, 10**6, True)
    np.testing.assert_array_equal(np.asarray(lj.act(quiet, obs, key, 10**6, False)), np.asarray(mean))
    early = lj.act(quiet, obs, key, 0, False)
    np.testing.assert_array_equal(np.asarray(early), np.asarray(lj.act(state, obs, key, 0, False)))
    assert not np.allclose(np.asarray(early), np.asarray(mean))


# ---------------------------------------------------------------------------------------
# the fused update


def test_update_end_to_end(state, batches, jit_update):
    agent, expert = batches
    new, m = jit_update(state, agent, expert, jax.random.key(10))
    assert int(new.step) == 1
    for k, v in m.items():
        assert np.isfinite(float(v)), k
    assert 0.0 <= float(m["imitation_reward"]) <= 1.0
    assert 0.0 <= float(m["discriminator_expert_accuracy"]) <= 1.0
    np.testing.assert_allclose(float(m["stddev"]), float(linear_schedule(1.0, 0.1, 100_000, 4000)), rtol=1e-6)
    tau = CFG.critic_target_tau
    tree_allclose(new.critic_target,
                  jax.tree_util.tree_map(lambda c, t: tau * c + (1 - tau) * t, new.critic, state.critic_target),
                  rtol=1e-6, atol=1e-7)
    for name in ("encoder", "actor", "critic", "discriminator"):
        assert not tree_equal(getattr(new, name), getattr(state, name)), name
    # a second update from the new state also works (and uses the next schedule step)
    newer, m2 = jit_update(new, agent, expert, jax.random.key(11))
    assert int(newer.step) == 2 and np.isfinite(float(m2["critic_loss"]))


def test_vmap_over_seeds_equals_separate_runs(jit_update):
    keys = jax.random.split(jax.random.key(20), 2)
    init = lambda k: lj.init(CFG, k, CFG.obs_shape, A)
    states_v = jax.vmap(init)(keys)
    singles = [init(k) for k in keys]
    for i in range(2):
        tree_allclose(jax.tree_util.tree_map(lambda x: x[i], states_v), singles[i], rtol=1e-6, atol=1e-7)
    data = [make_batches(jax.random.key(30 + i)) for i in range(2)]
    stack = lambda *xs: jnp.stack(xs)
    agent_v = jax.tree_util.tree_map(stack, data[0][0], data[1][0])
    expert_v = jax.tree_util.tree_map(stack, data[0][1], data[1][1])
    ukeys = jax.random.split(jax.random.key(40), 2)
    new_v, m_v = jax.jit(jax.vmap(lj.update))(states_v, agent_v, expert_v, ukeys)
    for i in range(2):
        new_i, m_i = jit_update(singles[i], data[i][0], data[i][1], ukeys[i])
        tree_allclose(jax.tree_util.tree_map(lambda x: x[i], new_v), new_i)
        for k in m_i:
            np.testing.assert_allclose(float(m_v[k][i]), float(m_i[k]), rtol=1e-4, atol=1e-5, err_msg=k)
    assert not tree_equal(jax.tree_util.tree_map(lambda x: x[0], new_v.actor),
                          jax.tree_util.tree_map(lambda x: x[1], new_v.actor))


def test_task_reward_adds_the_n_step_reward(state, batches, jit_update):
    agent, expert = batches
    key = jax.random.key(12)
    _, m0 = jit_update(state, agent, expert, key)
    s1 = lj.init(CFG.replace(task_reward=True), jax.random.key(0), CFG.obs_shape, A)
    _, m1 = jax.jit(lj.update)(s1, agent, expert, key)
    np.testing.assert_allclose(float(m1["critic_target_q"]) - float(m0["critic_target_q"]),
                               float(jnp.mean(agent.reward)), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(float(m1["imitation_reward"]), float(m0["imitation_reward"]))


def test_lail_update_shapes_and_errors():
    cfg = CFG.replace(algo="lail")
    s = lj.init(cfg, jax.random.key(0), cfg.obs_shape, A)
    assert s.discriminator["params"]["net"]["fc0"]["kernel"].shape == (50 + A, 32)
    agent, expert = make_batches(jax.random.key(1))
    new, m = jax.eval_shape(lj.update, s, agent, expert, jax.random.key(2))
    assert m["discriminator_loss"].shape == () and new.discriminator["params"]["net"]["fc0"]["kernel"].shape == (52, 32)
    _, no_actions = make_batches(jax.random.key(1), with_actions=False)
    with pytest.raises(ValueError, match="expert actions"):
        jax.eval_shape(lj.update, s, agent, no_actions, jax.random.key(2))
    small = jax.tree_util.tree_map(lambda x: x[:2], expert)
    with pytest.raises(ValueError, match="same size"):
        jax.eval_shape(lj.update, s, agent, small, jax.random.key(2))
    with pytest.raises(ValueError, match="obs_shape"):
        lj.init(cfg, jax.random.key(0), (84, 84, 3), A)


def test_swept_hparams_in_lanes_equal_configs_with_those_values(batches):
    """A lane whose `hparams` hold other values trains as a Config with those values."""
    agent, expert = batches
    values = {"lr": 3e-4, "discriminator_lr": 1e-3, "grad_penalty": 2.0, "critic_target_tau": 0.05}
    key, ukey = jax.random.key(50), jax.random.key(51)
    lanes = jax.vmap(lambda k: lj.init(CFG, k, CFG.obs_shape, A))(jnp.stack([key, key]))
    lanes = lanes.replace(hparams={n: jnp.asarray([getattr(CFG, n), v], jnp.float32)
                                   for n, v in values.items()})
    stack = lambda x: jnp.stack([x, x])
    new_v, _ = jax.jit(jax.vmap(lj.update))(lanes, jax.tree_util.tree_map(stack, agent),
                                           jax.tree_util.tree_map(stack, expert), jnp.stack([ukey, ukey]))
    for i, cfg in enumerate([CFG, CFG.replace(**values)]):
        single, _ = jax.jit(lj.update)(lj.init(cfg, key, cfg.obs_shape, A), agent, expert, ukey)
        tree_allclose(jax.tree_util.tree_map(lambda x: x[i], new_v), single)
    lane = lambda tree, i: jax.tree_util.tree_map(lambda x: x[i], tree)
    assert not tree_equal(lane(new_v.discriminator, 0), lane(new_v.discriminator, 1))
