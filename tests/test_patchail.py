"""PatchAIL-W: the patch discriminator, its loss and gradient penalty as the reference
computes them, the patch-averaged AIRL reward, the similarity weight and one update."""

import jax
import jax.numpy as jnp
import numpy as np

from laifo_jax import agent, patchail
from laifo_jax.config import Config
from laifo_jax.networks import PatchDiscriminator
from laifo_jax.replay import ExpertTransition, Transition

B, S, A = 4, 32, 2


def test_patch_discriminator_gives_one_logit_per_patch():
    d = PatchDiscriminator()
    x = jnp.zeros((2, 84, 84, 18))
    logits = d.apply(d.init(jax.random.key(0), x), x)
    assert logits.shape == (2, 39, 39)  # 84 -> 42 -> 41 -> 40 -> 39


def test_reward_is_the_patch_mean_logit_with_its_sign():
    logits = jnp.stack([jnp.full((5, 5), 2.0), jnp.full((5, 5), -3.0), jnp.arange(25.0).reshape(5, 5)])
    np.testing.assert_allclose(patchail.airl_reward(logits), [2.0, -3.0, 12.0])


def test_gradient_penalty_reshapes_the_nchw_gradient_to_channel_rows_as_the_reference():
    rng = np.random.default_rng(0)
    w = rng.normal(size=(3, 3, 2)).astype(np.float32)  # a linear D: grad is w for every sample
    logit_fn = lambda x: jnp.sum(x * w, axis=(1, 2, 3))[:, None, None]
    agent_x = jnp.asarray(rng.normal(size=(B, 3, 3, 2)), jnp.float32)
    expert_x = jnp.asarray(rng.normal(size=(B, 3, 3, 2)), jnp.float32)
    got = patchail.reference_gradient_penalty(logit_fn, agent_x, expert_x, jnp.full((B,), 0.3), 10.0)
    nchw = np.broadcast_to(np.transpose(w, (2, 0, 1)), (B, 2, 3, 3))  # torch layout of the gradient
    rows = nchw.reshape(2, -1)  # grads.view(len(grads[0]), -1): len(grads[0]) == channels
    want = 10.0 * np.sum((np.linalg.norm(rows, axis=1) - 1.0) ** 2)
    np.testing.assert_allclose(got, want, rtol=1e-5)


def test_similarity_is_one_for_the_expert_distribution_and_less_otherwise():
    # an expert batch whose rows agree: the agent with the same patch logits has KL 0
    expert = jnp.broadcast_to(jnp.asarray(np.random.default_rng(1).normal(size=(1, 4, 4)), jnp.float32), (3, 4, 4))
    np.testing.assert_allclose(patchail.similarity(expert[:2], expert), 1.0, rtol=1e-6)
    other = patchail.similarity(jnp.broadcast_to(jnp.linspace(-5, 5, 16).reshape(4, 4), (2, 4, 4)), expert)
    assert np.all(np.asarray(other) < 1.0) and np.all(np.asarray(other) > 0.0)


def batches(key):
    ks = jax.random.split(key, 5)
    frames = lambda k: jax.random.randint(k, (B, S, S, 9), 0, 256).astype(jnp.uint8)
    agent_batch = Transition(obs=frames(ks[0]), action=jax.random.uniform(ks[1], (B, A), minval=-1, maxval=1),
                             reward=jnp.ones(B), discount=jnp.full(B, 0.99 ** 3), next_obs=frames(ks[2]))
    return agent_batch, ExpertTransition(obs=frames(ks[3]), next_obs=frames(ks[4]), action=None)


def test_update_sets_the_similarity_scale_once_and_trains():
    cfg = Config(algo="patchail", frame_size=S, feature_dim=8, hidden_dim=32, batch_size=B)
    state = agent.init(cfg, jax.random.key(0), cfg.obs_shape, A)
    assert np.isnan(float(state.extra["sim_rate"]))
    update = jax.jit(agent.update)
    s1, m1 = update(state, *batches(jax.random.key(1)), jax.random.key(2))
    rate = float(s1.extra["sim_rate"])
    assert np.isfinite(rate) and rate > 0
    np.testing.assert_allclose(float(m1["similarity"]), patchail.SIM_RATE_AUTO, rtol=1e-5)  # 1.3 on batch 1
    s2, m2 = update(s1, *batches(jax.random.key(3)), jax.random.key(4))
    assert float(s2.extra["sim_rate"]) == rate  # kept, as the reference's 'auto' rate
    assert all(np.isfinite(float(v)) for v in m2.values())
    moved = lambda a, b: any(bool(jnp.any(x != y)) for x, y in zip(jax.tree_util.tree_leaves(a),
                                                                    jax.tree_util.tree_leaves(b)))
    for name in ("discriminator", "encoder", "critic", "actor"):
        assert moved(getattr(state, name), getattr(s2, name)), name
