"""Experts: state-based DDPG policies shipped in the package, and expert videos from them.

As in the paper, an expert is DDPG on the fully observable states (our own DDPG: the
LAIfO update with an identity encoder and the task reward, `train.py --algo expert`).
For the humanoids, whose DDPG expert takes more GPU hours than a lease holds, PPO on
thousands of worlds (laifo_jax/ppo.py) saves policies in the same format.

    python train.py --env cheetah_run --algo expert --hidden-dim 256 --num-worlds 16
    python -m laifo_jax.ppo --env humanoid_walk --out-dir runs/humanoid_walk_ppo
    python -m laifo_jax.experts ship runs/cheetah_run_expert_...   # best policy -> package
    python -m laifo_jax.experts table                             # -> results/experts.md
    python -m laifo_jax.experts render cup_catch                  # expert videos, before the runs

`ship` takes the run's best policy (by its training evaluations), measures its return
over 100 mean-action episodes and stores it as `laifo_jax/expert_policies/TASK.npz`, with
how it was made (frames, training time, card, code version) in its metadata. It also
measures the same policy over 100 episodes of dm_control's own task (MuJoCo C in float64,
dm_control's reward and initial states): where the two returns agree, a shortfall against
the paper's expert is the policy's, not our port's. `measure` measures shipped experts
again, in both, after a change to the envs (their weights, and so the caches rendered
from them, stay the same).
When `train.py` needs expert videos that are not on disk, `ensure_expert_data` renders
them from the shipped expert through the same envs and renderer as the agent, and caches
them (atomically) where they were looked for. `render` does the same ahead of time, for runs
started side by side that should neither render the same file twice nor wait on each other
(a wall-clock comparison).
"""

from __future__ import annotations

import argparse
import csv
import datetime
import glob
import hashlib
import json
import os
import pathlib
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

import envs
from laifo_jax.config import EXPERT_RETURNS, Config, task_settings
from laifo_jax.expert_data import ExpertDataNotFound, save_expert_data
from laifo_jax.policy import load_policy

SHIPPED_DIR = pathlib.Path(__file__).with_name("expert_policies")
_RESULTS_MD = os.path.join("results", "experts.md")
_TARGET = 0.9  # an expert is "done" at >= 90% of the paper's expert return


def shipped_policy_path(task: str) -> pathlib.Path:
    return SHIPPED_DIR / f"{task}.npz"


def shipped_tasks() -> list[str]:
    return sorted(p.stem for p in SHIPPED_DIR.glob("*.npz"))


def _shipped_label(source: pathlib.Path) -> str:
    """What expert data rendered from a shipped expert records as its policy: the file's
    name and the digest of its weights, so that a cache made from another version of the
    policy can be told apart (and one made before its metadata grew, e.g. by `measure`,
    cannot)."""
    digest = hashlib.sha256()
    with np.load(source, allow_pickle=False) as z:
        for name in sorted(set(z.files) - {"meta"}):
            digest.update(name.encode() + np.ascontiguousarray(z[name]).tobytes())
    return f"shipped expert {source.name} (weights sha256 {digest.hexdigest()[:12]})"


def note_if_rendered_from_another_expert(made_by: str, path: str, task: str,
                                         progress: Callable[[str], None]) -> None:
    """Say so when expert data (its recorded policy `made_by`) was rendered from another
    version of `task`'s shipped expert than the package's."""
    source = shipped_policy_path(task)
    undigested = f"shipped expert {source.name}"  # the label before it carried a digest
    if not made_by.startswith(undigested) or not source.exists():
        return
    current = _shipped_label(source)
    if made_by != current:
        if made_by == undigested:
            made_by = f"a version of {made_by} that recorded no digest"
        progress(f"note: {path} was rendered from {made_by}, not from the package's {current} "
                 f"(return {load_policy(source).meta['expert_return_mean']:.1f}). The file is used as it is; "
                 "delete it to render the videos from the current expert.")


def ensure_expert_data(config: Config, path: str, progress: Callable[[str], None] = print) -> bool:
    """Render `config.num_expert_episodes` episodes of the shipped expert into `path` if no
    file is there (True if it rendered). Never touches an existing file."""
    from laifo_jax.rollout import rollout, saved_policy

    if os.path.exists(path):
        return False
    task = config.task_name
    source = shipped_policy_path(task)
    if not source.exists():
        raise ExpertDataNotFound(
            f"no expert data at {path!r}, and no shipped expert for {task!r} to render it from "
            f"(shipped: {', '.join(shipped_tasks()) or 'none'}). Train one: `python train.py --env {task} "
            f"--algo expert`, then `python -m laifo_jax.experts ship RUN_DIR`; or pass --expert PATH.")
    e, t = config.num_expert_episodes, config.episode_steps
    progress(f"rendering {e} expert episodes of {t} steps at {config.frame_size}x{config.frame_size} "
             f"from the shipped expert {source} into {path} (once; later runs reuse it)")
    data = rollout(task, saved_policy(source, task), e, jax.random.key(0), t, config.frame_size,
                   policy_name=_shipped_label(source), progress=progress)
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    save_expert_data(path, data)
    progress(f"wrote {path}: expert return {data.returns.mean():.1f} +- {data.returns.std():.1f}")
    return True


def _best_policy(run_dir: str):
    paths = sorted(glob.glob(os.path.join(run_dir, "policies", "lane*_best.npz")))
    if not paths:
        raise FileNotFoundError(f"{run_dir!r} has no policies/lane*_best.npz; is it a train.py run directory?")
    policies = [(load_policy(p), p) for p in paths]
    return max(policies, key=lambda pp: pp[0].meta["eval_return"])


def _elapsed_at(run_dir: str, lane: int, frame: int) -> Optional[float]:
    """Seconds from the start of training to the evaluation of `lane` at `frame`."""
    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        for row in csv.DictReader(f):
            if int(row["lane"]) == lane and int(row["frame"]) == frame:
                return float(row["elapsed_s"])
    return None


def dm_control_returns(task: str, policy, num_episodes: int, seed: int = 0,
                       episode_steps: Optional[int] = None) -> np.ndarray:
    """[num_episodes] returns of a state-based `policy` (its mean action) in dm_control's
    own env. The episodes step in lockstep so that the policy sees them as one batch."""
    from dm_control import suite
    from dm_control.rl import control

    suite_name = envs.make_task(task).suite
    worlds = [suite.load(*suite_name, task_kwargs={"random": seed + i}) for i in range(num_episodes)]
    steps = [w.reset() for w in worlds]
    returns = np.zeros(num_episodes)
    t = 0
    while not steps[0].last() and (episode_steps is None or t < episode_steps):
        t += 1
        # the flat observation our envs match (tests/test_parity.py)
        obs = np.stack([control.flatten_observation(s.observation)[control.FLAT_OBSERVATION_KEY] for s in steps])
        actions = np.asarray(policy(jnp.asarray(obs)), np.float64)
        steps = [w.step(a) for w, a in zip(worlds, actions)]
        returns += [s.reward for s in steps]
    return returns


def _dm_control_info(policy, episodes: int, ours: dict, progress: Callable[[str], None]) -> dict:
    """The metadata of `policy`'s return in dm_control (episodes as long as its config's),
    reported next to `ours`, its metadata of the return in our envs."""
    task = policy.config.task_name
    returns = dm_control_returns(task, policy, episodes, episode_steps=policy.config.episode_steps)
    info = {"dm_control_return_mean": float(returns.mean()), "dm_control_return_std": float(returns.std()),
            "dm_control_episodes": int(episodes)}
    progress(f"{task}: in dm_control {info['dm_control_return_mean']:.1f} +- {info['dm_control_return_std']:.1f} "
             f"over {episodes} episodes; in our envs {ours['expert_return_mean']:.1f} +- "
             f"{ours['expert_return_std']:.1f}")
    return info


def _our_return_info(policy, path, episodes: int, progress: Callable[[str], None]) -> dict:
    """The metadata of `policy`'s (saved at `path`) return over `episodes` mean-action
    episodes in our envs, in the physics it trained in; dm_control's own env measures it
    again in `_dm_control_info`."""
    from laifo_jax.provenance import code_version, cpu_identity, device_description, package_versions
    from laifo_jax.rollout import episode_returns, saved_policy

    cfg = policy.config
    returns = episode_returns(cfg.task_name, saved_policy(path, cfg.task_name), episodes, jax.random.key(12345),
                              cfg.episode_steps, progress=progress, physics_impl=cfg.physics)
    info = {"expert_return_mean": float(returns.mean()), "expert_return_std": float(returns.std()),
            "expert_episodes": int(episodes), "measured_on": device_description(),
            "measured_date": datetime.date.today().isoformat(),
            # what the returns depend on beyond the weights: a drift between two measurements
            # can then be told to be the code, a package or the CPU's rounding
            "measured_code_version": code_version(), "measured_packages": package_versions(),
            "measured_cpu": cpu_identity()}
    progress(f"{cfg.task_name}: expert return over {episodes} episodes {info['expert_return_mean']:.1f} +- "
             f"{info['expert_return_std']:.1f} (paper {EXPERT_RETURNS.get(cfg.task_name, float('nan')):.0f})")
    return info


def measure(path, episodes: int = 100, progress: Callable[[str], None] = print) -> dict:
    """Measure a shipped expert again, in our envs and in dm_control's own, into its
    metadata: after a change to the envs its recorded returns are stale."""
    policy = load_policy(path)
    info = _our_return_info(policy, path, episodes, progress)
    info.update(_dm_control_info(policy, episodes, info, progress))
    policy.save(path, **info)
    progress(f"wrote {path}")
    return info


def ship(run_dir: str, episodes: int = 100, out: Optional[str] = None, force: bool = False,
         progress: Callable[[str], None] = print) -> dict:
    """Measure the best policy of an expert run over `episodes` episodes and store it (by
    default as the package's shipped expert). Refuses to replace a better shipped expert
    unless `force`."""
    with open(os.path.join(run_dir, "config.json")) as f:
        run = json.load(f)
    cfg = Config.from_record(run["config"])
    if cfg.algo != "rl" or cfg.observation != "states":
        raise ValueError(f"{run_dir!r} is a {cfg.algo!r} run on {cfg.observation!r}; experts come from "
                         "`train.py --algo expert` runs (DDPG on states) or `python -m laifo_jax.ppo` runs.")
    policy, path = _best_policy(run_dir)
    task = cfg.task_name
    progress(f"{task}: best policy {path} (training eval {policy.meta['eval_return']:.1f} at frame "
             f"{policy.meta['frames']:,}); measuring {episodes} episodes")
    info = _our_return_info(policy, path, episodes, progress)
    out = out or str(shipped_policy_path(task))
    if os.path.exists(out) and not force:
        old = load_policy(out).meta.get("expert_return_mean", -np.inf)
        if old > info["expert_return_mean"]:
            raise FileExistsError(f"{out} holds a better expert ({old:.1f} > {info['expert_return_mean']:.1f}); "
                                  "pass force=True (--force) to replace it anyway.")
    info.update({
        "train_frames": int(policy.meta["frames"]),
        "train_seconds": _elapsed_at(run_dir, int(policy.meta["lane"]), int(policy.meta["frames"])),
        "train_device": run.get("device", "unknown"), "train_command": run.get("command", "unknown"),
        "shipped_date": datetime.date.today().isoformat(),
    })
    info.update(_dm_control_info(policy, episodes, info, progress))
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    policy.save(out, **info)
    progress(f"wrote {out}")
    return info


def trained_by(meta: dict) -> str:
    """How a shipped expert was trained, read from its recorded training command."""
    command = meta.get("train_command", "")
    if "laifo_jax.ppo" in command:
        return "PPO (`laifo_jax.ppo`)"
    if "train.py" in command:
        return "DDPG (`train.py --algo expert`)"
    return "unknown"


def table(policy_dir: pathlib.Path = SHIPPED_DIR) -> str:
    """Markdown table of the shipped experts against the paper's expert returns."""
    rows = ["| task | expert return (100 episodes, mean action) | same policy in dm_control | paper | % of paper | "
            "status | trained by | training frames | training time (min) | card | date |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    tasks = list(EXPERT_RETURNS) + sorted({p.stem for p in pathlib.Path(policy_dir).glob("*.npz")} - set(EXPERT_RETURNS))
    for task in tasks:
        path = pathlib.Path(policy_dir) / f"{task}.npz"
        paper = EXPERT_RETURNS.get(task)
        paper_s = f"{paper:.0f}" if paper else "-"
        if not path.exists():
            rows.append(f"| {task} | - | - | {paper_s} | - | not yet | - | - | - | - | - |")
            continue
        m = load_policy(path).meta
        mean = m["expert_return_mean"]
        pct = f"{100 * mean / paper:.0f}%" if paper else "-"
        status = ("no paper value" if not paper else "done" if mean >= _TARGET * paper else "short of 90%")
        minutes = "-" if m.get("train_seconds") is None else f"{m['train_seconds'] / 60:.1f}"
        dmc = (f"{m['dm_control_return_mean']:.1f} +- {m['dm_control_return_std']:.1f}"
               if "dm_control_return_mean" in m else "-")
        rows.append(f"| {task} | {mean:.1f} +- {m['expert_return_std']:.1f} | {dmc} | {paper_s} | {pct} | {status} | "
                    f"{trained_by(m)} | {m['train_frames']:,} | {minutes} | {m['train_device']} | {m['shipped_date']} |")
    return "\n".join(rows) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("ship", help="store a run's best policy as the task's shipped expert")
    s.add_argument("run_dir")
    s.add_argument("--episodes", type=int, default=100)
    s.add_argument("--out", default=None, help="default: laifo_jax/expert_policies/TASK.npz")
    s.add_argument("--force", action="store_true", help="replace a shipped expert even if it is better")
    c = sub.add_parser("measure", help="measure shipped experts again, in our envs and in dm_control's "
                                       "(into their metadata)")
    c.add_argument("tasks", nargs="*", metavar="TASK", help="default: every shipped expert")
    c.add_argument("--episodes", type=int, default=100)
    t = sub.add_parser("table", help="write the shipped experts' table (results/experts.md)")
    t.add_argument("--out", default=_RESULTS_MD)
    r = sub.add_parser("render", help="render the expert videos train.py reads by default "
                                      "(experts/TASK_100x1000_84px.npz) where they are missing")
    r.add_argument("tasks", nargs="+", metavar="TASK", choices=sorted(envs.TASKS))
    args = p.parse_args(argv)
    if args.command == "render":
        from laifo_jax.loop import default_expert_path

        for task in args.tasks:
            config = Config.for_task(task)
            path = default_expert_path(config)
            try:
                if not ensure_expert_data(config, path):
                    print(f"{path} is there already: kept as it is")
            except ExpertDataNotFound as e:
                raise SystemExit(f"experts render: {e}")
    elif args.command == "ship":
        try:
            ship(args.run_dir, args.episodes, args.out, args.force)
        except (FileNotFoundError, FileExistsError, ValueError) as e:
            raise SystemExit(f"experts ship: {e}")
    elif args.command == "measure":
        for task in args.tasks or shipped_tasks():
            if not shipped_policy_path(task).exists():
                raise SystemExit(f"experts measure: no shipped expert for {task!r}; shipped: "
                                 f"{', '.join(shipped_tasks())}.")
            measure(shipped_policy_path(task), args.episodes)
    else:
        from laifo_jax.atomic import write_text_atomic

        body = ("# Shipped experts\n\nGenerated by `python -m laifo_jax.experts table` from the metadata of "
                "`laifo_jax/expert_policies/*.npz`. Each expert acts on states; the \"trained by\" column "
                "says whether DDPG (`train.py --algo expert`) or PPO (`laifo_jax.ppo`, for the humanoids) made it. "
                "Its return is measured over 100 episodes of 1000 steps with the mean action, in our envs and "
                "in dm_control's own (MuJoCo C, float64, dm_control's initial states). \"done\" means "
                f"at least {_TARGET:.0%} of the paper's expert return, which it gives for none of the humanoids "
                "(\"no paper value\"). For scale: the reference repository "
                "trains its experts (`train_expert.py`: DDPG with two hidden layers of 1024, batch 1024, one "
                "update per step) for 1.1M steps on the 1M-frame tasks and 3.1M on the 3M-frame ones ("
                + ", ".join(t for t in EXPERT_RETURNS if task_settings(t)["num_train_frames"] == 3_000_000)
                + "); the training frames column says how far ours went.\n\n" + table())
        os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
        write_text_atomic(args.out, body)
        print(body)


if __name__ == "__main__":
    main()
