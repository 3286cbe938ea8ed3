"""Behaviour cloning from expert (frame stack, action) pairs: the paper's BC baseline.

The reference repository has no BC agent, and the paper says only that BC trains offline on
expert (frame, action) pairs for 1e4 gradient steps. We follow PatchAIL's `BCAgent`
(sail-sg/PatchAIL, agent/bc.py with cfgs/agent/bc.yaml), the published pixel BC of the
baseline the paper runs beside LAIfO: the DrQ-v2 encoder and the actor are trained together
by Adam at `lr` (1e-4) on the negative log-likelihood of the expert action under
N(mu(z), 0.1^2), for `Config.bc_steps` (1e4) gradient steps at batch `batch_size` (256), and
the trained actor acts with its mean. The stacks are not augmented: PatchAIL's BC replaces its
random shift by the identity (`Config.augment` does not apply to BC). `Config.bc_augment`
shifts them as the other algos do (pad `aug_pad`), an ablation: the paper does not say.
With observation="states" (`train.py --algo bc_states`, another ablation) the same loss clones
from the flat states through the identity encoder: it tells a gap of BC from one of the pixels.

BC reuses the agent's networks, optimiser step and expert buffer; only the loss is its own.
It never touches the env while training, so `train` alternates jitted chunks of gradient
steps with the same evaluation as the other algorithms.
"""

from __future__ import annotations

import functools
import time
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from laifo_jax import agent as agent_lib
from laifo_jax.agent import AgentState
from laifo_jax.augment import random_shift
from laifo_jax.distributions import normal_log_prob
from laifo_jax.replay import ExpertBuffer, ExpertTransition, expert_sample

STD = 0.1  # PatchAIL's BC stddev_schedule: the fixed std of the cloned Gaussian
METRICS = ["bc_loss", "action_mse"]  # what bc_step reports: the NLL it descends, and MSE of the mean action


def bc_step(state: AgentState, batch: ExpertTransition, key: jax.Array, shift_pad: int = 0):
    """One Adam step of encoder + actor on the BC loss; the rest of the state (from
    `agent.init`) is left as it is. `key` draws the stacks' random shifts of up to `shift_pad`
    pixels; with 0 (PatchAIL's BC) there are none and the key is unused (the loss has no noise)."""
    nets = state.networks
    if batch.action is None:
        raise ValueError("bc_step: behaviour cloning needs expert actions; load expert data with actions.")
    obs = random_shift(key, batch.obs, shift_pad) if shift_pad else batch.obs

    def loss_fn(enc_params, actor_params):
        mu = nets.actor.apply(actor_params, nets.encoder.apply(enc_params, obs))
        nll = -jnp.mean(jnp.sum(normal_log_prob(batch.action, mu, STD), axis=-1))
        return nll, jnp.mean((mu - batch.action) ** 2)

    (nll, mse), (g_enc, g_actor) = jax.value_and_grad(loss_fn, argnums=(0, 1), has_aux=True)(
        state.encoder, state.actor)
    lr = state.hparams["lr"]
    encoder, encoder_opt = agent_lib._apply_updates(g_enc, state.encoder_opt, state.encoder, lr)
    actor, actor_opt = agent_lib._apply_updates(g_actor, state.actor_opt, state.actor, lr)
    state = state.replace(encoder=encoder, encoder_opt=encoder_opt, actor=actor, actor_opt=actor_opt,
                          step=state.step + 1)
    return state, {"bc_loss": nll, "action_mse": mse}


def train(config, trainer, expert: ExpertBuffer, key: jax.Array, lane_info: list[dict], log=None,
          progress: Optional[Callable[[str], None]] = None, on_eval=None):
    """`config.bc_steps` BC steps per lane (lanes run as `trainer.lane_updates` says), evaluated
    with `trainer.evaluate` at step 0 and 10 times along the way. Rows of `log` count gradient
    steps as frames. Returns (final AgentState, stacked over lanes; history)."""
    from laifo_jax.loop import lane_keys_and_hparams, over_lanes

    k = len(lane_info)
    keys, hparams = lane_keys_and_hparams(key, lane_info)
    init_lane = jax.jit(lambda kk: agent_lib.init(config, kk, trainer.obs_shape, trainer.action_dim))
    state = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[init_lane(kk) for kk in keys])
    state = state.replace(hparams={**state.hparams, **hparams})

    # The lanes' steps run as the trainer's updates do (`lane_updates`): vmapped conv weights
    # are grouped convolutions, slow on the GPU.
    shift_pad = config.aug_pad if config.bc_augment else 0
    lanes_step = over_lanes(functools.partial(bc_step, shift_pad=shift_pad), trainer.lane_updates)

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
        returns = np.asarray(trainer.evaluate(state, sub))
        if log is not None:
            log.write(steps, time.perf_counter() - start, float("nan"), returns, summary, METRICS)
        history.append({"frame": steps, "eval_return": returns.mean(axis=1), **summary})
        if on_eval is not None:
            on_eval(state, steps, returns)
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

