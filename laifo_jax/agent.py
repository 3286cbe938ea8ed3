"""The LAIfO / LAIL agent: state, acting and one fused, pure update.

Every function is pure, `f(state, batch, key) -> (state, metrics)`, with the `Config`
carried as a static field of `AgentState`, so `jax.jit(update)` and
`jax.vmap(update)` (many seeds at once) work directly.

`update` follows the reference `LailAgent.update` step by step:

 1. augment the four stacks (agent obs / next obs, expert obs / next obs), each with its
    own random shifts, and encode them with the current encoder, no gradient;
 2. discriminator step on D([z, z']) (LAIfO) or D([z, a]) (LAIL): BCE, expert 1 /
    agent 0, + gradient penalty; Adam at `discriminator_lr`;
 3. imitation reward round(sigmoid(D(.))) from the *updated* D on freshly augmented and
    encoded agent stacks (the reference augments again in `compute_reward`), plus the
    n-step task reward when `task_reward` (RL+V-IfO);
 4. critic + encoder step on freshly augmented agent stacks: y = r + gamma^n
    min(Q1', Q2')(z', a'), a' = actor(z') + clipped noise, z' from the current encoder
    without gradient; the encoder gets gradients from this loss only;
 5. actor step on the stop-gradient z of step 4 (pre-update encoder, as the reference's
    `obs.detach()`), against the updated critic: -min(Q1, Q2)(z, actor(z) + clipped noise);
 6. soft target update of the critic (tau).

On states (`Config.observation="states"`) the encoder is the identity and there is no
augmentation: DAC (algo "lail") and DACfO (algo "laifo"). algo "rl" skips steps 1-3 and
learns from the n-step task reward alone (the state-based expert; DrQ-v2 on pixels).
algo "patchail" is the PatchAIL-W baseline (laifo_jax/patchail.py), algo "bc" behaviour
cloning (laifo_jax/bc.py).
Learning rates, the gradient penalty and tau are read from `state.hparams` (arrays), so
vmapped lanes may hold different values of them (a sweep).

The exploration std follows the schedule of the env step: `update(..., step=frames)`;
without `step` it is `seed_frames + state.step * update_every`, the env step of the
state.step-th update in the reference's single-env loop.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Optional

import jax
import jax.numpy as jnp
import optax
from flax import struct

from laifo_jax import losses
from laifo_jax.augment import random_shift
from laifo_jax.config import Config
from laifo_jax.distributions import (normal_entropy, normal_log_prob, stddev,
                                     truncated_normal_sample)
from laifo_jax.networks import Networks
from laifo_jax.replay import ExpertTransition, Transition

Params = Any


@struct.dataclass
class AgentState:
    encoder: Params
    actor: Params
    critic: Params
    critic_target: Params
    discriminator: Params
    encoder_opt: optax.OptState
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    discriminator_opt: optax.OptState
    step: jax.Array  # int32: updates done so far
    extra: dict  # algorithm-specific state (PatchAIL's similarity scale), {} for LAIfO / LAIL
    hparams: dict  # the sweepable values of `SWEEPABLE` as float32 scalars (one per vmap lane)
    config: Config = struct.field(pytree_node=False)
    action_dim: int = struct.field(pytree_node=False)

    @property
    def networks(self) -> Networks:
        return Networks.from_config(self.config, self.action_dim)


# Hyperparameters read from `AgentState.hparams` rather than the static config, so that
# vmapped lanes can hold different values (a sweep in one compiled program).
SWEEPABLE = ("lr", "discriminator_lr", "grad_penalty", "critic_target_tau")

# Adam's moment estimates (torch defaults: betas 0.9/0.999, eps 1e-8); the learning rate
# is applied in `_apply_updates` from `hparams`, which makes it a traced, sweepable value.
_ADAM = optax.scale_by_adam(b1=0.9, b2=0.999, eps=1e-8)


def default_hparams(config: Config) -> dict:
    return {name: jnp.asarray(getattr(config, name), jnp.float32) for name in SWEEPABLE}


def discriminator_input_dim(feature_dim: int, config: Config, action_dim: int) -> int:
    return 2 * feature_dim if config.algo == "laifo" else feature_dim + action_dim


def init(config: Config, key: jax.Array, obs_shape, action_dim: int) -> AgentState:
    """Fresh parameters and optimiser states.

    obs_shape: (H, W, 3*frame_stack) NHWC (None: config.obs_shape), or (S,) with
    observation="states"; action_dim: A. The critic target starts as a copy of the critic.
    With algo="rl" or "bc" the discriminator is a 1-input placeholder that no step touches.
    """
    states = config.observation == "states"
    obs_shape = tuple(config.obs_shape if obs_shape is None and not states else obs_shape)
    if states:
        if len(obs_shape) != 1:
            raise ValueError(f"init: with observation='states' obs_shape must be (state_dim,), got {obs_shape}.")
    elif len(obs_shape) != 3 or obs_shape[-1] != 3 * config.frame_stack:
        raise ValueError(f"init: obs_shape must be (H, W, 3*frame_stack) = (H, W, {3 * config.frame_stack}), "
                         f"got {obs_shape}; pass obs_shape=config.obs_shape or fix Config.frame_stack.")
    if not isinstance(action_dim, int) or action_dim < 1:
        raise ValueError(f"init: action_dim must be an int >= 1, got {action_dim!r}.")
    nets = Networks.from_config(config, action_dim)
    k_enc, k_actor, k_critic, k_disc = jax.random.split(key, 4)
    feature_dim = obs_shape[0] if states else config.feature_dim
    z = jnp.zeros((1, feature_dim), jnp.float32)
    a = jnp.zeros((1, action_dim), jnp.float32)
    if config.algo == "patchail":  # pixel pairs: two stacks along channels
        d_x = jnp.zeros((1, *obs_shape[:-1], 2 * obs_shape[-1]), jnp.float32)
    else:
        d_in = 1 if config.algo in ("rl", "bc") else discriminator_input_dim(feature_dim, config, action_dim)
        d_x = jnp.zeros((1, d_in), jnp.float32)
    params = {
        "encoder": nets.encoder.init(k_enc, jnp.zeros((1, *obs_shape), jnp.float32 if states else jnp.uint8)),
        "actor": nets.actor.init(k_actor, z),
        "critic": nets.critic.init(k_critic, z, a),
        "discriminator": nets.discriminator.init(k_disc, d_x),
    }
    return AgentState(
        **params,
        critic_target=jax.tree_util.tree_map(jnp.array, params["critic"]),
        **{f"{name}_opt": _ADAM.init(p) for name, p in params.items()},
        step=jnp.zeros((), jnp.int32), extra=_init_extra(config, params), hparams=default_hparams(config),
        config=config, action_dim=action_dim)


def _init_extra(config: Config, params: dict) -> dict:
    if config.algo == "patchail":
        from laifo_jax import patchail

        return patchail.init_extra()
    if config.algo == "bc":
        from laifo_jax import bc

        return bc.bc_init_extra(params["actor"])
    return {}


def random_action(key: jax.Array, shape) -> jax.Array:
    """Uniform actions in [-1, 1] (the reference's first `num_expl_steps` steps)."""
    return jax.random.uniform(key, shape, jnp.float32, -1.0, 1.0)


def act(state: AgentState, obs: jax.Array, key: jax.Array, step, eval_mode=False) -> jax.Array:
    """Actions for uint8 obs [B, H, W, 3S] (or one [H, W, 3S]) at env step `step`.

    eval_mode: the tanh mean. Otherwise, as the reference `act`: uniform in [-1, 1] while
    step < num_expl_steps, else mean + N(0, std(step)^2) clamped to (-1, 1) (no clip), or
    the mean itself where `config.explore_noise` is False. `eval_mode` and `step` may be traced.
    """
    cfg, nets = state.config, state.networks
    single = obs.ndim == 3
    obs = obs[None] if single else obs
    mu = nets.actor.apply(state.actor, nets.encoder.apply(state.encoder, obs))
    k_noise, k_uniform = jax.random.split(key)
    policy = truncated_normal_sample(k_noise, mu, stddev(cfg, step), clip=None) if cfg.explore_noise else mu
    explore = jnp.where(jnp.asarray(step) < cfg.num_expl_steps, random_action(k_uniform, mu.shape), policy)
    action = jnp.where(jnp.asarray(eval_mode), mu, explore)
    return action[0] if single else action


# ---------------------------------------------------------------------------------------
# The individual steps (each one network group; import them to test or ablate).


class DiscriminatorBatch(NamedTuple):
    agent: jax.Array  # [B, D_in] discriminator inputs built from stop-gradient features
    expert: jax.Array  # [B, D_in]


class CriticBatch(NamedTuple):
    obs: jax.Array  # [B, H, W, 3S] augmented stacks
    action: jax.Array  # [B, A]
    reward: jax.Array  # [B] reward used by the critic (imitation [+ task])
    discount: jax.Array  # [B] gamma^n
    next_obs: jax.Array  # [B, H, W, 3S] augmented stacks n steps later
    std: jax.Array  # () exploration std for the target-policy noise


class ActorBatch(NamedTuple):
    features: jax.Array  # [B, F] latent z (gradient stopped here)
    std: jax.Array  # ()


def _apply_updates(grads, opt_state, params, lr):
    """One Adam step (== optax.adam(lr)) with a possibly traced learning rate."""
    updates, opt_state = _ADAM.update(grads, opt_state, params)
    return jax.tree_util.tree_map(lambda p, u: p - lr * u, params, updates), opt_state


def discriminator_step(state: AgentState, batch: DiscriminatorBatch, key: jax.Array):
    """One Adam step of D on BCE + gradient penalty; only D and its optimiser change."""
    nets = state.networks
    agent_x = jax.lax.stop_gradient(batch.agent)
    expert_x = jax.lax.stop_gradient(batch.expert)
    if agent_x.shape != expert_x.shape:
        raise ValueError(f"discriminator_step: agent {agent_x.shape} and expert {expert_x.shape} "
                         "inputs must have the same shape (same batch size for both buffers).")
    alpha = jax.random.uniform(key, (agent_x.shape[0],), jnp.float32)

    def loss_fn(params):
        logit_fn = lambda x: nets.discriminator.apply(params, x)
        return losses.discriminator_loss(logit_fn, agent_x, expert_x, alpha,
                                         state.hparams["grad_penalty"])

    grads, metrics = jax.grad(loss_fn, has_aux=True)(state.discriminator)
    params, opt = _apply_updates(grads, state.discriminator_opt, state.discriminator,
                                 state.hparams["discriminator_lr"])
    return state.replace(discriminator=params, discriminator_opt=opt), metrics


def _critic_update(state: AgentState, batch: CriticBatch, key: jax.Array):
    cfg, nets = state.config, state.networks
    next_z = jax.lax.stop_gradient(nets.encoder.apply(state.encoder, batch.next_obs))
    next_mu = nets.actor.apply(state.actor, next_z)
    next_action = truncated_normal_sample(key, next_mu, batch.std, clip=cfg.stddev_clip)
    target_q1, target_q2 = nets.critic.apply(state.critic_target, next_z, next_action)
    target = losses.td_target(batch.reward, batch.discount, target_q1, target_q2)

    def loss_fn(enc_params, critic_params):
        z = nets.encoder.apply(enc_params, batch.obs)
        q1, q2 = nets.critic.apply(critic_params, z, batch.action)
        return losses.critic_loss(q1, q2, target), (z, q1, q2)

    (loss, (z, q1, q2)), (g_enc, g_critic) = jax.value_and_grad(
        loss_fn, argnums=(0, 1), has_aux=True)(state.encoder, state.critic)
    lr = state.hparams["lr"]
    encoder, encoder_opt = _apply_updates(g_enc, state.encoder_opt, state.encoder, lr)
    critic, critic_opt = _apply_updates(g_critic, state.critic_opt, state.critic, lr)
    # the spread of z over the batch: near 0 when the encoder maps every frame to one latent,
    # which leaves the critic and the discriminator nothing to tell states apart by
    metrics = {"critic_loss": loss, "critic_q1": jnp.mean(q1), "critic_q2": jnp.mean(q2),
               "critic_target_q": jnp.mean(target), "encoder_latent_std": jnp.mean(jnp.std(z, axis=0))}
    state = state.replace(encoder=encoder, encoder_opt=encoder_opt, critic=critic, critic_opt=critic_opt)
    return state, metrics, jax.lax.stop_gradient(z)


def critic_step(state: AgentState, batch: CriticBatch, key: jax.Array):
    """One Adam step of critic and encoder on the TD loss; nothing else changes."""
    state, metrics, _ = _critic_update(state, batch, key)
    return state, metrics


def actor_step(state: AgentState, batch: ActorBatch, key: jax.Array):
    """One Adam step of the actor on -min(Q1, Q2); encoder and critic stay fixed."""
    cfg, nets = state.config, state.networks
    z = jax.lax.stop_gradient(batch.features)

    def loss_fn(params):
        mu = nets.actor.apply(params, z)
        action = truncated_normal_sample(key, mu, batch.std, clip=cfg.stddev_clip)
        q1, q2 = nets.critic.apply(state.critic, z, action)
        return losses.actor_loss(q1, q2), (mu, action)

    (loss, (mu, action)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.actor)
    params, opt = _apply_updates(grads, state.actor_opt, state.actor, state.hparams["lr"])
    metrics = {
        "actor_loss": loss,
        "actor_logprob": jnp.mean(jnp.sum(normal_log_prob(action, mu, batch.std), axis=-1)),
        "actor_ent": jnp.mean(jnp.sum(normal_entropy(mu, batch.std), axis=-1)),
    }
    return state.replace(actor=params, actor_opt=opt), metrics


def target_update(state: AgentState) -> AgentState:
    """critic_target <- tau * critic + (1 - tau) * critic_target."""
    return state.replace(critic_target=losses.soft_update(
        state.critic_target, state.critic, state.hparams["critic_target_tau"]))


def imitation_reward(state: AgentState, z: jax.Array, next_z: jax.Array,
                     action: Optional[jax.Array]) -> jax.Array:
    """round(sigmoid(D(.))) in {0, 1} [B] for latent transitions (no gradient)."""
    x = losses.discriminator_input(state.config.algo, z, next_z, action)
    logits = state.networks.discriminator.apply(state.discriminator, x)
    return jax.lax.stop_gradient(losses.imitation_reward(logits))


# ---------------------------------------------------------------------------------------
# The fused update


def update(state: AgentState, agent_batch: Transition, expert_batch: Optional[ExpertTransition],
           key: jax.Array, step=None):
    """One LAIfO/LAIL update (see the module docstring). Returns (state, metrics).

    With algo="rl" there is no discriminator: `expert_batch` may be None and the critic
    learns from the n-step task reward alone.
    """
    cfg, nets = state.config, state.networks
    lail, rl = cfg.algo == "lail", cfg.algo == "rl"
    if cfg.algo == "bc":
        raise ValueError("update: algo='bc' is trained offline by laifo_jax.bc.bc_step, not by update.")
    if cfg.algo == "patchail":
        from laifo_jax import patchail

        return patchail.update(state, agent_batch, expert_batch, key, step)
    if not rl:
        if lail and expert_batch.action is None:
            raise ValueError("update: algo='lail' needs expert actions, but the expert batch has none; "
                             "load expert data with actions or use algo='laifo'.")
        b = agent_batch.obs.shape[0]
        if expert_batch.obs.shape[0] != b:
            raise ValueError(f"update: agent batch {b} and expert batch {expert_batch.obs.shape[0]} "
                             "must have the same size (the gradient penalty pairs them up).")
    if step is None:
        step = cfg.seed_frames + state.step * cfg.update_every
    std = stddev(cfg, step)
    keys = iter(jax.random.split(key, 12))
    if cfg.augment:
        aug = lambda x: random_shift(next(keys), x, cfg.aug_pad)
    else:
        aug = lambda x: x

    def encode(*stacks):
        """Encode several [B, ...] batches in one call, no gradient."""
        z = nets.encoder.apply(state.encoder, jnp.concatenate(stacks, axis=0))
        return jnp.split(jax.lax.stop_gradient(z), len(stacks), axis=0)

    metrics = {}
    if rl:
        reward = agent_batch.reward
    else:
        # 1-2. discriminator
        if lail:
            z_a, z_e = encode(aug(agent_batch.obs), aug(expert_batch.obs))
            zn_a = zn_e = None
        else:
            z_a, zn_a, z_e, zn_e = encode(aug(agent_batch.obs), aug(agent_batch.next_obs),
                                          aug(expert_batch.obs), aug(expert_batch.next_obs))
        d_batch = DiscriminatorBatch(
            agent=losses.discriminator_input(cfg.algo, z_a, zn_a, agent_batch.action),
            expert=losses.discriminator_input(cfg.algo, z_e, zn_e, expert_batch.action))
        state, metrics = discriminator_step(state, d_batch, next(keys))

        # 3. reward from the updated discriminator on freshly augmented agent stacks
        if lail:
            (r_z,) = encode(aug(agent_batch.obs))
            r_zn = None
        else:
            r_z, r_zn = encode(aug(agent_batch.obs), aug(agent_batch.next_obs))
        reward_d = imitation_reward(state, r_z, r_zn, agent_batch.action)
        reward = reward_d + agent_batch.reward if cfg.task_reward else reward_d
        metrics["imitation_reward"] = jnp.mean(reward_d)

    return rl_steps(state, agent_batch, reward, std, aug, keys, metrics)


def rl_steps(state: AgentState, agent_batch: Transition, reward: jax.Array, std: jax.Array, aug, keys,
             metrics: dict):
    """Steps 4-6 from the critic's `reward` [B]: critic + encoder on fresh shifts (`aug`),
    actor, target; then the step counter. Shared by every algorithm that learns a critic
    (PatchAIL too). `keys` is an iterator of keys. Returns (state, metrics)."""
    # 4. critic + encoder
    c_batch = CriticBatch(obs=aug(agent_batch.obs), action=agent_batch.action, reward=reward,
                          discount=agent_batch.discount, next_obs=aug(agent_batch.next_obs), std=std)
    state, m_critic, z = _critic_update(state, c_batch, next(keys))

    # 5. actor, 6. target
    state, m_actor = actor_step(state, ActorBatch(features=z, std=std), next(keys))
    state = target_update(state)

    metrics.update(m_critic)
    metrics.update(m_actor)
    metrics.update({"batch_reward": jnp.mean(agent_batch.reward), "stddev": std})
    return state.replace(step=state.step + 1), metrics
