"""A trained policy on disk: the encoder and actor of one lane, for rollouts and shipping.

Format: a NumPy .npz (no pickles) with one array per parameter leaf, keyed
"encoder/..." and "actor/..." (flax's flattened paths), and `meta`, a JSON string:
task, algo, observation, obs_shape, action_dim, hidden_dim, feature_dim, frame_stack,
the final evaluation return and the frame count. Written atomically.
"""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
from flax import traverse_util

from laifo_jax.agent import AgentState
from laifo_jax.atomic import write_atomic
from laifo_jax.config import Config
from laifo_jax.networks import Networks
from laifo_jax.provenance import code_version

FORMAT_VERSION = 1


class PolicyError(ValueError):
    """The policy file is missing, unreadable or not in the expected format."""


def _lane(tree, lane):
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[lane] if lane is not None else np.asarray(x), tree)


def _write(path, encoder, actor, meta: dict) -> None:
    arrays = {}
    for name, tree in (("encoder", encoder), ("actor", actor)):
        flat = traverse_util.flatten_dict(tree, sep="/") if tree else {}
        arrays.update({f"{name}/{k}": np.asarray(v, np.float32) for k, v in flat.items()})
    arrays["meta"] = np.array(json.dumps(meta))
    write_atomic(path, lambda f: np.savez_compressed(f, **arrays))


def save_networks(path, config: Config, encoder, actor, obs_shape, action_dim: int, lane=None, **info) -> None:
    """Write one policy's encoder and actor parameters, made under `config` (a trainer other
    than the agent's, such as laifo_jax.ppo, saves through this)."""
    meta = {"format_version": FORMAT_VERSION, "config": dataclasses.asdict(config),
            "obs_shape": list(obs_shape), "action_dim": action_dim, "lane": lane,
            "code_version": code_version(), **info}
    _write(path, encoder, actor, meta)


def save_policy(path, state: AgentState, obs_shape, lane=None, **info) -> None:
    """Write the encoder and actor of `state` (of lane `lane` when it is vmapped)."""
    save_networks(path, state.config, _lane(state.encoder, lane), _lane(state.actor, lane), obs_shape,
                  state.action_dim, lane=lane, **info)


@dataclasses.dataclass
class Policy:
    """The mean action of a saved policy: `policy(obs)` for obs [N, *obs_shape]."""

    config: Config
    encoder: dict
    actor: dict
    obs_shape: tuple
    action_dim: int
    meta: dict

    def __post_init__(self):
        nets = Networks.from_config(self.config, self.action_dim)
        self._act = jax.jit(lambda enc, actor, obs: nets.actor.apply(actor, nets.encoder.apply(enc, obs)))

    def __call__(self, obs: jax.Array) -> jax.Array:
        if tuple(obs.shape[1:]) != tuple(self.obs_shape):
            raise ValueError(f"Policy of {self.meta['config']['task_name']}: observations must be "
                             f"[N, {', '.join(map(str, self.obs_shape))}], got {tuple(obs.shape)}.")
        return self._act(self.encoder, self.actor, obs)

    def save(self, path, **info) -> None:
        """Write this policy to `path` with `info` added to its metadata (atomically)."""
        _write(path, self.encoder, self.actor, {**self.meta, **info})


def load_policy(path, task: str | None = None) -> Policy:
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise PolicyError(f"policy file {path!r} does not exist; train one with "
                          "`python train.py --algo expert` or fix the path.")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("meta")))
    except (zipfile.BadZipFile, EOFError, ValueError, OSError, KeyError) as err:
        raise PolicyError(f"policy file {path!r} is corrupt or truncated ({type(err).__name__}: {err}); "
                          "delete it and save the policy again.") from err
    if meta.get("format_version") != FORMAT_VERSION:
        raise PolicyError(f"policy file {path!r}: format_version {meta.get('format_version')}, this code "
                          f"reads {FORMAT_VERSION}.")
    config = Config.from_record(meta["config"])
    if task is not None and config.task_name != task:
        raise PolicyError(f"policy file {path!r} is for task {config.task_name!r}, not {task!r}.")
    trees = {"encoder": {}, "actor": {}}
    for key, value in arrays.items():
        group, _, rest = key.partition("/")
        trees[group][rest] = jnp.asarray(value)
    unflat = {g: traverse_util.unflatten_dict(t, sep="/") if t else {} for g, t in trees.items()}
    return Policy(config=config, encoder=unflat["encoder"], actor=unflat["actor"],
                  obs_shape=tuple(meta["obs_shape"]), action_dim=int(meta["action_dim"]), meta=meta)
