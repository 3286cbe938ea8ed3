"""Results table and learning curves, regenerated from run directories.

    python -m laifo_jax.report results/

Every directory under `results/` holding a `metrics.csv` and `config.json` (as train.py
writes them) is a run. Lanes are grouped by task and algorithm (the `train.py --algo`
name, with "_no_gp" for a zero gradient penalty and "+reward" for the RL+V-IfO
objective), card and setting, over every run of that task and algorithm, so seeds may come
from several runs; lanes that differ in a hyperparameter (a sweep's values, two runs'
learning rates) are rows of their own, the setting column naming the values that differ
among that task and algorithm's runs on any card. A wall-clock depends on how a lane ran (the
lanes of its process, the other runs on its card meanwhile) where its return does not: rows pool
the returns of lanes that ran unlike, and give a wall-clock, and a curve, for each way they ran. Writes
`results/README.md` (final return mean +- std over lanes next to the paper's value, at the
frames reached of the paper's budget, return normalised by the expert, frames and wall-clock to
75% of the expert return, LAIfO's wall-clock to it over PatchAIL-W's, card,
date, and the values the row ran with that differ from the paper's protocol for its task;
how far each of the paper's pixel algorithms has run on each of its 13 tasks, and where not at all;
`results/gaps.md`, the hand-written account of gaps investigated, if there is one;
each run's exact commands below the table) and `results/plots/TASK.png` for the agents that
learn from pixels and `TASK_states.png` for those on states (return vs frames and vs wall-clock,
mean and min-max over lanes; BC, which trains offline, shows on the frames axis as a line at its
last evaluation).
"""

from __future__ import annotations

import argparse
import collections
import csv
import dataclasses
import datetime
import json
import os
from typing import Optional

import numpy as np

from laifo_jax.config import RUN_ALGOS, TASKS, Config, run_algo_name, upgrade_config_dict
from laifo_jax.paper import EXPERT_RETURNS, RESULTS, TABLE_OF, WALLCLOCK_RATIO_LAIFO_PATCHAIL

_THRESHOLD = 0.75  # the paper's wall-clock column: time to 75% of the expert's return
# Config fields that do not change what a lane learns: its seed, its budget (the frames column
# says how far each row got) and how it is evaluated. Lanes that differ only in these are seeds
# of one setting; a difference in any other field makes rows of their own.
_NOT_SETTINGS = frozenset({"seed", "num_train_frames", "bc_steps", "eval_every_frames", "num_eval_episodes"})
# A field an older run's config lacks was added since, with the behaviour before it as its default
# (physics "warp", conv_dtype "float32"): such a run is read as having the default.
_DEFAULTS = {f.name: f.default for f in dataclasses.fields(Config) if f.default is not dataclasses.MISSING}
# Fields left out of a row's departures from the paper: what the algo and card columns already say
# (observation, task reward, gradient penalty; the physics engine, MuJoCo C in the paper, MJX here
# either way), the run's identity, and _NOT_SETTINGS.
_NOT_DEPARTURES = _NOT_SETTINGS | {"task_name", "algo", "observation", "task_reward", "grad_penalty", "physics"}
# BC learns offline from the expert's (stack, action) pairs (laifo_jax/bc.py): only these shape
# what it learns; its replay, worlds and RL schedule are never read by its updates.
_READ_BY_BC = frozenset({"feature_dim", "hidden_dim", "conv_dtype", "lr", "batch_size", "augment", "aug_pad",
                         "actor_target_tau", "bc_objective", "stddev_clip", "frame_stack", "frame_size", "camera",
                         "num_expert_episodes", "episode_steps"})


@dataclasses.dataclass
class Lane:
    """One lane of one run: its evaluation curve."""

    run: str
    task: str
    algo: str
    frames: np.ndarray  # [evals]
    elapsed_s: np.ndarray  # [evals]
    returns: np.ndarray  # [evals]
    target_frames: int
    device: str
    started: str  # ISO time the run started (config.json), "" for a run that does not say
    hparams: dict  # the run's config with the lane's swept values, less _NOT_SETTINGS
    # How it ran, which its wall-clock depends on and its returns do not: the lanes of its process
    # (mapped one after another, each waits for the others' updates) and the algos of the other runs
    # that trained on the same card meanwhile (mark_company; None where a run does not say when it started).
    process_lanes: int
    beside: Optional[tuple] = None


def _is_bc(algo: str) -> bool:
    """Whether `algo` (a Config.algo or a train.py --algo name) is BC, on frames or on states:
    offline, its logged frames are gradient steps."""
    return RUN_ALGOS.get(algo, (algo,))[0] == "bc"


def _budget_field(algo: str) -> str:
    """The Config field that is a run's budget: BC logs gradient steps as frames."""
    return "bc_steps" if _is_bc(algo) else "num_train_frames"


def _paper_budget(task: str, algo: str) -> int:
    """The paper's budget for a task (the reference's per-task settings): frames, BC's gradient steps."""
    return getattr(Config.for_task(task), _budget_field(algo))


def algo_name(config: dict, lane: dict) -> str:
    """train.py's --algo name of a lane, from its run's config and its swept values."""
    name = run_algo_name(config["algo"], config.get("observation", "pixels"))
    if name in ("laifo", "lail", "dac", "dacfo"):
        if config.get("task_reward"):
            name += "+reward"
        if float(lane.get("grad_penalty", config.get("grad_penalty", 10.0))) == 0.0:
            name += "_no_gp"
    return name


def read_run(run_dir: str) -> list[Lane]:
    with open(os.path.join(run_dir, "config.json")) as f:
        run = json.load(f)
    config, lane_info = upgrade_config_dict(run["config"]), run["lanes"]
    rows = collections.defaultdict(list)
    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        for row in csv.DictReader(f):
            try:
                rows[int(row["lane"])].append((int(row["frame"]), float(row["elapsed_s"]), float(row["eval_return"])))
            except (KeyError, TypeError, ValueError):
                continue  # a row cut off by a killed run
    budget = _budget_field(config["algo"])
    # state experts come from DDPG (train.py --algo expert) or PPO (laifo_jax.ppo): a row each
    trainer = {"trainer": run.get("run_options", {}).get("trainer", "ddpg")} if (
        config["algo"] == "rl" and config.get("observation") == "states") else {}
    lanes = []
    for i, info in enumerate(lane_info):
        if not rows[i]:
            continue
        frames, elapsed, returns = (np.asarray(c) for c in zip(*sorted(rows[i])))
        lanes.append(Lane(run=run_dir, task=config["task_name"], algo=algo_name(config, info), frames=frames,
                          elapsed_s=elapsed, returns=returns, target_frames=int(config[budget]),
                          device=_devices(run), started=run.get("started", ""), process_lanes=len(lane_info),
                          hparams={k: v for k, v in {**_DEFAULTS, **config, **trainer, **info}.items()
                                   if k not in _NOT_SETTINGS}))
    return lanes


def _devices(run: dict) -> str:
    """The card a run started on, then each other card it was resumed on ("A + B")."""
    devices = [run.get("device", "unknown")] + [r["device"] for r in run.get("resumes", []) if "device" in r]
    return " + ".join(dict.fromkeys(devices))


def _span(lane: Lane) -> tuple[float, float]:
    """(start, end) of a lane's training, in seconds: its run's start plus its last evaluation's elapsed
    time. A resumed run counts from its first start, its elapsed time without the gaps between leases."""
    start = datetime.datetime.fromisoformat(lane.started).timestamp()
    return start, start + lane.elapsed_s[-1]


def mark_company(lanes: list[Lane]) -> list[Lane]:
    """The lanes with `beside` filled in: the algos of the other runs on the same card whose training
    overlapped their run's. A session holds one machine at a time, so runs on one card that overlap in
    time shared it, and slowed each other."""
    runs = collections.defaultdict(list)
    for lane in lanes:
        if lane.started:
            runs[lane.run].append(lane)
    spans = {run: (min(_span(lane)[0] for lane in group), max(_span(lane)[1] for lane in group))
             for run, group in runs.items()}
    beside = {run: tuple(sorted({lane.algo for other, others in runs.items()
                                 if other != run and others[0].device == group[0].device
                                 and spans[other][0] < spans[run][1] and spans[run][0] < spans[other][1]
                                 for lane in others}))
              for run, group in runs.items()}
    return [dataclasses.replace(lane, beside=beside[lane.run]) if lane.run in beside else lane for lane in lanes]


def how_it_ran(lane: Lane, counterpart: str = "") -> tuple:
    """(lanes in its process, the other algos on its card, whether `counterpart` was one of them): lanes
    alike in this had their wall-clocks measured alike. `counterpart` is left out of the others."""
    if lane.beside is None:
        return lane.process_lanes, None, False
    return lane.process_lanes, tuple(a for a in lane.beside if a != counterpart), counterpart in lane.beside


def _lanes_a_process(n: int) -> str:
    return f"{n} lane{'s' if n > 1 else ''} a process"


def _ran_label(key: tuple) -> str:
    n, others, _ = key
    company = "the card's other runs unknown" if others is None else (
        f"beside {', '.join(others)}" if others else "alone")
    return f"{_lanes_a_process(n)}, {company}"


def by_how_it_ran(lanes: list[Lane]) -> list[tuple[str, list[Lane]]]:
    """[(label, lanes)] split by how_it_ran, the label naming it; [("", lanes)] where all ran alike."""
    kinds = collections.defaultdict(list)
    for lane in lanes:
        kinds[how_it_ran(lane)].append(lane)
    if len(kinds) == 1:
        return [("", lanes)]
    return sorted(((_ran_label(key), group) for key, group in kinds.items()), key=lambda kind: kind[0])


def run_line(run_dir: str, root: str) -> str:
    """A run's entry in the README: its folder and the exact commands that made it (a resumed
    run's command.txt has a line per resume), so a departure from the paper's protocol (a
    smaller network, fewer evaluation episodes) shows."""
    name = f"`{os.path.relpath(run_dir, root)}`"
    try:
        with open(os.path.join(run_dir, "command.txt")) as f:
            commands = [line.strip() for line in f if line.strip()]
    except FileNotFoundError:
        return f"- {name}"
    return f"- {name}: " + "; ".join(f"`{c}`" for c in commands)


def find_runs(root: str) -> list[str]:
    return sorted(d for d, _, files in os.walk(root) if "metrics.csv" in files and "config.json" in files)


def expert_return(task: str) -> Optional[float]:
    """Our shipped expert's measured return if there is one, else the paper's."""
    from laifo_jax.experts import shipped_policy_path

    path = shipped_policy_path(task)
    if path.exists():
        from laifo_jax.policy import load_policy

        return float(load_policy(path).meta["expert_return_mean"])
    return EXPERT_RETURNS.get(task)


def _reached(lanes: list[Lane], target: float):
    """(mean frames, mean seconds, count) of the first evaluation at >= target, over the lanes
    that got there; None if none did."""
    firsts = [np.nonzero(lane.returns >= target)[0] for lane in lanes]
    done = [(lane.frames[hit[0]], lane.elapsed_s[hit[0]]) for lane, hit in zip(lanes, firsts) if hit.size]
    if not done:
        return None
    return np.mean([h[0] for h in done]), np.mean([h[1] for h in done]), len(done)


def _value(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def grouped(lanes: list[Lane], key, split=lambda lane: ()) -> dict[tuple, list[Lane]]:
    """Lanes pooled as seeds: {(*key(lane), *split(lane), setting): lanes}. Within one key, the
    hyperparameters whose values differ between its lanes split it further, and `setting` names a
    row's values of them ("lr=0.0003"; "" where nothing differs); `split` (the card) makes rows of
    their own without narrowing what counts as differing. Fields only some lanes have do not split,
    nor do fields BC never reads (its replay, worlds, RL schedule: `_READ_BY_BC`)."""
    by_key = collections.defaultdict(list)
    for lane in lanes:
        by_key[key(lane)].append(lane)
    out = collections.defaultdict(list)
    for k, group in by_key.items():
        shared = set.intersection(*(set(lane.hparams) for lane in group))
        if all(_is_bc(lane.algo) for lane in group):
            shared &= _READ_BY_BC
        varied = sorted(f for f in shared if len({json.dumps(lane.hparams[f]) for lane in group}) > 1)
        for lane in group:
            out[(*k, *split(lane), ", ".join(f"{f}={_value(lane.hparams[f])}" for f in varied))].append(lane)
    return dict(out)


def departures(group: list[Lane]) -> str:
    """The values a row's lanes all ran with that the paper's protocol for the task does not
    (`Config.for_task`/`for_states`: REFERENCE.md's values), as "hidden_dim 256 (paper 1024)";
    "-" where there are none. Experts: "n/a", the paper gives no protocol for them beyond the
    reference's own trainer (results/experts.md)."""
    if group[0].algo == "expert":
        return "n/a"
    if group[0].task not in TASKS:  # a task the paper does not have
        return "-"
    # grouped() made a row of lanes that agree on every field (BC: every field it reads): the first lane speaks for all
    first = group[0].hparams
    make = Config.for_states if first["observation"] == "states" else Config.for_task
    paper = dataclasses.asdict(make(group[0].task, **{f: first[f] for f in ("algo", "task_reward", "grad_penalty", "physics")}))
    fields = _READ_BY_BC if _is_bc(group[0].algo) else set(paper) - _NOT_DEPARTURES
    out = [f"{f} {_value(first[f])} (paper {_value(paper[f])})" for f in sorted(fields) if first[f] != paper[f]]
    return ", ".join(out) or "-"


def _fmt(x: float) -> str:
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.1f}"


def row_groups(lanes: list[Lane]) -> dict[tuple, list[Lane]]:
    """The table's rows, {(task, algo, card, setting): lanes}: lanes of different cards are rows
    of their own, since their wall-clocks differ."""
    return grouped(lanes, lambda lane: (lane.task, lane.algo), lambda lane: (lane.device,))


def table(groups: dict[tuple, list[Lane]]) -> str:
    order = {t: i for i, t in enumerate(EXPERT_RETURNS)}
    lines = ["| task | algo | setting | lanes | frames | final return | paper | paper table | vs paper (paper stds) | "
             "normalised | to 75% of expert: frames | wall-clock (min) | card | date | not as in the paper |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (task, algo, device, setting), group in sorted(groups.items(),
                                                       key=lambda kv: (order.get(kv[0][0], 99), kv[0])):
        final = np.array([lane.returns[-1] for lane in group])
        last = sorted({int(lane.frames[-1]) for lane in group})
        base = algo.replace("+reward", "")
        paper = RESULTS.get(base, {}).get(task) if "+reward" not in algo else None
        target = max(lane.target_frames for lane in group)
        if paper:  # compared with the paper at the paper's budget, whatever --frames the run was given
            target = max(target, _paper_budget(task, algo))
        # lanes stopped at different frames (separate runs cut short): say so, not just the least
        frames = (f"{last[0]:,}" if len(last) == 1 else f"{last[0]:,}-{last[-1]:,}") + (
            "" if last[0] >= target else f" of {target:,} (cut short)")
        if _is_bc(algo):
            frames += " gradient steps"
        paper_s = f"{_fmt(paper[0])} +- {_fmt(paper[1])}" if paper else "-"
        gap = f"{(final.mean() - paper[0]) / paper[1]:+.1f}" if paper and paper[1] > 0 else "-"
        # an imitator against the expert it imitates; an expert against the paper's
        expert = EXPERT_RETURNS.get(task) if algo == "expert" else expert_return(task)
        norm = f"{final.mean() / expert:.2f}" if expert else "-"
        reached = _reached(group, _THRESHOLD * expert) if expert else None
        if reached:
            f75 = f"{reached[0]:,.0f} ({reached[2]}/{len(group)} lanes)"
            # lanes that ran unlike (alone or beside other runs, one lane a process or several) ran at
            # unlike paces: a wall-clock each, not their mean
            t75 = "; ".join(f"{r[1] / 60:.1f}" + (f" ({label}: {r[2]}/{len(kind)} lanes)" if label else "")
                            for label, kind in by_how_it_ran(group) if (r := _reached(kind, _THRESHOLD * expert)))
        else:
            f75, t75 = ("not reached" if expert else "-"), "-"
        dates = ", ".join(sorted({lane.started[:10] for lane in group if lane.started}))
        lines.append(f"| {task} | {algo} | {setting or '-'} | {len(group)} | {frames} | {_fmt(final.mean())} +- {_fmt(final.std())} | "
                     f"{paper_s} | {TABLE_OF.get(base, '-') if paper else '-'} | {gap} | {norm} | {f75} | {t75} | "
                     f"{device} | {dates} | {departures(group)} |")
    return "\n".join(lines) + "\n"


def _curve(lanes: list[Lane], x: str):
    """Mean and min-max of the lanes' returns on a common x grid (the shortest lane's)."""
    n = min(len(lane.returns) for lane in lanes)
    xs = np.mean([getattr(lane, x)[:n] for lane in lanes], axis=0)
    ys = np.stack([lane.returns[:n] for lane in lanes])
    return xs, ys.mean(0), ys.min(0), ys.max(0)


def _tails(lanes: list[Lane], x: str):
    """Each lane's curve past the common grid: runs cut short at different frames still show all they reached."""
    n = min(len(lane.returns) for lane in lanes)
    return [(getattr(lane, x)[n - 1:], lane.returns[n - 1:]) for lane in lanes if len(lane.returns) > n]


# One figure per task and observation, so that the pixel agents' curves (the paper's table_V-IfO and
# table_V-IL, over a few hundred thousand frames on a GPU) are not squeezed under the state-based
# ones' (experts and table_IL-IfO, 1M frames over hours on a CPU): title and file-name suffix.
_PLOT_OF = {"pixels": ("from pixels", ""), "states": ("from states", "_states")}


def _legend_below(fig, handles, labels) -> float:
    """The legend below the plots, not over them (a task with many rows has a legend taller than an
    axis): in two columns where they fit the figure's width, else in one, the figure widened to it if
    a label is wider still; the figure grows by the legend's height, which is returned (inches)."""
    width, height = fig.get_size_inches()
    for ncol in (2, 1):
        legend_in = 0.2 * -(-len(labels) // ncol)  # inches: 0.2 per row
        fig.set_size_inches(width, height + legend_in)
        legend = fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=8, frameon=False)
        legend_width = legend.get_window_extent(fig.canvas.get_renderer()).width / fig.dpi
        if legend_width <= width or ncol == 1:
            break
        legend.remove()
    if legend_width > width:  # the legend stays centred below: only the figure's width changes
        fig.set_size_inches(legend_width + 0.2, height + legend_in)
    return legend_in


def plot(lanes: list[Lane], out_dir: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out_dir, exist_ok=True)
    paths = []
    by_figure = collections.defaultdict(list)
    for lane in lanes:
        by_figure[lane.task, lane.hparams["observation"]].append(lane)
    for (task, observation), task_lanes in sorted(by_figure.items()):
        fig, axes = plt.subplots(1, 2, figsize=(11, 4))
        groups = grouped(task_lanes, lambda lane: (lane.algo,), lambda lane: (lane.device,))
        # lanes that ran unlike (alone or beside other runs, one lane a process or several) have a curve
        # each: their wall-clocks are not of one pace
        rows = [(key, ran, lanes_ran) for key, group in groups.items() for ran, lanes_ran in by_how_it_ran(group)]
        for (algo, device, setting), ran, group in sorted(rows, key=lambda row: row[:2]):
            label = (f"{algo}{f' {setting}' if setting else ''}, {device.split(',')[0]}{f', {ran}' if ran else ''} "
                     f"({len(group)} lane{'s' if len(group) > 1 else ''})")
            xs, mean, lo, hi = _curve(group, "elapsed_s")
            line, = axes[1].plot(xs / 60.0, mean, label=label)
            axes[1].fill_between(xs / 60.0, lo, hi, color=line.get_color(), alpha=0.2)
            for tail_x, tail_y in _tails(group, "elapsed_s"):
                axes[1].plot(tail_x / 60.0, tail_y, color=line.get_color(), lw=0.8, alpha=0.6)
            if _is_bc(algo):  # offline: its x is gradient steps, not frames, so only its last return shows
                axes[0].axhline(mean[-1], color=line.get_color(), ls="-.", lw=1.5,
                                label=f"{label}: last eval, offline (no env frames)")
                continue
            xs, mean, lo, hi = _curve(group, "frames")
            axes[0].plot(xs, mean, color=line.get_color(), label=label)
            axes[0].fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2)
            for tail_x, tail_y in _tails(group, "frames"):
                axes[0].plot(tail_x, tail_y, color=line.get_color(), lw=0.8, alpha=0.6)
        expert = expert_return(task)
        # GPU runs take minutes and CPU runs hours: on a log axis both can be read
        axes[1].set_xscale("log")
        # 1, 2 and 5 of each decade, in plain numbers: matplotlib's own labels of a range
        # under two decades (a GPU run of minutes) crowd into one another
        axes[1].xaxis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
        axes[1].xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x:g}"))
        axes[1].xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        if any(not _is_bc(algo) for algo, _, _ in groups):  # 150k, not 150000 run into its neighbours
            axes[0].xaxis.set_major_formatter(matplotlib.ticker.EngFormatter(sep=""))
        else:  # BC alone: it has no env frames to draw
            axes[0].set_xticks([])
        for ax, xlabel in zip(axes, ("frames", "wall-clock (min, log scale)")):
            if expert:
                ax.axhline(expert, color="k", ls="--", lw=1, label="expert")
                ax.axhline(_THRESHOLD * expert, color="k", ls=":", lw=1, label="75% of expert")
            ax.set_xlabel(xlabel)
            ax.set_ylabel("eval return (mean, min-max over lanes;\nthin: a lane past the others)")
            ax.grid(alpha=0.3)
        bottom, top = zip(*(ax.get_ylim() for ax in axes))
        for ax in axes:  # one return scale for both
            ax.set_ylim(min(bottom), max(top))
        legend_in = _legend_below(fig, *axes[0].get_legend_handles_labels())
        fig.suptitle(f"{task}, {_PLOT_OF[observation][0]}")
        fig.tight_layout(rect=(0, legend_in / fig.get_figheight() + 0.01, 1, 1))
        path = os.path.join(out_dir, f"{task}{_PLOT_OF[observation][1]}.png")
        fig.savefig(path + ".tmp.png", dpi=100)
        os.replace(path + ".tmp.png", path)
        plt.close(fig)
        paths.append(path)
    # a figure whose runs are gone (or an older name of one) must not outlive them; only names this
    # function writes are removed, nothing else in out_dir
    owned = {f"{task}{suffix}.png" for task in TASKS for _, suffix in _PLOT_OF.values()}
    for name in sorted((set(os.listdir(out_dir)) & owned) - {os.path.basename(p) for p in paths}):
        os.remove(os.path.join(out_dir, name))
    return paths


GAPS_FILE = "gaps.md"


def _ran_alike(key: tuple) -> str:
    """How a LAIfO and a PatchAIL-W lane that ran alike (the same how_it_ran, each leaving the other out) ran."""
    n, others, together = key
    if others is None:
        return f"{_lanes_a_process(n)}, the card's other runs unknown"
    also = ", ".join(others)
    company = (f"side by side{f' and beside {also}' if also else ''}" if together
               else f"each beside {also}" if also else "each alone")
    return f"{company}, {_lanes_a_process(n)}"


def _paired_ways(laifo: list[Lane], patchail: list[Lane]) -> list[tuple[str, list[Lane], list[Lane]]]:
    """[(how they ran, LAIfO's lanes, PatchAIL-W's lanes)]: each side split by how_it_ran (its company
    leaving the other algo out), paired where both ran alike, a wall-clock ratio being a ratio of
    paces only between lanes that ran alike (each alone or side by side, as many lanes a process);
    where no way of one matches a way of the other, every pair, each side's way named."""
    mine, theirs = collections.defaultdict(list), collections.defaultdict(list)
    for lane in laifo:
        mine[how_it_ran(lane, "patchail")].append(lane)
    for lane in patchail:
        theirs[how_it_ran(lane, "laifo")].append(lane)
    alike = [(_ran_alike(key), mine[key], theirs[key]) for key in mine if key in theirs]
    return alike or [(f"LAIfO: {_ran_label(how_it_ran(mine[a][0]))}; PatchAIL-W: {_ran_label(how_it_ran(theirs[b][0]))}",
                      mine[a], theirs[b]) for a in mine for b in theirs]


def wallclock_ratios(groups: dict[tuple, list[Lane]]) -> list[str]:
    """table_V-IfO's last column on our runs: LAIfO's wall-clock to 75% of the expert's return over
    PatchAIL-W's, per task and card where both ran (each side averaged over its lanes that got
    there, as in the table), between lanes that ran alike (_paired_ways). Where only one got there,
    the other's time is more than its run's length, and the ratio is given as a bound. Where a task
    has several settings of either on one card, only the pairs that ran alike (the same departures
    from the paper) are compared; a task whose runs on the card never ran alike keeps every pair, its
    last column saying how they differ. `groups`: the table's rows."""
    lines = ["## Wall-clock to 75% of the expert: LAIfO / PatchAIL-W", "",
             "table_V-IfO's last column, measured on our runs of both on the same card, either side by side "
             "(`bash results/run.sh ratio TASK` starts the two together, once the expert videos are rendered: each "
             "slows the other) or each alone on the card (`bash results/run.sh alone TASK laifo patchail`, one "
             "after the other), with as many lanes in each process (mapped lanes wait for each other's updates). "
             "Lanes that ran otherwise (beside other runs, more lanes a process) are left out of a ratio that "
             "has lanes which ran alike.", "",
             "| task | card | ran | LAIfO: setting, lanes there, min | PatchAIL-W: setting, lanes there, min | ratio "
             "| paper | not as in the paper |",
             "|---|---|---|---|---|---|---|---|"]
    pairs = [(k, group, o[3], other) for k, group in sorted(groups.items()) if k[1] == "laifo"
             for o, other in sorted(groups.items()) if o[:3] == (k[0], "patchail", k[2])]
    # a ratio of runs that ran unlike each other (1 world against 2, say) is not the table's measure
    alike = {(k[0], k[2]) for k, laifo, _, patchail in pairs if departures(laifo) == departures(patchail)}
    pairs = [p for p in pairs if (p[0][0], p[0][2]) not in alike or departures(p[1]) == departures(p[3])]
    for (task, _, device, setting), laifo_row, patchail_setting, patchail_row in pairs:
        expert = expert_return(task)
        # the settings' names are within each algorithm's runs; what both ran unlike the paper is what compares them
        departed = [departures(g) for g in (laifo_row, patchail_row)]
        departed = departed[0] if departed[0] == departed[1] else f"LAIfO: {departed[0]}; PatchAIL-W: {departed[1]}"
        paper = WALLCLOCK_RATIO_LAIFO_PATCHAIL.get(task)
        for ran, laifo, patchail in _paired_ways(laifo_row, patchail_row):
            mine, theirs = (_reached(g, _THRESHOLD * expert) if expert else None for g in (laifo, patchail))
            cells = [f"{label or '-'}, {r[2] if r else 0}/{len(g)}, " + (f"{r[1] / 60:.1f}" if r else "not reached")
                     for r, g, label in ((mine, laifo, setting), (theirs, patchail, patchail_setting))]
            # a side that never got there took longer than its run: the ratio is bounded by that length
            if mine and theirs:
                ratio = f"{mine[1] / theirs[1]:.2f}"
            elif mine:
                ratio = f"< {mine[1] / max(lane.elapsed_s[-1] for lane in patchail):.2f}"
            elif theirs:
                ratio = f"> {max(lane.elapsed_s[-1] for lane in laifo) / theirs[1]:.2f}"
            else:
                ratio = "-"
            lines.append(f"| {task} | {device} | {ran} | {cells[0]} | {cells[1]} | {ratio} "
                         f"| {'NA' if paper is None else paper} | {departed} |")
    if not pairs:
        lines.append("| no task has runs of both on one card yet | | | | | | | |")
    return lines + [""]


# The paper's algorithms from pixels (table_V-IfO and table_V-IL), as the coverage section names them.
_PIXEL_ALGOS = {"laifo": "LAIfO", "lail": "LAIL", "patchail": "PatchAIL-W", "bc": "BC"}


def coverage(lanes: list[Lane]) -> list[str]:
    """How far each of the paper's pixel algorithms has got on each of its 13 tasks: per task run, its
    lanes (every card and setting) and the furthest evaluation any reached, of the paper's budget; then
    the tasks not run. The table has no row for what never ran."""
    lines = ["## Coverage of the paper's pixel tables", "",
             "Per algorithm of table_V-IfO and table_V-IL, the paper's tasks it has run on (lanes of every card "
             "and setting; the furthest evaluation any reached, of the paper's budget: frames, BC's gradient "
             "steps) and those it has not.", ""]
    by_algo = {algo: {task: [lane for lane in lanes if lane.task == task and lane.algo == algo]
                      for task in EXPERT_RETURNS} for algo in _PIXEL_ALGOS}
    for algo, name in _PIXEL_ALGOS.items():
        ran, missing, whole = [], [], 0
        for task, mine in by_algo[algo].items():
            if not mine:
                missing.append(task)
                continue
            budget = _paper_budget(task, algo)
            reached = [int(lane.frames[-1]) for lane in mine]
            whole += sum(r >= budget for r in reached)
            ran.append(f"{task} {len(reached)} lane{'s' * (len(reached) != 1)} to {max(reached):,} of {budget:,}")
        lines.append(f"- **{name}**: {len(ran)} of {len(EXPERT_RETURNS)} tasks, {whole} lane{'s' * (whole != 1)} "
                     f"at the paper's budget" + (f": {'; '.join(ran)}" if ran else "")
                     + (f". Not run: {', '.join(missing)}." if missing else "."))
    both = [task for task in EXPERT_RETURNS if by_algo["laifo"][task] and by_algo["lail"][task]]
    return lines + ["", f"LAIfO and LAIL have both run on {len(both)} of the paper's {len(EXPERT_RETURNS)} tasks"
                    + (f" ({', '.join(both)})." if both else "."), ""]


def gaps_section(root: str) -> list[str]:
    """`root/gaps.md`, written by hand, as its own section: what was investigated where a row
    is far from the paper. Prose only; the figures it quotes come from the runs' CSVs above."""
    path = os.path.join(root, GAPS_FILE)
    if not os.path.exists(path):
        return []
    with open(path) as f:
        text = f.read().strip()
    return ["## Gaps investigated", "", f"From `{GAPS_FILE}` (written by hand, not generated).", "", text, ""]


def build(root: str) -> str:
    """Rebuild `root/README.md` and `root/plots/*.png` from the runs under `root`."""
    from laifo_jax.atomic import write_text_atomic

    runs = find_runs(root)
    if not runs:
        raise FileNotFoundError(f"no runs under {root!r}: expected directories with metrics.csv and "
                                "config.json, as train.py writes them.")
    lanes = mark_company([lane for run in runs for lane in read_run(run)])
    plots = plot(lanes, os.path.join(root, "plots"))
    table_rows = row_groups(lanes)
    body = "\n".join([
        "# Results", "",
        "Generated by `python -m laifo_jax.report " + root + "` from the runs below; do not edit by hand.",
        "Final return: the last evaluation (the run's evaluation episodes, 10 in the paper's protocol, mean action) of each lane, mean +- std over lanes; lanes run on different cards are rows of their own, and so are lanes that differ in a hyperparameter (setting: the values that differ, a sweep's or two runs'; the commands are below).",
        "vs paper: (our final mean - the paper's mean) / the paper's std over its 6 seeds; within +-1 is within one paper std; read it with the last column: the values a row ran with that differ from the paper's protocol for its task (REFERENCE.md). A run cut short is compared at the frames it reached; lanes that stopped at different frames show the range, each at its own last evaluation.",
        "Normalised: final mean / the expert's return (our shipped expert's measured return where one "
        "exists, else the paper's; expert rows: the paper's expert return). 75% columns: first evaluation at >= 75% of that return, averaged over "
        "the lanes that got there; wall-clock counts from the start of training, evaluations included, and where "
        "a row's lanes ran unlike (alone on the card or beside other runs, one lane a process or several mapped "
        "one after another) it gives one for each way they ran.", "",
        table(table_rows),
        *wallclock_ratios(table_rows),
        *coverage(lanes),
        *gaps_section(root),
        "## Learning curves", "",
        *[f"![{os.path.basename(p)[:-4]}](plots/{os.path.basename(p)})" for p in plots], "",
        "## Runs", "",
        *[run_line(r, root) for r in runs], ""])
    write_text_atomic(os.path.join(root, "README.md"), body)
    return body


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("root", nargs="?", default="results")
    args = p.parse_args(argv)
    try:
        print(build(args.root))
    except FileNotFoundError as e:
        raise SystemExit(f"report: {e}")


if __name__ == "__main__":
    main()
