"""Behaviour cloning from expert (frame stack, action) pairs: the paper's BC baseline.

As the reference's `BcAgent` (agents/bc.py and config_folder/POMDP/config_bc.yaml of its
LAIfO branch, run by train_BC.py): the DrQ-v2 encoder and the actor are trained together by
Adam at `lr` (1e-4), batch `batch_size` (256), for `Config.bc_steps` (1e4) gradient steps, on
the squared error between the expert action and an action drawn from the actor's truncated
normal, N(mu(z), 0.1^2) with its noise clipped at `stddev_clip` (0.3), on expert stacks
randomly shifted as the other algos shift theirs (`augment`, pad `aug_pad`). After each step
a target actor follows the actor by Polyak averaging (`actor_target_tau`, 0.01), and it is the
target actor, on the trained encoder, that acts with its mean: in the evaluations and in the
saved policies. `augment=False`, `actor_target_tau=1.0` and `bc_objective="nll"` (the negative
log-likelihood of the expert action under N(mu(z), 0.1^2)) give the BC of our runs before
2026-12-23, which followed PatchAIL's (sail-sg/PatchAIL, agent/bc.py).
With observation="states" (`train.py --algo bc_states`, an ablation) the same loss clones
from the flat states through the identity encoder: it tells a gap of BC from one of the pixels.

BC reuses the agent's networks, optimiser step and expert buffer; only the loss is its own.
It never touches the env while training, so `train` alternates jitted chunks of gradient
steps with the same evaluation as the other algorithms.
"""

from __future__ import annotations

import time
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from laifo_jax import agent as agent_lib
from laifo_jax import losses
from laifo_jax.agent import AgentState
from laifo_jax.augment import random_shift
from laifo_jax.distributions import normal_log_prob, truncated_normal_sample
from laifo_jax.replay import ExpertBuffer, ExpertTransition, expert_sample

STD = 0.1  # the reference BcAgent's fixed std of the actor's distribution
METRICS = ["bc_loss", "action_mse"]  # what bc_step reports: the loss it descends, and MSE of the mean action


def bc_init_extra(actor_params) -> dict:
    """BC's own state in `AgentState.extra`: the target actor, a copy of the actor at first."""
    return {"actor_target": jax.tree_util.tree_map(jnp.array, actor_params)}


def acting(state: AgentState) -> AgentState:
    """The state that acts for BC: its target actor in the actor's place."""
    return state.replace(actor=state.extra["actor_target"])


def bc_step(state: AgentState, batch: ExpertTransition, key: jax.Array):
    """One Adam step of encoder + actor on the BC loss, then the target actor's Polyak step;
    the rest of the state (from `agent.init`) is left as it is. `key` draws the stacks' random
    shifts (where the state's config has `augment`: up to `aug_pad` pixels) and the actor's
    action noise."""
    cfg, nets = state.config, state.networks
    if batch.action is None:
        raise ValueError("bc_step: behaviour cloning needs expert actions; load expert data with actions.")
    k_shift, k_noise = jax.random.split(key)
    obs = random_shift(k_shift, batch.obs, cfg.aug_pad) if cfg.augment else batch.obs

    def loss_fn(enc_params, actor_params):
        mu = nets.actor.apply(actor_params, nets.encoder.apply(enc_params, obs))
        if cfg.bc_objective == "nll":
            loss = -jnp.mean(jnp.sum(normal_log_prob(batch.action, mu, STD), axis=-1))
        else:
            action = truncated_normal_sample(k_noise, mu, STD, clip=cfg.stddev_clip)
            loss = jnp.mean((action - batch.action) ** 2)
        return loss, jnp.mean((mu - batch.action) ** 2)

    (loss, mse), (g_enc, g_actor) = jax.value_and_grad(loss_fn, argnums=(0, 1), has_aux=True)(
        state.encoder, state.actor)
    lr = state.hparams["lr"]
    encoder, encoder_opt = agent_lib._apply_updates(g_enc, state.encoder_opt, state.encoder, lr)
    actor, actor_opt = agent_lib._apply_updates(g_actor, state.actor_opt, state.actor, lr)
    target = losses.soft_update(state.extra["actor_target"], actor, cfg.actor_target_tau)
    state = state.replace(encoder=encoder, encoder_opt=encoder_opt, actor=actor, actor_opt=actor_opt,
                          extra={**state.extra, "actor_target": target}, step=state.step + 1)
    return state, {"bc_loss": loss, "action_mse": mse}


def train(config, trainer, expert: ExpertBuffer, key: jax.Array, lane_info: list[dict], log=None,
          progress: Optional[Callable[[str], None]] = None, on_eval=None):
    """`config.bc_steps` BC steps per lane (lanes run as `trainer.lane_updates` says), evaluated
    with `trainer.evaluate` at step 0 and 10 times along the way. Rows of `log` count gradient
    steps as frames. Returns (final AgentState, stacked over lanes, whose `acting` is the policy;
    history)."""
    from laifo_jax.loop import lane_keys_and_hparams, over_lanes

    k = len(lane_info)
    keys, hparams = lane_keys_and_hparams(key, lane_info)
    init_lane = jax.jit(lambda kk: agent_lib.init(config, kk, trainer.obs_shape, trainer.action_dim))
    state = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[init_lane(kk) for kk in keys])
    state = state.replace(hparams={**state.hparams, **hparams})

    # The lanes' steps run as the trainer's updates do (`lane_updates`): vmapped conv weights
    # are grouped convolutions, slow on the GPU.
    lanes_step = over_lanes(bc_step, trainer.lane_updates)

    def run_chunk(s, kk, data, n):
        def one(carry, _):
            s, kk = carry
            ks = jax.vmap(lambda x: jax.random.split(x, 3))(kk)
            batch = jax.vmap(expert_sample, (None, 0, None))(data, ks[:, 1], config.batch_size)
            s, metrics = lanes_step(s, batch, ks[:, 2])
            return (s, ks[:, 0]), metrics
        return jax.lax.scan(one, (s, kk), None, length=n)

    # The expert buffer is an argument, not a closure: closed over, XLA would bake its frames
    # (2 GB for 100 episodes) into the compiled chunk as constants.
    chunk = jax.jit(run_chunk, static_argnums=3)
    eval_key = jax.random.fold_in(key, 1 << 30)
    history, steps, start, summary = [], 0, time.perf_counter(), {}
    total = config.bc_steps
    eval_every = max(total // 10, 1)
    while True:
        eval_key, sub = jax.random.split(eval_key)
        policy = acting(state)
        evaluation = trainer.evaluate(policy, sub)
        returns, at_bound = np.asarray(evaluation.returns), np.asarray(evaluation.action_at_bound)
        if log is not None:
            log.write(steps, time.perf_counter() - start, float("nan"), returns, summary, METRICS,
                      action_at_bound=at_bound)
        history.append({"frame": steps, "eval_return": returns.mean(axis=1), "eval_action_at_bound": at_bound,
                        **summary})
        if on_eval is not None:
            on_eval(policy, steps, returns)
        if progress is not None:
            progress(f"BC step {steps:>6,}/{total:,}  eval return per lane: "
                     + " ".join(f"{r:.1f}" for r in returns.mean(axis=1)))
        if steps >= total:
            break
        n = min(eval_every, total - steps)
        (state, keys), metrics = chunk(state, keys, expert, n)
        metrics = {name: np.asarray(metrics[name]) for name in METRICS}  # [n, K] each, on the host once
        loss = metrics["bc_loss"]
        if not np.all(np.isfinite(loss)):
            bad = [i for i in range(k) if not np.all(np.isfinite(loss[:, i]))]
            raise FloatingPointError(f"non-finite BC loss in lane(s) {bad}; lower the learning rate.")
        summary = {name: v.mean(axis=0) for name, v in metrics.items()}
        steps += n
    return state, history

