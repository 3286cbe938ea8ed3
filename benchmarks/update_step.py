"""The fused update alone, and the replay around it, at the paper's sizes.

    python benchmarks/update_step.py [--worlds 16] [--lanes 2 4]

1M-slot replay (21 GB) filled with 3000 random steps, 100 expert episodes of 1000
steps (2.1 GB), batch 256 agent + 256 expert stacks of 84x84x9, hidden 1024. Times
(mean of 20 calls after a warm-up) `replay.add` (donated), `replay.sample`,
`expert_sample`, the jitted `update` (default and highest matmul precision, and with
bf16 convolutions, `Config.conv_dtype="bfloat16"`), PatchAIL-W's update, and the
update over 2 and 4 lanes (`--lanes`), vmapped and by `lax.map` (the two `Trainer(lane_updates=)`),
then writes the table into BENCHMARKS.md.
"""

import argparse
import time

import common  # first: puts the repository root on sys.path
from common import timeit
import jax
import jax.numpy as jnp

import laifo_jax as lj
from laifo_jax.loop import over_lanes


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--worlds", type=int, default=16, help="worlds the replay is split into")
    p.add_argument("--lanes", type=int, nargs="+", default=[2, 4], help="lane counts for the vmap / lax.map rows")
    args = p.parse_args(argv)
    w = args.worlds
    cfg = lj.Config.for_task("cheetah_run")
    a_dim, s = 6, cfg.frame_size
    buf = lj.replay.from_config(cfg, w, a_dim)
    frame = jnp.full((w, s, s, 3), 7, jnp.uint8)
    buf = lj.replay.add_reset(buf, frame)

    def fill(buf, key):
        def body(i, b):
            f = jax.random.randint(jax.random.fold_in(key, i), (w, s, s, 3), 0, 256).astype(jnp.uint8)
            done = jnp.full((w,), (i % 1000) == 999)
            return lj.replay.add(b, jnp.zeros((w, a_dim)), jnp.ones((w,)), f, done, f)
        return jax.lax.fori_loop(0, 3000, body, buf)

    buf = jax.block_until_ready(jax.jit(fill, donate_argnums=0)(buf, jax.random.key(0)))
    add = jax.jit(lj.replay.add, donate_argnums=0)
    add_args = (jnp.zeros((w, a_dim)), jnp.ones((w,)), frame, jnp.zeros((w,), bool), frame)
    buf = jax.block_until_ready(add(buf, *add_args))
    t = time.perf_counter()
    for _ in range(100):
        buf = add(buf, *add_args)
    jax.block_until_ready(buf)
    rows = [("replay.add, 16 worlds (donated)", (time.perf_counter() - t) * 10)]

    ef = jax.jit(lambda k: jax.random.randint(k, (100, 1001, s, s, 3), 0, 256).astype(jnp.uint8))(jax.random.key(1))
    expert = lj.replay.create_expert(ef, None, cfg.frame_stack, cfg.n_step)
    ms, batch = timeit(jax.jit(lj.replay.sample, static_argnums=2), buf, jax.random.key(2), cfg.batch_size)
    rows.append((f"replay.sample B=256 of a {cfg.replay_capacity:,}-slot buffer", ms))
    ms, ebatch = timeit(jax.jit(lj.replay.expert_sample, static_argnums=2), expert, jax.random.key(3), cfg.batch_size)
    rows.append(("expert_sample B=256 of 100 x 1000 steps", ms))

    # PatchAIL-W: the same steps plus a patch discriminator on the pixel pairs (and its gradient
    # penalty, a second backward pass through it): its per-frame cost against LAIfO's
    variants = [("LAIfO", "matmul precision default", cfg, "default"),
                ("LAIfO", "matmul precision highest", cfg, "highest"),
                ("LAIfO", "conv_dtype bfloat16: convolutions in bf16", cfg.replace(conv_dtype="bfloat16"), "default"),
                ("PatchAIL-W", "matmul precision default", cfg.replace(algo="patchail"), "default")]
    for algo, name, variant, precision in variants:
        with jax.default_matmul_precision(precision):
            state = lj.init(variant, jax.random.key(4), cfg.obs_shape, a_dim)
            ms, (_, metrics) = timeit(jax.jit(lj.update), state, batch, ebatch, jax.random.key(5))
            assert all(bool(jnp.isfinite(v)) for v in metrics.values()), metrics
            rows.append((f"update ({algo}, B=256, {name})", ms))
    for k in args.lanes:
        states = jax.vmap(lambda kk: lj.init(cfg, kk, cfg.obs_shape, a_dim))(jax.random.split(jax.random.key(6), k))
        stack = lambda x: jnp.stack([x] * k)
        for lane_updates, name in (("vmap", f"update vmapped over {k} lanes (per call)"),
                                   ("map", f"update over {k} lanes by lax.map, one after the other (per call)")):
            ms, _ = timeit(jax.jit(over_lanes(lj.update, lane_updates)), states, jax.tree_util.tree_map(stack, batch),
                           jax.tree_util.tree_map(stack, ebatch), jax.random.split(jax.random.key(7), k))
            rows.append((name, ms))
    peak = common.peak_memory_gb()
    device = common.device_name()
    lines = [f"| {name} | {ms:.3f} | {1e3 / ms:,.0f} |" for name, ms in rows]
    body = "\n".join([
        f"{common.today()}, {device}; `{common.command('update_step.py', argv)}`. Mean of 20 calls after "
        f"a warm-up; peak device memory of the process {'n/a' if peak is None else f'{peak:.1f} GB'} "
        "(1M-slot replay + expert buffer + batches).", "",
        "| step | ms | calls/s |", "|---|---|---|", *lines, ""])
    print(body)
    common.write_section(common.BENCHMARKS_MD, f"## update step: {device}", body)


if __name__ == "__main__":
    main()
