"""GPU run of the agent pieces at the paper's sizes: memory and step times.

    python benchmarks/agent_update.py [num_worlds]

1M-slot replay (21 GB), 100 expert episodes of 1000 steps (2.1 GB), batch 256,
hidden 1024: times `replay.add` (donated), `replay.sample`, `update` and a 2-seed vmap.
"""

import sys
import time

import jax
import jax.numpy as jnp

import laifo_jax as lj


def timeit(fn, *args, n=20):
    out = fn(*args)
    jax.block_until_ready(out)
    t = time.perf_counter()
    for _ in range(n):
        out = fn(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - t) / n * 1e3, out


def main():
    w = int(sys.argv[1]) if len(sys.argv) > 1 else 16
    print(jax.devices(), "jax", jax.__version__)
    cfg = lj.Config.for_task("cheetah_run")
    a_dim = 6
    buf = lj.replay.from_config(cfg, w, a_dim)
    frame = jnp.full((w, 84, 84, 3), 7, jnp.uint8)
    buf = lj.replay.add_reset(buf, frame)

    @jax.jit
    def fill(buf, key):
        def body(i, b):
            k = jax.random.fold_in(key, i)
            f = jax.random.randint(k, (w, 84, 84, 3), 0, 256).astype(jnp.uint8)
            done = jnp.full((w,), (i % 1000) == 999)
            return lj.replay.add(b, jnp.zeros((w, a_dim)), jnp.ones((w,)), f, done, f)
        return jax.lax.fori_loop(0, 3000, body, buf)

    t = time.perf_counter()
    buf = jax.block_until_ready(jax.jit(fill, donate_argnums=0)(buf, jax.random.key(0)))
    print(f"fill 3000 steps x {w} worlds: {time.perf_counter() - t:.1f}s (incl. compile)")
    add = jax.jit(lj.replay.add, donate_argnums=0)
    args = (jnp.zeros((w, a_dim)), jnp.ones((w,)), frame, jnp.zeros((w,), bool), frame)
    buf = add(buf, *args)
    jax.block_until_ready(buf)
    t = time.perf_counter()
    for _ in range(100):
        buf = add(buf, *args)
    jax.block_until_ready(buf)
    print(f"add (donated): {(time.perf_counter() - t) * 10:.3f} ms; num_valid {int(lj.replay.num_valid(buf))}")

    ef = jax.random.randint(jax.random.key(1), (100, 1001, 84, 84, 3), 0, 256).astype(jnp.uint8)
    expert = lj.replay.create_expert(ef, None, cfg.frame_stack, cfg.n_step)
    sample = jax.jit(lj.replay.sample, static_argnums=2)
    esample = jax.jit(lj.replay.expert_sample, static_argnums=2)
    ms, batch = timeit(sample, buf, jax.random.key(2), cfg.batch_size)
    print(f"replay.sample B={cfg.batch_size} at capacity {cfg.replay_capacity}: {ms:.3f} ms")
    ms, ebatch = timeit(esample, expert, jax.random.key(3), cfg.batch_size)
    print(f"expert_sample: {ms:.3f} ms")

    for precision in ("default", "highest"):
        with jax.default_matmul_precision(precision):
            state = lj.init(cfg, jax.random.key(4), cfg.obs_shape, a_dim)
            upd = jax.jit(lj.update)
            t = time.perf_counter()
            jax.block_until_ready(upd(state, batch, ebatch, jax.random.key(5)))
            print(f"[{precision}] update compile+first: {time.perf_counter() - t:.1f}s")
            ms, (s2, m) = timeit(upd, state, batch, ebatch, jax.random.key(5))
            print(f"[{precision}] update B=256 hidden 1024: {ms:.2f} ms;",
                  {k: round(float(v), 4) for k, v in m.items() if k in ("critic_loss", "discriminator_loss", "imitation_reward")})

    keys = jax.random.split(jax.random.key(6), 2)
    states = jax.vmap(lambda k: lj.init(cfg, k, cfg.obs_shape, a_dim))(keys)
    st = lambda x: jnp.stack([x, x])
    vb = jax.tree_util.tree_map(st, batch)
    veb = jax.tree_util.tree_map(st, ebatch)
    vupd = jax.jit(jax.vmap(lj.update))
    ms, _ = timeit(vupd, states, vb, veb, keys)
    print(f"vmap 2 seeds update: {ms:.2f} ms")
    stats = jax.devices()[0].memory_stats() or {}
    print("peak GB", round(stats.get("peak_bytes_in_use", 0) / 1e9, 2),
          "in use GB", round(stats.get("bytes_in_use", 0) / 1e9, 2))


if __name__ == "__main__":
    main()
