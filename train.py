"""Train LAIfO (frames only) or LAIL (frames + actions) from expert videos.

    python train.py --env cheetah_run --algo laifo
    python train.py --env walker_walk --algo lail --num-seeds 4
    python train.py --env cup_catch --sweep discriminator_lr=1e-4,4e-4,1e-3 --num-seeds 2

The same loop trains on the envs' flat states (identity encoder, no augmentation):
`--algo dacfo` (expert states only), `--algo dac` (expert states + actions) and
`--algo expert` (DDPG on the task reward, no expert data: the state-based expert).
`--algo drqv2` is DrQ-v2 (the task reward from pixels, no expert data), and
`--task-reward` adds the task reward to LAIfO's imitation reward (RL + V-IfO).
`--algo bc` clones the expert's actions offline (`--bc-steps`, 1e4), evaluated the same way;
its metrics.csv counts gradient steps in the frame column; `--algo bc_states` clones them from
the flat states (an ablation: is a gap BC's, or the pixels'?). `--algo patchail` is PatchAIL-W
(imitation on pixel pairs with a patch discriminator), the paper's V-IfO baseline.

Every lane (a seed, or a seed x swept value) trains in one process and one compiled
program. On a GPU the defaults are the paper's protocol (REFERENCE.md). On a CPU-only
machine the default is `--scale small`, a few-minute pipeline run (fewer frames, worlds
in parallel, smaller batch and buffer, short episodes): its returns mean nothing.

Expert data: `--expert PATH`, the format of laifo_jax/expert_data.py. Without it,
experts/TASK_{episodes}x{steps}_{size}px.npz, rendered from the package's shipped expert
policy the first time it is needed (laifo_jax/experts.py).

Results: OUT_DIR/metrics.csv (one row per lane per evaluation), tensorboard/laneK/
(`tensorboard --logdir OUT_DIR/tensorboard`), config.json (with the device, code and
package versions), command.txt, videos/ (mp4 of evaluation episodes beside the
expert's, `--video-every`), and policies/laneK_latest.npz and laneK_best.npz (encoder +
actor of each lane after its latest and its best evaluation, rewritten as the run goes;
`python -m laifo_jax.rollout --policy` rolls them out into expert data).
`--checkpoint-every` and SIGINT/SIGTERM write checkpoints/ of the whole training state;
`--resume OUT_DIR` goes on from the newest one exactly. `--devices D` splits the lanes
over D local GPUs (default: as many as divide the lanes evenly). `kill -USR1` prints the
Python stacks of a running train.py to its stderr.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import sys
import time

SMALL_SCALE = dict(  # CPU pipeline run, not a result: ~100 updates, each ~1.5 s on 2 cores
    # (XLA's CPU backend runs the update ~4x slower inside the loop's lax.cond than alone)
    num_train_frames=1200, seed_frames=1000, num_expl_steps=500, eval_every_frames=600,
    num_eval_episodes=2, episode_steps=250, num_worlds=4, batch_size=16, replay_capacity=20_000,
    num_expert_episodes=10, bc_steps=200)

# Fields set by their own flags (or not at all) rather than by --FIELD.
_OWN_FLAGS = {"task_name": "--env", "algo": "--algo", "num_train_frames": "--frames",
              "observation": "--algo"}

def build_parser(config_cls, algos, tasks, lane_updates) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="cartpole_swingup", help=f"task; one of: {', '.join(tasks)}")
    p.add_argument("--algo", default="laifo", help=f"one of: {', '.join(algos)}")
    p.add_argument("--frames", type=int, default=None, help="training frames per lane (paper: 1M or 3M)")
    p.add_argument("--num-seeds", type=int, default=1)
    p.add_argument("--seed", type=int, default=0, help="seeds are seed, seed+1, ...")
    p.add_argument("--sweep", action="append", default=[], metavar="NAME=V1,V2,...",
                   help="one lane per value (times each seed); repeatable")
    p.add_argument("--expert", default=None, help="expert data .npz (default: experts/TASK_ExT_Spx.npz, "
                   "rendered from the shipped expert if missing)")
    p.add_argument("--out-dir", default=None, help="default runs/TASK_ALGO_TIME")
    p.add_argument("--overwrite", action="store_true", help="replace a run already in --out-dir")
    p.add_argument("--device", choices=["auto", "gpu"], default="auto",
                   help="gpu: stop with an error unless JAX sees a GPU (default: whatever JAX sees)")
    p.add_argument("--devices", type=int, default=None, metavar="D",
                   help="split the lanes over D local devices (default: as many as divide the lanes evenly)")
    p.add_argument("--lane-updates", choices=lane_updates, default=None,
                   help="how each device runs its lanes' updates: vmapped together or one lane after the other "
                        "(lax.map); the results are the same, the speed differs (BENCHMARKS.md). Default: map "
                        "for pixel agents, vmap for state agents")
    p.add_argument("--quiet", action="store_true", help="no progress lines (errors still go to stderr)")
    p.add_argument("--resume", default=None, metavar="RUN_DIR",
                   help="go on with the run in RUN_DIR from its newest checkpoint, with its own settings")
    p.add_argument("--checkpoint-every", type=int, default=None, metavar="FRAMES",
                   help="checkpoint the whole training state every FRAMES frames, and always when stopped "
                        "by SIGINT/SIGTERM (0: only then). It includes the replay buffers, ~21 GB per "
                        "1M-slot lane, so the paper scale's default is 0; --scale small's is every evaluation")
    p.add_argument("--video-every", type=int, default=None, metavar="FRAMES",
                   help="mp4 videos of the evaluations at every FRAMES frames and of the last one, beside "
                        "the expert's (default: the first and the last evaluation; 0: none)")
    p.add_argument("--scale", choices=["paper", "small"], default=None,
                   help="paper: the paper's protocol (default on a GPU); small: minutes on a CPU "
                        "(default without a GPU)")
    g = p.add_argument_group("hyperparameters (defaults: the paper's, per task)")
    for f in dataclasses.fields(config_cls):
        if f.name in _OWN_FLAGS:
            continue
        flag = "--" + f.name.replace("_", "-")
        if f.type in ("bool", bool):
            g.add_argument(flag, action=argparse.BooleanOptionalAction, default=None)
        else:
            kind = {"int": int, "float": float}.get(f.type, type(f.default))
            g.add_argument(flag, type=kind, default=None, metavar=kind.__name__.upper())
    return p


def parse_sweep(items, sweepable) -> dict:
    sweep = {}
    for item in items:
        name, sep, values = item.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or not values:
            raise SystemExit(f"--sweep {item!r}: write NAME=V1,V2,... e.g. --sweep discriminator_lr=1e-4,4e-4")
        if name not in sweepable:
            raise SystemExit(f"--sweep {item!r}: {name!r} cannot be swept; choose one of {', '.join(sweepable)}.")
        try:
            sweep[name] = [float(v) for v in values.split(",")]
        except ValueError:
            raise SystemExit(f"--sweep {item!r}: values must be numbers separated by commas.")
    return sweep


def main(argv=None):
    import envs
    import jax
    from laifo_jax import bc, loop, video
    from laifo_jax.agent import SWEEPABLE
    from laifo_jax.config import RUN_ALGOS as ALGOS  # --algo NAME -> (Config.algo, Config.observation)
    from laifo_jax.config import Config, run_algo_name
    from laifo_jax.expert_data import ExpertDataError, ExpertDataNotFound
    from laifo_jax.experts import ensure_expert_data
    from laifo_jax.policy import save_policy

    parser = build_parser(Config, ALGOS, sorted(envs.TASKS), loop.LANE_UPDATES)
    args = parser.parse_args(argv)
    if args.device == "gpu" and jax.default_backend() != "gpu":
        raise SystemExit(f"train.py: --device gpu, but JAX sees no GPU (backend {jax.default_backend()!r}, "
                         f"devices {jax.devices()}); install JAX with CUDA (pip install -e '.[cuda]') on a "
                         "machine with an NVIDIA driver, or leave --device out to run on what JAX sees.")
    if args.resume is not None:
        config, lane_info, saved_expert, options = _resumed_run(args, parser)
        algo, observation = config.algo, config.observation
        args.env, args.out_dir = config.task_name, args.resume
        # A run on the default expert file renders it again from the shipped expert where it is
        # missing (a run carried to a fresh machine); a file the user passed is never remade.
        args.expert = None if saved_expert == loop.default_expert_path(config) else saved_expert
        args.algo = run_algo_name(algo, observation)
        scale = "resumed"
    else:
        config, lane_info, algo, observation, scale = _new_run(args, envs, jax, Config, SWEEPABLE, loop)
        options = {"num_devices": args.devices or loop.default_num_devices(len(lane_info)),
                   "checkpoint_every": config.eval_every_frames if scale == "small" else 0,
                   "video_every": config.num_train_frames, "lane_updates": loop.default_lane_updates(config)}
    for name in ("checkpoint_every", "video_every", "lane_updates"):  # flags given now win, also on resume
        if getattr(args, name) is not None:
            options[name] = getattr(args, name)
    num_devices = options["num_devices"]

    say = (lambda msg: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    if scale == "small":
        say("Small-scale run (--scale small, the default without a GPU): "
            f"{config.num_train_frames} frames, {config.num_worlds} worlds per seed, batch "
            f"{config.batch_size}, {config.episode_steps}-step episodes. This tests the pipeline; "
            "its returns are not the paper's. Use --scale paper on a GPU.")

    try:
        trainer = loop.Trainer(config, len(lane_info), num_devices=num_devices,
                               lane_updates=options["lane_updates"])
        if algo != "bc":  # BC trains offline on the expert buffer: no replay to allocate
            trainer.check_memory()  # before anything is allocated or rendered
    except (MemoryError, ValueError) as e:
        raise SystemExit(f"train.py: {e}")
    if algo != "bc" and trainer.pixels and options["video_every"] > 0:  # BC records no videos
        try:
            video.check_writer()  # before the expert videos are rendered, not after
        except RuntimeError as e:
            raise SystemExit(f"train.py: {e}")

    expert_path = args.expert or loop.default_expert_path(config)
    try:
        if algo != "rl" and args.expert is None:
            ensure_expert_data(config, expert_path, progress=say)
        expert = None if algo == "rl" else loop.load_expert_buffer(config, expert_path, progress=say)
    except ExpertDataNotFound as e:
        raise SystemExit(
            f"train.py: {e} For a pipeline test without an expert, write random stand-in episodes: "
            f"python -m laifo_jax.rollout --env {args.env} --policy random --episodes "
            f"{config.num_expert_episodes} --episode-steps {config.episode_steps} --frame-size "
            f"{config.frame_size} --out {expert_path}")
    except (ExpertDataError, ValueError) as e:
        raise SystemExit(f"train.py: {e}")

    out_dir = args.out_dir or os.path.join("runs", f"{args.env}_{args.algo}_{time.strftime('%Y%m%d-%H%M%S')}")
    argv_used = sys.argv[1:] if argv is None else list(argv)
    command = " ".join(shlex.quote(a) for a in ["python", "train.py", *argv_used])
    try:
        log = loop.RunLog(out_dir, config, lane_info, command, overwrite=args.overwrite, expert_path=args.expert
                          or (None if algo == "rl" else expert_path), resume=args.resume is not None,
                          run_options=options)
    except FileExistsError as e:
        raise SystemExit(f"train.py: {e}")
    say(f"{args.algo} on {args.env}: {len(lane_info)} lane(s) {lane_info} on {num_devices} x "
        f"{jax.devices()[0].device_kind}; logging to {log.path}")
    best = [_saved_best(out_dir, lane) for lane in range(len(lane_info))]


    def save_policies(agents, frame, returns):
        # Latest and best-so-far policy of every lane, after every evaluation.
        for lane, info in enumerate(lane_info):
            ret = float(returns[lane].mean())
            names = ["latest"] + (["best"] if ret > best[lane] else [])
            best[lane] = max(best[lane], ret)
            for name in names:
                save_policy(os.path.join(out_dir, "policies", f"lane{lane}_{name}.npz"), agents,
                            trainer.obs_shape, lane=lane, lane_info=info, eval_return=ret, frames=frame)

    try:
        if algo == "bc":
            if args.resume or args.checkpoint_every:
                raise SystemExit("train.py: BC runs (1e4 offline steps) are not checkpointed; run them again.")
            _, history = bc.train(config, trainer, expert, jax.random.key(0), lane_info, log=log, progress=say,
                                  on_eval=save_policies)
            stopped = False
        else:
            _, history, stopped = loop.train(
                config, expert, jax.random.key(0), lane_info, log=log, progress=say, on_eval=save_policies,
                trainer=trainer, run_dir=out_dir, checkpoint_every=options["checkpoint_every"],
                resume=args.resume is not None, video_every=options["video_every"])
    except (FileNotFoundError, loop.RunComplete) as e:
        raise SystemExit(f"train.py: {e}")
    finally:
        log.close()
    if stopped:
        raise SystemExit(130)
    final = history[-1]["eval_return"]
    say(f"done: final eval return per lane {[round(float(r), 1) for r in final]}; metrics in {log.path}, "
        f"policies (laneK_latest.npz, laneK_best.npz) in "
        f"{os.path.join(out_dir, 'policies')}")


def _new_run(args, envs, jax, Config, sweepable, loop):
    """(config, lane_info, algo, observation, scale) of a fresh run from the flags."""
    from laifo_jax.config import RUN_ALGOS as ALGOS
    if args.env not in envs.TASKS:
        raise SystemExit(f"train.py: unknown --env {args.env!r}. Valid tasks: {', '.join(sorted(envs.TASKS))}.")
    if args.algo not in ALGOS:
        raise SystemExit(f"train.py: unknown --algo {args.algo!r}. Valid algorithms: {', '.join(ALGOS)}.")
    if args.num_seeds < 1:
        raise SystemExit(f"train.py: --num-seeds must be >= 1, got {args.num_seeds}.")
    sweep = parse_sweep(args.sweep, sweepable)
    on_cpu = jax.default_backend() == "cpu"
    scale = args.scale or ("small" if on_cpu else "paper")
    overrides = dict(SMALL_SCALE) if scale == "small" else {}
    for f in dataclasses.fields(Config):
        if f.name not in _OWN_FLAGS and getattr(args, f.name) is not None:
            overrides[f.name] = getattr(args, f.name)
    if args.frames is not None:
        overrides["num_train_frames"] = args.frames
    algo, observation = ALGOS[args.algo]
    make = Config.for_task if observation == "pixels" else Config.for_states
    try:
        config = make(args.env, algo=algo, **overrides)
    except ValueError as e:
        raise SystemExit(f"train.py: {e}")
    lane_info = loop.lanes(args.num_seeds, sweep)
    for info in lane_info:
        info["seed"] += args.seed
    return config, lane_info, algo, observation, scale


def _resumed_run(args, parser):
    """(config, lane_info, expert path, run options) of the run in --resume RUN_DIR, as it was
    started (a checkpoint keeps each device's worlds apart, so a run resumes on as many devices)."""
    import json

    from laifo_jax.config import Config

    changed = sorted(a.dest for a in parser._actions if a.dest not in ("help", "resume", "checkpoint_every", "video_every",
                                                                      "lane_updates", "quiet", "device")
                     and getattr(args, a.dest) != a.default)
    if changed:
        flags = ", ".join("--" + c.replace("_", "-") for c in changed)
        raise SystemExit(f"train.py: --resume takes the run's own settings; drop {flags}.")
    path = os.path.join(args.resume, "config.json")
    try:
        with open(path) as f:
            saved = json.load(f)
    except FileNotFoundError:
        raise SystemExit(f"train.py: --resume {args.resume!r}: no {path}; is it a train.py run directory?")
    options = {"num_devices": 1, "checkpoint_every": 0, "video_every": 0, "lane_updates": "vmap",
               **saved.get("run_options", {})}
    return Config.from_record(saved["config"]), saved["lanes"], saved.get("expert"), options


def _saved_best(out_dir: str, lane: int) -> float:
    """Eval return of the lane's best policy saved so far (-inf if none): resumed runs keep it."""
    from laifo_jax.policy import PolicyError, load_policy

    try:
        return float(load_policy(os.path.join(out_dir, "policies", f"lane{lane}_best.npz")).meta["eval_return"])
    except PolicyError:
        return -float("inf")


if __name__ == "__main__":
    import faulthandler
    import signal

    # `kill -USR1 PID` prints every thread's Python stack to stderr: where a detached run waits.
    faulthandler.register(signal.SIGUSR1)
    main()
