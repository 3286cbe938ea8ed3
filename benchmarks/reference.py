"""The reference PyTorch implementation against ours, on the same card.

    python benchmarks/reference.py --reference-dir PATH/TO/AIL_from_visual_obs

PATH is a checkout of VittorioGiammarino/AIL_from_visual_obs (outside this repository;
nothing of it is copied here). Its LAIfO agent (`agents/drail.py`, `DrailAgent` with
observations only, BCE loss, as in the paper) is built at the paper's sizes: 84x84x9
stacks, batch 256, hidden 1024, feature 50, 6 actions (cheetah_run), with
`cudnn.benchmark` on as its train_DRAIL.py sets it. Timed, mean over `--calls` after
a warm-up, against the same parts of ours (`laifo_jax.update` and `laifo_jax.act`):
- the update, batches already on the device (both leave their replay loaders out), of
  LAIfO and of PatchAIL-W (the reference's `agents/patchAIL.py`, `PatchAilAgent`, as its
  POMDP configs set it): with the env frame, their per-frame costs over one another are
  what table_V-IfO's wall-clock ratio multiplies the frames to 75% by;
- act on one stack, the reference from a host numpy array as its loop does, ours on
  the device inside the loop, so ours is timed as a jitted call on a device array;
- with `--env-frames`, one frame of the reference's env: dm_control stepped on the CPU
  and rendered 84x84 by MuJoCo's OpenGL (MUJOCO_GL, default egl; osmesa on a host without a
  GPU GL, where the loop is also given without the render's time), and one frame of
  ours (1 world, physics + ray-traced render + stack, in a jitted scan). On a host
  without a GL library the reference's frame is timed without its render: its cost is
  then a lower bound, and so is the ratio (ours keeps its render).
Each side runs in its own process (PyTorch and XLA each load their own CUDA libraries).
Per-frame cost = env frame + act + update / 2 (one update every 2 frames) for both
sides, the same sum; the ratio is the reference's over ours. With `--loop-frames`, each
side's whole training loop is timed too (`reference_loop_fps`, `our_loop_fps`): the
measured end-to-end frames/s, replay sampling and host-device copies included. Writes
the table into BENCHMARKS.md. The reference's modules import hydra, omegaconf and torch's TensorBoard
writer for their training scripts only (and the LAIfO branch's lail.py torchvision, for its
pretrained encoders); where those are not installed, empty stand-ins
are put in sys.modules so that the agent module imports.
"""

import argparse
import os
import subprocess
import sys
import time
import types

import common  # first: puts the repository root on sys.path
import jax
import jax.numpy as jnp
import numpy as np

import laifo_jax as lj

B, A = 256, 6  # batch; cheetah_run's action size


def _stand_ins():
    import importlib.util

    for name in ("hydra", "omegaconf"):  # a second call finds the first's stand-ins, which have no __spec__
        if name not in sys.modules and importlib.util.find_spec(name) is None:
            sys.modules[name] = types.ModuleType(name)
    if not hasattr(sys.modules.get("omegaconf"), "OmegaConf"):
        sys.modules["omegaconf"].OmegaConf = object
    try:
        import torch.utils.tensorboard  # noqa: F401
    except ImportError:
        tb = types.ModuleType("torch.utils.tensorboard")
        tb.SummaryWriter = object
        sys.modules["torch.utils.tensorboard"] = tb
    if "torchvision" not in sys.modules and importlib.util.find_spec("torchvision") is None:
        tv = types.ModuleType("torchvision")  # the LAIfO branch's lail.py imports it for pretrained encoders
        tv.transforms = types.ModuleType("torchvision.transforms")
        sys.modules.update({"torchvision": tv, "torchvision.transforms": tv.transforms})


def _drqv2_arguments(dev: str) -> dict:
    """The constructor arguments the reference's pixel agents share (DrQ-v2's), at the paper's sizes."""
    cfg = lj.Config.for_task("cheetah_run")
    return dict(obs_shape=(9, 84, 84), action_shape=(A,), device=dev, lr=cfg.lr, feature_dim=cfg.feature_dim,
                hidden_dim=cfg.hidden_dim, critic_target_tau=cfg.critic_target_tau,
                num_expl_steps=cfg.num_expl_steps, update_every_steps=cfg.update_every,
                stddev_schedule=f"linear(1.0,0.1,{cfg.stddev_duration})", stddev_clip=cfg.stddev_clip,
                use_tb=False)


def _reference_agent(reference_dir: str):
    """The reference's LAIfO agent at the paper's sizes, on CUDA where there is one."""
    import torch

    _stand_ins()
    sys.path.insert(0, reference_dir)
    from agents.drail import DrailAgent

    torch.backends.cudnn.benchmark = True  # as its train_DRAIL.py
    dev = "cuda" if torch.cuda.is_available() else "cpu"
    cfg = lj.Config.for_task("cheetah_run")
    agent = DrailAgent(**_drqv2_arguments(dev), reward_d_coef=2.0, discriminator_lr=cfg.discriminator_lr,
                       spectral_norm_bool=False, GAN_loss="bce", from_dem=False)
    sync = torch.cuda.synchronize if dev == "cuda" else (lambda: None)
    return agent, dev, sync


def _reference_patchail(dev: str):
    """The reference's PatchAIL-W agent (agents/patchAIL.py) as its config_folder/POMDP configures it
    (agent/patchAIL.yaml: similarity weight, sim_rate auto-1.3; config_lail.yaml: AIRL reward, scale 1,
    discriminator lr 4e-4), at the same sizes; `_reference_agent` has put the checkout on sys.path."""
    from agents.patchAIL import PatchAilAgent

    cfg = lj.Config.for_task("cheetah_run", algo="patchail")
    return PatchAilAgent(**_drqv2_arguments(dev), reward_type="airl", sim_type="weight", reward_scale=1.0,
                         grad_pen_weight=cfg.grad_penalty, disc_lr=cfg.discriminator_lr, use_simreg=True,
                         sim_rate="auto-1.3")


def time_reference(reference_dir: str, calls: int) -> dict:
    import torch

    agent, dev, sync = _reference_agent(reference_dir)
    img = lambda: torch.randint(0, 256, (B, 9, 84, 84), dtype=torch.uint8, device=dev)
    batch = (img(), torch.rand(B, A, device=dev) * 2 - 1, torch.rand(B, 1, device=dev),
             torch.full((B, 1), 0.97, device=dev), img())
    expert = (img(), torch.zeros(B, A, device=dev), torch.zeros(B, 1, device=dev), torch.ones(B, 1, device=dev), img())
    it, it_e = iter(lambda: batch, None), iter(lambda: expert, None)
    step = 100_000  # even: it updates only when step % update_every_steps == 0

    def update_ms(learner) -> float:
        for i in range(5):  # warm-up: cuDNN autotuning, the allocator (and PatchAIL-W's sim_rate, set once)
            learner.update(it, it_e, step + 2 * i)
        sync()
        t0 = time.perf_counter()
        for i in range(calls):
            learner.update(it, it_e, step + 2 * i)
        sync()
        return (time.perf_counter() - t0) / calls * 1e3

    out = {"update_ms": update_ms(agent), "patchail_update_ms": update_ms(_reference_patchail(dev))}
    obs = np.random.default_rng(0).integers(0, 256, (9, 84, 84), dtype=np.uint8)
    with torch.no_grad():  # as its train loop acts
        for _ in range(10):
            agent.act(obs, step, eval_mode=False)
        t0 = time.perf_counter()
        for _ in range(10 * calls):
            agent.act(obs, step, eval_mode=False)
    out.update(act_ms=(time.perf_counter() - t0) / (10 * calls) * 1e3, torch=torch.__version__)
    return out


def time_ours(calls: int) -> dict:
    cfg = lj.Config.for_task("cheetah_run")
    ks = jax.random.split(jax.random.key(0), 8)
    img = lambda k: jax.random.randint(k, (B, *cfg.obs_shape), 0, 256).astype(jnp.uint8)
    batch = lj.replay.Transition(obs=img(ks[0]), action=jax.random.uniform(ks[1], (B, A), minval=-1, maxval=1),
                                 reward=jax.random.uniform(ks[2], (B,)), discount=jnp.full((B,), 0.97),
                                 next_obs=img(ks[3]))
    expert = lj.replay.ExpertTransition(obs=img(ks[4]), next_obs=img(ks[5]), action=None)
    states = {algo: lj.init(cfg.replace(algo=algo), ks[6], cfg.obs_shape, A) for algo in ("laifo", "patchail")}
    out = {key: common.timeit(jax.jit(lj.update), states[algo], batch, expert, ks[7], n=calls)[0]
           for algo, key in (("laifo", "update_ms"), ("patchail", "patchail_update_ms"))}
    act = jax.jit(lambda s, o, k: lj.act(s, o, k, 100_000))
    out["act_ms"], _ = common.timeit(act, states["laifo"], img(ks[0])[:1], ks[1], n=10 * calls)
    return out


def reference_env_frame_ms(frames: int, render: bool = True) -> float:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from dm_control import suite

    env = suite.load("cheetah", "run", task_kwargs={"random": 0})
    rng = np.random.default_rng(0)
    shape = env.action_spec().shape
    draw = (lambda: env.physics.render(84, 84, camera_id=0)) if render else (lambda: None)
    env.reset()
    for _ in range(20):
        env.step(rng.uniform(-1, 1, shape))
        draw()
    t0 = time.perf_counter()
    for _ in range(frames):
        if env.step(rng.uniform(-1, 1, shape)).last():
            env.reset()
        draw()
    return (time.perf_counter() - t0) / frames * 1e3


def reference_loop_fps(reference_dir: str, frames: int) -> float:
    """Frames/s of the reference's own training loop (train_DRAIL.py's `train`, evaluation left out).

    Its env (DeepMind_control/dmc.py: dm_control, 84x84 OpenGL render, frame stack), its numpy
    replay (buffers/np_replay_buffer.py, 1M slots, n-step 3, as its config_drail.yaml), its
    agent acting and updating every 2 frames on batches sampled there. The expert buffer holds
    100 episodes of 1000 random frames (throughput only, as ours in benchmarks/training.py).
    num_seed_frames (4000) run first without updates; then `frames` frames are timed.
    """
    import torch
    from dm_env import StepType

    agent, _, sync = _reference_agent(reference_dir)  # puts reference_dir on sys.path
    os.environ.setdefault("MUJOCO_GL", "egl")
    import importlib.util

    if importlib.util.find_spec("dm_control.manipulation") is None:  # dmc.py imports it for non-suite tasks only
        sys.modules["dm_control.manipulation"] = types.ModuleType("dm_control.manipulation")
    from DeepMind_control import dmc
    from buffers.np_replay_buffer import EfficientReplayBuffer
    from utils_folder import utils

    cfg = lj.Config.for_task("cheetah_run")
    env = dmc.make("cheetah_run", 3, 1, seed=1)
    buffer = lambda: EfficientReplayBuffer(1_000_000, B, nstep=3, discount=cfg.discount, frame_stack=3)
    replay, expert = buffer(), buffer()
    stacks = np.random.default_rng(0).integers(0, 256, (16, 9, 84, 84), dtype=np.uint8)
    for episode in range(cfg.num_expert_episodes):
        for t in range(cfg.episode_steps + 1):
            kind = StepType.FIRST if t == 0 else StepType.LAST if t == cfg.episode_steps else StepType.MID
            expert.add(dmc.ExtendedTimeStep(kind, 0.0, 1.0, stacks[(episode + t) % 16], np.zeros(A, np.float32)))
    time_step, step = env.reset(), 0
    replay.add(time_step)

    def run(n: int, update: bool):
        nonlocal time_step, step
        for _ in range(n):
            if time_step.last():
                time_step = env.reset()
                replay.add(time_step)
            with torch.no_grad(), utils.eval_mode(agent):
                action = agent.act(time_step.observation, step, eval_mode=False)
            if update:
                agent.update(replay, expert, step)
            time_step = env.step(action)
            replay.add(time_step)
            step += 1

    run(cfg.seed_frames, update=False)
    run(20, update=True)  # warm-up: cuDNN autotuning, the allocator
    sync()
    t0 = time.perf_counter()
    run(frames, update=True)
    sync()
    return frames / (time.perf_counter() - t0)


def our_loop_fps() -> float:
    from training import one  # a sibling script, as env_steps

    return one("cheetah_run", 1, 1, 1_000_000, tiny=False)["frames_per_s_per_lane"]


def our_env_frame_ms(frames: int) -> float:
    from env_steps import measure  # a sibling script: benchmarks/ is on sys.path as for `import common`

    return 1e3 / measure("cheetah_run", 1, frames)


def _side(args, side: str, **env) -> dict:
    """Run one side of the comparison in a process of its own; its RESULT line as a dict."""
    cmd = [sys.executable, __file__, "--reference-dir", args.reference_dir, "--calls", str(args.calls),
           "--env-frames", str(args.env_frames), "--loop-frames", str(args.loop_frames), "--side", side]
    done = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **env})
    result = common.read_result(done.stdout)
    if done.returncode or result is None:
        raise SystemExit(f"reference.py: the {side} side failed (exit {done.returncode}):\n"
                         f"{done.stdout[-2000:]}\n{done.stderr[-4000:]}")
    return result


def main(argv=None):
    seed_frames = lj.Config.for_task("cheetah_run").seed_frames  # both loops' seed phase and our timed chunk
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reference-dir", required=True,
                   help="a checkout of VittorioGiammarino/AIL_from_visual_obs (holds agents/drail.py)")
    p.add_argument("--calls", type=int, default=50, help="timed updates per side (act: 10x as many)")
    p.add_argument("--env-frames", type=int, default=0, help="also time this many env frames per side (0: not)")
    p.add_argument("--loop-frames", type=int, default=0,
                   help="also time each side's whole training loop: the reference's for this many frames "
                        f"after its seed frames, ours for one chunk of {seed_frames} (0: not)")
    p.add_argument("--side", choices=["reference", "reference-physics", "ours"], default=None,
                   help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if not os.path.isfile(os.path.join(args.reference_dir, "agents", "drail.py")):
        raise SystemExit(f"reference.py: {args.reference_dir!r} has no agents/drail.py; pass a checkout of "
                         "VittorioGiammarino/AIL_from_visual_obs as --reference-dir.")
    if args.side is not None:  # one side, in this process
        if args.side == "reference":
            out = time_reference(args.reference_dir, args.calls)
            if args.env_frames:
                physics_ms = _side(args, "reference-physics", MUJOCO_GL="disable")["env_ms"]
                try:  # MuJoCo's OpenGL needs a GL library (EGL, OSMesa) that a machine may not have
                    out.update(env_ms=reference_env_frame_ms(args.env_frames), env_rendered=True,
                               gl=os.environ["MUJOCO_GL"], physics_ms=physics_ms)
                except Exception as e:  # noqa: BLE001 (any GL failure: say which, time the physics alone)
                    out.update(env_ms=physics_ms, env_rendered=False, env_error=f"{type(e).__name__}: {e}"[:300])
            else:
                out.update(env_ms=None)
            if args.loop_frames:
                try:  # its loop trains on rendered pixels: the same GL as above
                    out.update(loop_fps=reference_loop_fps(args.reference_dir, args.loop_frames))
                except Exception as e:  # noqa: BLE001 (say why in the table rather than lose the rest)
                    out.update(loop_error=f"{type(e).__name__}: {e}"[:300])
        elif args.side == "reference-physics":  # dm_control picks its GL at import: a process without one
            out = {"env_ms": reference_env_frame_ms(args.env_frames, render=False)}
        else:
            out = time_ours(args.calls)
            out.update(env_ms=our_env_frame_ms(args.env_frames) if args.env_frames else None)
            if args.loop_frames:
                out.update(loop_fps=our_loop_fps())
        common.print_result(out)
        return
    sides = {}
    for side in ("reference", "ours"):
        # PyTorch's side must not lose the card to an XLA backend that something there starts.
        sides[side] = _side(args, side, **({} if side == "ours" else {"XLA_PYTHON_CLIENT_PREALLOCATE": "false"}))
        print(side, sides[side], flush=True)
    theirs, ours = sides["reference"], sides["ours"]
    parts = [("update, batch 256 (ms)", "update_ms"), ("update, PatchAIL-W, batch 256 (ms)", "patchail_update_ms"),
             ("act, one stack (ms)", "act_ms")]
    env_timed = bool(args.env_frames)
    rendered = theirs.get("env_rendered", False)
    bound = "" if rendered else " (reference: at least)"
    software_gl = rendered and theirs["gl"] == "osmesa"  # OSMesa is Mesa's renderer on the CPU, never the GPU's
    if env_timed:
        parts.append(("env frame, 1 world: physics + 84x84 render (ms"
                      + ("; reference: software render)" if software_gl else ")") if rendered else
                      "env frame, 1 world: physics + 84x84 render (ms; reference: physics only, no GL here)",
                      "env_ms"))
    # Without GL the reference's env frame is physics only, ours physics + render: no ratio.
    rows = [f"| {name} | {theirs[k]:.2f} | {ours[k]:.2f} | "
            f"{'-' if k == 'env_ms' and not rendered else f'{theirs[k] / ours[k]:.1f}x'} |" for name, k in parts]
    if env_timed:
        frame = lambda d, update: d["env_ms"] + d["act_ms"] + d[update] / 2
        per_frame = {side: frame(d, "update_ms") for side, d in (("r", theirs), ("o", ours))}
        rows.append(f"| per frame: env + act + update / 2 (ms){bound} | {per_frame['r']:.2f} | "
                    f"{per_frame['o']:.2f} | {per_frame['r'] / per_frame['o']:.1f}x |")
        rows.append(f"| frames/s from that sum{' (reference: at most)' if not rendered else ''} | "
                    f"{1e3 / per_frame['r']:.0f} | {1e3 / per_frame['o']:.0f} | |")
        # table_V-IfO's wall-clock ratio is LAIfO's frames to 75% over PatchAIL-W's, times this ratio's inverse
        patch = {side: frame(d, "patchail_update_ms") for side, d in (("r", theirs), ("o", ours))}
        rows.append(f"| per frame, PatchAIL-W: env + act + its update / 2 (ms){bound} | {patch['r']:.2f} | "
                    f"{patch['o']:.2f} | {patch['r'] / patch['o']:.1f}x |")
        rows.append(f"| a PatchAIL-W frame over a LAIfO frame, from the two sums above | "
                    f"{patch['r'] / per_frame['r']:.2f} | {patch['o'] / per_frame['o']:.2f} | |")
    if rendered:
        rows.append(f"| reference env frame without its render, physics only (ms) | {theirs['physics_ms']:.2f} | - | |")
    if "loop_fps" in theirs and "loop_fps" in ours:
        fps = theirs["loop_fps"], ours["loop_fps"]
        rows.append(f"| end to end: frames/s of each's training loop, updates included, evaluations left out | "
                    f"{fps[0]:.0f} | {fps[1]:.0f} | {fps[1] / fps[0]:.1f}x |")
        if software_gl:  # a GPU GL renders far faster: bound the reference from above too
            render_s = (theirs["env_ms"] - theirs["physics_ms"]) / 1e3
            free = 1 / (1 / fps[0] - render_s)
            rows.append(f"| end to end, the reference's software render taken out (its measured loop time minus "
                        f"the render's, as if rendering were free: reference at most) | {free:.0f} | {fps[1]:.0f} | "
                        f"{fps[1] / free:.1f}x |")
    device = common.device_name()
    body = "\n".join([
        f"{common.today()}, {device}; `{common.command('reference.py', argv)}` (PyTorch {theirs['torch']}, "
        f"JAX {jax.__version__}). LAIfO at the paper's sizes (cheetah_run: 84x84x9, batch 256, hidden 1024), "
        "and PatchAIL-W's update at the same sizes (the reference's agents/patchAIL.py as its POMDP configs set it, "
        f"ours laifo_jax/patchail.py); mean of {args.calls} updates (of each) and {10 * args.calls} acts per side "
        "after a warm-up; the reference's "
        "env on the host CPU with MuJoCo's OpenGL, ours on the device." + (
            f" The reference's env could not render here ({theirs['env_error']}), so its frame is timed "
            "without the render: its per-frame cost is a lower bound, and so is the ratio."
            if "env_error" in theirs else "") + (
            " No EGL context could be made on the host's GPU, so the reference renders with "
            "OSMesa, Mesa's software GL on the host CPU (MUJOCO_GL=osmesa), slower than its EGL on a GPU: its "
            "measured frames/s is a lower bound, and the row without the render an upper bound."
            if software_gl else "") + (
            f" End to end, the reference's own loop (its dmc env, numpy replay and agent, as its "
            f"train_DRAIL.py's train) ran {args.loop_frames} frames after its {seed_frames} seed frames, ours "
            f"one chunk of {seed_frames} frames after a compiling one (benchmarks/training.py, 1 lane, 1 world); "
            "both with 100 random expert episodes and without evaluations." if "loop_fps" in theirs else "") + (
            f" The reference's loop could not run here ({theirs['loop_error']})." if "loop_error" in theirs
            else ""), "",
        "| part | reference (PyTorch) | ours (JAX) | ours faster by |", "|---|---|---|---|", *rows, ""])
    print(body)
    common.write_section(common.BENCHMARKS_MD, f"## reference vs ours: {device}", body)


if __name__ == "__main__":
    main()
