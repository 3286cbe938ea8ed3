"""Our LAIfO / LAIL update against the reference's, on the same weights, batches and noise.

    python benchmarks/reference_parity.py --reference-dir PATH/TO/AIL_from_visual_obs

PATH is a checkout of the reference's `LAIfO` branch (REFERENCE.md; `agents/lail.py`,
`LailAgent`; outside this repository, nothing of it copied here). Its agent is built with
the paper's settings (BCE loss, gradient penalty 10, tau 0.01, the std schedule of an easy
task) at small sizes (`--batch`, `--hidden`), on the CPU. Ours gets its initial weights
(converted from NCHW/(C, H, W) layouts to NHWC/(H, W, C)), and the reference gets our noise:
the gradient penalty's interpolation weights and the two clipped actor samples are drawn
from the keys `laifo_jax.update` splits, then handed to the reference through its
`torch.rand` and `_standard_normal` calls. Random shifts are off on both sides (the shift
itself is checked against a NumPy re-statement of the reference's grid_sample shift in
tests/test_networks.py), so what is
compared is the rest of the update: the order of its steps, the reward from the updated
discriminator, the losses, their gradients and the Adam steps.

Each `--updates` (default 2) runs on fresh random batches, in two settings:
- `adam`: the optimisers as both sides build them (torch's Adam defaults);
- `grads`: Adam's epsilon set to 1 on both sides, which makes each step nearly
  lr * gradient, so the parameters' moves compare the gradients' sizes too, not mostly their
  signs (the first Adam steps are about lr * sign(gradient)).
Printed per network: the largest difference between the two sides' parameters after the
updates, over the largest move the updates made (0 would be equal; float32 rounding through
convolutions computed in another order gives about 1e-5 to 1e-3), and the metrics both log.
Exits non-zero if a metric differs by more than `--metric-tolerance` (relative to the reference's
value, or absolute where that is below 1), or a network's
relative parameter difference in the `grads` setting passes `--tolerance`. Not judged, only
printed: the `adam` setting's parameters, where a gradient near Adam's epsilon turns a rounding
difference into a sign and so into a whole step; and the critic target's, whose moves (tau, 0.01,
of the critic's) come near the float32 spacing of its weights. The target is judged through the
second update's critic_target_q, which it computes.
"""

from __future__ import annotations

import argparse
import contextlib
import sys

import common  # noqa: F401  (first: puts the repository root on sys.path)
import jax
import jax.numpy as jnp
import numpy as np
import optax

import laifo_jax as lj
from laifo_jax import agent as agent_lib

A = 6  # action size
# metric of ours -> the reference's name for it (its use_tb metrics)
METRICS = {"critic_loss": "critic_loss", "critic_q1": "critic_q1", "critic_q2": "critic_q2",
           "critic_target_q": "critic_target_q", "actor_loss": "actor_loss", "actor_logprob": "actor_logprob",
           "discriminator_loss": "discriminator_loss", "discriminator_grad_penalty": "discriminator_grad_pen",
           "imitation_reward": "reward_d"}


def _reference_module(reference_dir: str):
    import reference  # benchmarks/reference.py: stand-ins for the reference's training-script imports

    reference._stand_ins()
    sys.path.insert(0, reference_dir)
    try:
        from agents import lail
        from utils_folder import utils
    except ImportError as e:
        raise SystemExit(f"reference_parity: cannot import agents/lail.py from {reference_dir!r} ({e}); "
                         "pass a checkout of the reference's LAIfO branch as --reference-dir.")
    return lail, utils


def _config(algo: str, hidden: int, batch: int) -> lj.Config:
    return lj.Config.for_task("cup_catch", algo=algo, hidden_dim=hidden, batch_size=batch, augment=False)


def _reference_agent(lail, cfg: lj.Config):
    return lail.LailAgent(
        obs_shape=(3 * cfg.frame_stack, cfg.frame_size, cfg.frame_size), action_shape=(A,), device="cpu",
        lr=cfg.lr, feature_dim=cfg.feature_dim, hidden_dim=cfg.hidden_dim, critic_target_tau=cfg.critic_target_tau,
        num_expl_steps=cfg.num_expl_steps, update_every_steps=cfg.update_every,
        stddev_schedule=f"linear({cfg.stddev_init},{cfg.stddev_final},{cfg.stddev_duration})",
        stddev_clip=cfg.stddev_clip, use_tb=True, reward_d_coef=2.0, discriminator_lr=cfg.discriminator_lr,
        spectral_norm_bool=False, pretrained_encoder_path=None, encoder_lr_scale=1.0, GAN_loss="bce",
        from_dem=cfg.algo == "lail", add_aug=False)


def _linear(sd, prefix):
    return {"kernel": sd[f"{prefix}.weight"].T, "bias": sd[f"{prefix}.bias"]}


def _mlp(sd, prefix):
    return {name: _linear(sd, f"{prefix}.{i}") for name, i in (("fc0", 0), ("fc1", 2), ("out", 4))}


def ours_from_reference(net, kind: str) -> dict:
    """A reference module's weights as our parameter tree of that network."""
    sd = {k: v.detach().cpu().numpy().copy() for k, v in net.state_dict().items()}  # not views of the weights
    if kind == "encoder":
        trunk = sd["trunk.0.weight"]  # [F, C*H*W], inputs in (C, H, W) order; ours flatten (H, W, C)
        c = sd["convnet.6.weight"].shape[0]
        side = int(round((trunk.shape[1] // c) ** 0.5))
        trunk = trunk.reshape(-1, c, side, side).transpose(2, 3, 1, 0).reshape(-1, trunk.shape[0])
        return {"params": {
            "convnet": {f"conv{i}": {"kernel": sd[f"convnet.{2 * i}.weight"].transpose(2, 3, 1, 0),
                                     "bias": sd[f"convnet.{2 * i}.bias"]} for i in range(4)},
            "trunk": {"linear": {"kernel": trunk, "bias": sd["trunk.0.bias"]},
                      "norm": {"scale": sd["trunk.1.weight"], "bias": sd["trunk.1.bias"]}}}}
    if kind == "actor":
        return {"params": {"policy": _mlp(sd, "policy")}}
    if kind == "critic":
        return {"params": {"q1": _mlp(sd, "Q1"), "q2": _mlp(sd, "Q2")}}
    if kind == "discriminator":
        return {"params": {"net": _mlp(sd, "net")}}
    raise ValueError(kind)


NETS = ("encoder", "actor", "critic", "critic_target", "discriminator")  # the same names on both sides


def _reference_params(agent) -> dict:
    return {n: ours_from_reference(getattr(agent, n), "critic" if n == "critic_target" else n) for n in NETS}


@contextlib.contextmanager
def _reference_noise(torch, utils, alpha, normals):
    """The reference's torch.rand (the penalty's alpha) and _standard_normal (its actor samples,
    critic's first) hand out these arrays, in order."""
    normals = list(normals)
    rand, standard_normal = torch.rand, utils._standard_normal

    def our_alpha(*shape, **_):
        assert tuple(shape[0] if len(shape) == 1 else shape) == alpha.shape, shape
        return torch.tensor(alpha)

    def our_normal(shape, dtype, device):
        eps = normals.pop(0)
        assert tuple(shape) == eps.shape, (shape, eps.shape)
        return torch.tensor(eps, dtype=dtype, device=device)

    torch.rand, utils._standard_normal = our_alpha, our_normal
    try:
        yield
    finally:
        torch.rand, utils._standard_normal = rand, standard_normal
    assert not normals, "the reference drew fewer actor samples than ours"


def _batches(rng, cfg: lj.Config):
    b, s = cfg.batch_size, cfg.frame_size
    stacks = lambda: rng.integers(0, 256, (b, s, s, 3 * cfg.frame_stack), dtype=np.uint8)
    obs, nxt, obs_e, nxt_e = stacks(), stacks(), stacks(), stacks()
    action = rng.uniform(-1, 1, (b, A)).astype(np.float32)
    action_e = rng.uniform(-1, 1, (b, A)).astype(np.float32)
    discount = np.full((b,), cfg.discount ** cfg.n_step, np.float32)
    task_reward = rng.uniform(0, 1, (b,)).astype(np.float32)
    ours = (lj.Transition(obs, action, task_reward, discount, nxt), lj.ExpertTransition(obs_e, nxt_e, action_e))
    nchw = lambda x: np.ascontiguousarray(x.transpose(0, 3, 1, 2))
    theirs = ((nchw(obs), action, task_reward[:, None], discount[:, None], nchw(nxt)),
              (nchw(obs_e), action_e, np.zeros((b, 1), np.float32), discount[:, None], nchw(nxt_e)))
    return ours, theirs


def _max_abs(tree) -> float:
    return max(float(jnp.max(jnp.abs(x))) for x in jax.tree_util.tree_leaves(tree))


def compare(lail, utils, algo: str, setting: str, hidden: int, batch: int, updates: int, seed: int) -> dict:
    """Relative parameter differences per network and metric differences after `updates`."""
    import torch

    torch.manual_seed(seed)
    cfg = _config(algo, hidden, batch)
    ref = _reference_agent(lail, cfg)
    eps = 1.0 if setting == "grads" else 1e-8
    if setting == "grads":
        for name, lr in (("encoder", cfg.lr), ("actor", cfg.lr), ("critic", cfg.lr),
                         ("discriminator", cfg.discriminator_lr)):
            setattr(ref, f"{name}_opt", torch.optim.Adam(getattr(ref, name).parameters(), lr=lr, eps=eps))
    start = _reference_params(ref)
    state = agent_lib.init(cfg, jax.random.key(seed), cfg.obs_shape, A).replace(**start)  # fresh Adam states
    rng, key = np.random.default_rng(seed), jax.random.key(seed + 1)
    step = 10_000  # an update step of the reference (step % update_every == 0), std 0.91
    adam, agent_lib._ADAM = agent_lib._ADAM, optax.scale_by_adam(b1=0.9, b2=0.999, eps=eps)
    update = jax.jit(lambda *a: agent_lib.update(*a))  # a function of its own: traced with this epsilon
    try:
        for _ in range(updates):
            key, k = jax.random.split(key)
            (agent_batch, expert_batch), (ref_batch, ref_expert) = _batches(rng, cfg)
            ks = jax.random.split(k, 12)  # as `update` splits its key; without shifts it uses the first three
            alpha = np.asarray(jax.random.uniform(ks[0], (batch,), jnp.float32))
            normals = [np.asarray(jax.random.normal(kk, (batch, A), jnp.float32)) for kk in ks[1:3]]
            state, ours = update(state, agent_batch, expert_batch, k, step)
            with _reference_noise(torch, utils, alpha, normals):
                theirs = ref.update(iter([ref_batch]), iter([ref_expert]), step)
    finally:
        agent_lib._ADAM = adam
    after = _reference_params(ref)
    params = {}
    for name in NETS:
        moved = _max_abs(jax.tree_util.tree_map(lambda a, b: a - b, after[name], start[name]))
        diff = _max_abs(jax.tree_util.tree_map(lambda a, b: a - b, after[name], getattr(state, name)))
        params[name] = diff / moved
    metrics = {m: (float(ours[m]), float(theirs[r])) for m, r in METRICS.items()}
    return {"params": params, "metrics": metrics}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--reference-dir", required=True, help="a checkout of the reference's LAIfO branch")
    p.add_argument("--algos", nargs="+", default=["laifo", "lail"], choices=["laifo", "lail"])
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--updates", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tolerance", type=float, default=1e-2,
                   help="the largest relative parameter difference (grads setting) that passes")
    p.add_argument("--metric-tolerance", type=float, default=1e-4,
                   help="the largest metric difference, over max(|reference|, 1), that passes")
    args = p.parse_args(argv)
    jax.config.update("jax_default_matmul_precision", "highest")  # float32 on both sides
    lail, utils = _reference_module(args.reference_dir)
    worst_params = worst_metric = 0.0
    for algo in args.algos:
        for setting in ("adam", "grads"):
            r = compare(lail, utils, algo, setting, args.hidden, args.batch, args.updates, args.seed)
            print(f"{algo}, {setting}: parameters after {args.updates} updates, max |ours - reference| / "
                  "max |move|: " + ", ".join(f"{n} {v:.1e}" for n, v in r["params"].items()))
            print("  metrics of the last update (ours / reference): " + ", ".join(
                f"{m} {a:.6g} / {b:.6g}" for m, (a, b) in r["metrics"].items()))
            worst_metric = max(worst_metric, *(abs(a - b) / max(abs(b), 1.0) for a, b in r["metrics"].values()))
            if setting == "grads":
                worst_params = max(worst_params, *(v for n, v in r["params"].items() if n != "critic_target"))
    print(f"largest relative differences: parameters (grads setting, critic target aside) {worst_params:.1e} "
          f"(tolerance {args.tolerance:g}), metrics {worst_metric:.1e} (tolerance {args.metric_tolerance:g})")
    return 0 if worst_params <= args.tolerance and worst_metric <= args.metric_tolerance else 1


if __name__ == "__main__":
    sys.exit(main())
