"""Hyperparameters of LAIfO / LAIL as one frozen, hashable dataclass.

Defaults are the paper's table (Appendix "LAIfO algorithm and hyperparameters") and the
reference code's Hydra configs (`config_folder/POMDP/config_lail.yaml`,
`agent/lail.yaml`, `task/{easy,medium,hard}.yaml`). `Config.for_task` applies the
per-task values of those task files. A `Config` is hashable, so it can live as a static
field of a jitted/vmapped pytree (see `agent.AgentState`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from laifo_jax.paper import EXPERT_RETURNS  # noqa: F401  (re-exported: Config users need it)

# What the discriminator sees: (z, z') for "laifo", (z, a) for "lail"; "rl" has no
# discriminator and learns from the task reward alone (the state-based expert, DrQ-v2);
# "bc" clones expert actions offline (laifo_jax/bc.py); "patchail" is PatchAIL-W, a patch
# discriminator on pixel pairs (laifo_jax/patchail.py).
ALGOS = ("laifo", "lail", "rl", "bc", "patchail")
NEEDS_EXPERT_ACTIONS = ("lail", "bc")

# The algorithm names of train.py's --algo -> (Config.algo, Config.observation).
RUN_ALGOS = {"laifo": ("laifo", "pixels"), "lail": ("lail", "pixels"),
             "dacfo": ("laifo", "states"), "dac": ("lail", "states"), "expert": ("rl", "states"),
             "drqv2": ("rl", "pixels"), "bc": ("bc", "pixels"), "bc_states": ("bc", "states"),
             "patchail": ("patchail", "pixels")}


def run_algo_name(algo: str, observation: str) -> str:
    """The --algo name of a (Config.algo, Config.observation) pair (the pair itself if none)."""
    return next((name for name, pair in RUN_ALGOS.items() if pair == (algo, observation)), algo)


OBSERVATIONS = ("pixels", "states")
CONV_DTYPES = ("float32", "bfloat16")
BC_OBJECTIVES = ("sample_mse", "nll")
PHYSICS = ("warp", "jax")  # envs.core.PHYSICS_IMPLS, repeated: Config imports neither JAX nor MuJoCo

# Per-task settings of the reference's task/*.yaml files: which std-schedule group a task
# belongs to (easy 100k, medium 500k, hard 2M steps) and the task-specific overrides.
_EASY = ("cartpole_balance", "cartpole_balance_sparse", "cartpole_swingup", "cup_catch",
         "finger_spin", "hopper_stand", "pendulum_swingup",
         "walker_stand", "walker_walk", "walker_run")
_MEDIUM = ("acrobot_swingup", "cartpole_swingup_sparse", "cheetah_run", "finger_turn_easy",
           "finger_turn_hard", "hopper_hop", "quadruped_walk", "quadruped_run",
           "reacher_easy", "reacher_hard", "reach_duplo")
_HARD = ("humanoid_stand", "humanoid_walk", "humanoid_run",
         "dog_stand", "dog_walk", "dog_trot", "dog_run")
_SCHEDULE_STEPS = {"easy": 100_000, "medium": 500_000, "hard": 2_000_000}

# Frame budgets of the paper (1M, 3M for the harder ones). Humanoid/dog are not in the
# paper's tables; their budget is the reference's hard.yaml (10.1M incl. seed frames).
_THREE_M = ("walker_run", "hopper_hop", "cheetah_run", "quadruped_walk", "quadruped_run")

TASKS = _EASY + _MEDIUM + _HARD


def task_settings(task_name: str) -> dict:
    """The per-task Config overrides of the reference's task files."""
    if task_name in _EASY:
        group = "easy"
    elif task_name in _MEDIUM:
        group = "medium"
    elif task_name in _HARD:
        group = "hard"
    else:
        raise ValueError(
            f"Config.for_task: unknown task {task_name!r}. Known tasks: {', '.join(TASKS)}. "
            "Build Config(...) directly for another task.")
    out = {"task_name": task_name, "stddev_duration": _SCHEDULE_STEPS[group]}
    domain = task_name.split("_", 1)[0]
    if domain == "walker":
        out.update(n_step=1, batch_size=512)
    if domain == "quadruped":
        out["camera"] = 2
    if group == "hard":
        out.update(lr=8e-5, feature_dim=100, num_train_frames=10_000_000)
    else:
        out["num_train_frames"] = 3_000_000 if task_name in _THREE_M else 1_000_000
    return out


@dataclass(frozen=True)
class Config:
    """All hyperparameters. Units: "frames" = env steps (action repeat 1)."""

    task_name: str = "cartpole_swingup"
    algo: str = "laifo"  # "laifo": D on (z, z') ; "lail": D on (z, a), needs expert actions; "rl"; "bc"; "patchail"
    observation: str = "pixels"  # "pixels": frame stacks + conv encoder; "states": z = state (DAC/DACfO)
    task_reward: bool = False  # RL+V-IfO: add the n-step task reward to the imitation reward ("rl": always)
    # MJX's implementation: "warp" (MuJoCo Warp, which renders) or "jax", for observation="states"
    # on a CPU, where Warp's kernels step these models 10-25x slower (Env.step, 4 worlds: walker
    # 275 vs 11 ms, hopper 101 vs 9.5 ms) and make state-based training (experts, DAC) physics-bound.
    physics: str = "warp"

    # networks
    feature_dim: int = 50
    hidden_dim: int = 1024
    # the encoder's (and PatchAIL's) convolutions compute in this dtype; parameters, the trunk
    # and the heads stay float32. "bfloat16" is not the paper's: a speed option (BENCHMARKS.md).
    conv_dtype: str = "float32"

    # optimisation (Adam, torch defaults betas (0.9, 0.999), eps 1e-8)
    lr: float = 1e-4  # actor, critic and encoder
    discriminator_lr: float = 4e-4
    critic_target_tau: float = 0.01
    actor_target_tau: float = 0.01  # algo="bc": Polyak rate of the target actor, which is the one that acts
    discount: float = 0.99
    n_step: int = 3
    batch_size: int = 256  # agent batch and expert batch each
    grad_penalty: float = 10.0  # lambda of the discriminator gradient penalty

    # exploration: std = linear(stddev_init -> stddev_final over stddev_duration frames)
    stddev_init: float = 1.0
    stddev_final: float = 0.1
    stddev_duration: int = 100_000
    stddev_clip: float = 0.3  # target-policy / actor-update noise clip c
    # False: after the uniform steps, collect with the actor's mean (the std then only perturbs
    # the critic's target and the actor's update), as the reference's expert trainer does
    # (train_expert.py acts with eval_mode=True)
    explore_noise: bool = True

    # loop schedule
    update_every: int = 2
    seed_frames: int = 4000  # no updates before
    num_expl_steps: int = 2000  # uniform random actions before
    num_train_frames: int = 1_000_000
    eval_every_frames: int = 10_000
    num_eval_episodes: int = 10
    num_worlds: int = 1  # envs per seed; each env step gives num_worlds frames
    bc_steps: int = 10_000  # algo="bc": offline gradient steps (paper: 1e4)
    # algo="bc": "sample_mse", the squared error of an action drawn from the actor (the reference's
    # BcAgent), or "nll", the negative log-likelihood of the expert's action under the actor's Gaussian
    bc_objective: str = "sample_mse"
    episode_steps: int = 1000  # dm_control's time limit (1000 control steps)

    # data
    replay_capacity: int = 1_000_000  # stored frames (slots), all worlds together
    num_expert_episodes: int = 100
    frame_stack: int = 3
    frame_size: int = 84
    camera: int = 0
    augment: bool = True  # random shifts of every stack an update sees: agent and expert, BC's expert stacks
    aug_pad: int = 4

    def __post_init__(self):
        def fail(name, want, fix):
            raise ValueError(f"Config.{name}={getattr(self, name)!r}: must be {want}; {fix}.")

        def is_int(v):
            return isinstance(v, int) and not isinstance(v, bool)

        def is_num(v):
            return isinstance(v, (int, float)) and not isinstance(v, bool)

        if self.algo not in ALGOS:
            fail("algo", f"one of {ALGOS}", "pass algo='laifo' (frames only) or algo='lail' (frames + actions)")
        if self.conv_dtype not in CONV_DTYPES:
            fail("conv_dtype", f"one of {CONV_DTYPES}", "pass conv_dtype='float32' (the paper's)")
        if self.bc_objective not in BC_OBJECTIVES:
            fail("bc_objective", f"one of {BC_OBJECTIVES}", "pass bc_objective='sample_mse' (the reference's)")
        if self.observation not in OBSERVATIONS:
            fail("observation", f"one of {OBSERVATIONS}", "pass observation='pixels' or 'states'")
        if self.physics not in PHYSICS:
            fail("physics", f"one of {PHYSICS}", "pass physics='warp'")
        if self.physics == "jax" and self.observation == "pixels":
            fail("physics", "'warp' with observation='pixels' (the renderer needs MuJoCo Warp's data)",
                 "pass physics='warp', or physics='jax' only for state-based algos (expert, dac, dacfo)")
        if not isinstance(self.task_name, str) or not self.task_name:
            fail("task_name", "a non-empty str like 'walker_walk'", "pass task_name=...")
        for name in ("task_reward", "augment", "explore_noise"):
            if not isinstance(getattr(self, name), bool):
                fail(name, "a bool", f"pass {name}=True or {name}=False")
        positive_ints = {
            "feature_dim": 50, "hidden_dim": 1024, "n_step": 3, "batch_size": 256,
            "stddev_duration": 100_000, "update_every": 2, "num_train_frames": 1_000_000,
            "eval_every_frames": 10_000, "num_eval_episodes": 10, "num_worlds": 1,
            "episode_steps": 1000, "replay_capacity": 1_000_000, "bc_steps": 10_000,
            "num_expert_episodes": 100, "frame_stack": 3, "frame_size": 84,
        }
        for name, default in positive_ints.items():
            v = getattr(self, name)
            if not is_int(v) or v < 1:
                fail(name, "an int >= 1", f"pass {name}={default} (the paper's value) or another positive int")
        for name, default in {"seed_frames": 4000, "num_expl_steps": 2000, "aug_pad": 4, "camera": 0}.items():
            v = getattr(self, name)
            if not is_int(v) or v < 0:
                fail(name, "an int >= 0", f"pass {name}={default} (the paper's value)")
        for name, default in {"lr": 1e-4, "discriminator_lr": 4e-4}.items():
            v = getattr(self, name)
            if not is_num(v) or not v > 0:
                fail(name, "a float > 0", f"pass {name}={default}")
        for name in ("critic_target_tau", "actor_target_tau"):
            if not is_num(getattr(self, name)) or not 0 < getattr(self, name) <= 1:
                fail(name, "in (0, 1]", f"pass {name}=0.01")
        if not is_num(self.discount) or not 0 < self.discount <= 1:
            fail("discount", "in (0, 1]", "pass discount=0.99")
        if not is_num(self.grad_penalty) or self.grad_penalty < 0:
            fail("grad_penalty", "a float >= 0 (0 disables the penalty)", "pass grad_penalty=10.0")
        for name, default in {"stddev_init": 1.0, "stddev_final": 0.1, "stddev_clip": 0.3}.items():
            v = getattr(self, name)
            if not is_num(v) or v < 0:
                fail(name, "a float >= 0", f"pass {name}={default}")
        w, ue = self.num_worlds, self.update_every
        if w % ue and ue % w:
            fail("num_worlds", f"a multiple or a divisor of update_every={ue} (so that updates "
                 "stay one per update_every frames)", f"pass num_worlds={ue * max(w // ue, 1)}")
        if self.observation == "states" and self.algo == "patchail":
            fail("algo", "'laifo', 'lail', 'rl' or 'bc' with observation='states' (PatchAIL's "
                 "discriminator sees pixel patches)", "pass observation='pixels'")
        if self.observation == "states" and (self.augment or self.frame_stack != 1):
            fail("observation", "'pixels' when augment=True or frame_stack > 1 (shifts and stacks are "
                 "for frames)", "pass augment=False and frame_stack=1 with observation='states'")
        if self.augment and self.aug_pad < 1:
            fail("aug_pad", "an int >= 1 when augment=True", "pass aug_pad=4, or augment=False")

    @classmethod
    def for_task(cls, task_name: str, **overrides) -> "Config":
        """Defaults + the reference's per-task values + `overrides` (which win).

        walker_*: n_step 1, batch 512. Std schedule over 100k frames (easy), 500k (medium:
        hopper_hop, quadruped_*, cheetah_run, ...), 2M (humanoid_*/dog_*, which also get
        lr 8e-5 and feature_dim 100). quadruped_*: camera 2.
        """
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ValueError(f"Config.for_task: unknown field(s) {unknown}; valid fields: {sorted(names)}.")
        kwargs = task_settings(task_name)
        kwargs.update(overrides)
        return cls(**kwargs)

    def replace(self, **changes) -> "Config":
        return dataclasses.replace(self, **changes)

    @property
    def obs_shape(self) -> tuple[int, int, int]:
        """(H, W, 3 * frame_stack) of the agent's uint8 NHWC observations (pixels only)."""
        if self.observation != "pixels":
            raise ValueError("Config.obs_shape is the pixel shape; with observation='states' the "
                             "shape is the env's (observation_size,).")
        return (self.frame_size, self.frame_size, 3 * self.frame_stack)

    @classmethod
    def for_states(cls, task_name: str, **overrides) -> "Config":
        """`for_task` on flat states: identity encoder, no augmentation, no stacking."""
        return cls.for_task(task_name, **{"observation": "states", "augment": False, "frame_stack": 1,
                                          **overrides})

    @classmethod
    def from_record(cls, recorded: dict) -> "Config":
        """The Config a run, checkpoint or policy file recorded, read as what it ran
        (`upgrade_config_dict`)."""
        return cls(**upgrade_config_dict(recorded))


def upgrade_config_dict(recorded: dict) -> dict:
    """A config as a run, checkpoint or policy file recorded it, in today's fields.

    A record without `actor_target_tau` is from before BC followed the reference's `BcAgent`
    (agents/bc.py of its LAIfO branch): BC then shifted its stacks only with `bc_augment`
    (absent: not at all), whatever `augment` said, acted with its online actor, which
    `actor_target_tau=1.0` is, and descended the "nll" objective. Other fields added since have
    the behaviour before them as their default and need nothing here.
    """
    config = dict(recorded)
    bc_augment = config.pop("bc_augment", False)
    if "actor_target_tau" not in config and config.get("algo") == "bc":
        config.update(augment=bool(bc_augment), actor_target_tau=1.0, bc_objective="nll")
    return config
