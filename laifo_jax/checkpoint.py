"""Checkpoints of the whole training state, for exact resume (Orbax).

A checkpoint is everything `loop.train` needs to go on as if never stopped: every lane's
parameters, optimiser states and swept values, the replay buffers (so a resumed run
samples the same transitions), the env worlds' physics state, the running episode
returns, the frame counter and every random key, including the evaluation key. It is
written at an evaluation point, so resuming replays the same chunks. A pixel replay is
kept as the joint positions of its frames, which the resumed run renders again
(`loop.Trainer.for_checkpoint`): at the paper's sizes a lane's checkpoint is 0.1-0.3 GB
(the agent's 0.09 GB, then actions and positions by the task) instead of 21 GB for a 1M-slot
replay's frames, small enough to carry a run from one lent machine to the next.

Arrays are named by their path in the state (`train.agent.encoder...`), so a restore
names what is missing or extra. Checkpoints of versions before 2026-12-20 numbered their
arrays instead; those resume only with the code version that wrote them.

Layout: RUN_DIR/checkpoints/frame_000010000/ (an Orbax PyTree checkpoint). Orbax writes
into a temporary directory and renames it when complete, so a killed write never leaves
a checkpoint that looks whole; the newest `keep` are kept. `restore_latest` takes the
newest that loads and warns about any newer one that does not.
"""

from __future__ import annotations

import os
import re
import shutil
import warnings
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

_NAME = re.compile(r"^frame_(\d{12})$")


def _is_key(x) -> bool:
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _named_leaves(tree) -> list[tuple[str, Any]]:
    """(name, leaf) in tree order, a leaf named by its path: `train.replay.qpos`."""
    return [(jax.tree_util.keystr(path, simple=True, separator="."), x)
            for path, x in jax.tree_util.tree_flatten_with_path(tree)[0]]


def _flat(tree) -> dict:
    """The tree's leaves as {name: array}: typed PRNG keys as their uint32 data, empty
    arrays left out (Orbax refuses them; `like` supplies them on restore)."""
    out = {}
    for name, x in _named_leaves(tree):
        x = jax.random.key_data(x) if _is_key(x) else x
        if np.size(x):
            out[name] = x
    return out


def _listed(names, most: int = 4) -> str:
    names = sorted(names)
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most else "")


def directory(run_dir: str) -> str:
    return os.path.join(run_dir, "checkpoints")


def frames_saved(run_dir: str) -> list[int]:
    """Frames of the complete checkpoints in a run, oldest first."""
    d = directory(run_dir)
    if not os.path.isdir(d):
        return []
    return sorted(int(m.group(1)) for m in map(_NAME.match, os.listdir(d)) if m)


def save(run_dir: str, frame: int, state: Any, keep: int = 2) -> str:
    """Write `state` (any pytree of arrays and typed keys) as the checkpoint of `frame`."""
    path = os.path.join(directory(run_dir), f"frame_{frame:012d}")
    os.makedirs(directory(run_dir), exist_ok=True)
    checkpointer = ocp.PyTreeCheckpointer()
    checkpointer.save(os.path.abspath(path), _flat(state), force=True)
    for old in frames_saved(run_dir)[:-keep]:
        shutil.rmtree(os.path.join(directory(run_dir), f"frame_{old:012d}"), ignore_errors=True)
    return path


def restore(path: str, like: Any) -> Any:
    """The checkpoint at `path`, restored into the structure, shapes and dtypes of `like`."""
    named, treedef = _named_leaves(like), jax.tree_util.tree_structure(like)
    abstract = {k: jax.ShapeDtypeStruct(np.shape(v), v.dtype) for k, v in _flat(like).items()}
    checkpointer = ocp.PyTreeCheckpointer()
    held = set(checkpointer.metadata(os.path.abspath(path)).item_metadata.tree)
    if held and all(k.isdigit() for k in held):
        raise ValueError(f"checkpoint {path} numbers its arrays, as laifo-jax before 2026-12-20 did; resume "
                         "it with the code version that wrote it (config.json's code_version).")
    if held != set(abstract):
        raise ValueError(f"checkpoint {path} does not match this run: it lacks {_listed(set(abstract) - held) or '-'}"
                         f" and holds {_listed(held - set(abstract)) or '-'} beside; resume with the run's own "
                         "config and code version.")
    saved = checkpointer.restore(os.path.abspath(path), item=abstract,
                                 restore_args=ocp.checkpoint_utils.construct_restore_args(abstract))
    out = []
    for name, ref in named:
        got = saved.get(name)
        if got is None:
            out.append(ref)
            continue
        want = abstract[name]
        if tuple(got.shape) != tuple(want.shape) or got.dtype != want.dtype:
            raise ValueError(f"checkpoint {path}: an array is {got.dtype}{tuple(got.shape)}, this run "
                             f"expects {want.dtype}{tuple(want.shape)}; resume with the run's own config.")
        got = jnp.asarray(got)
        got = jax.random.wrap_key_data(got, impl=jax.random.key_impl(ref)) if _is_key(ref) else got
        # Back where the run keeps it (split over the devices of a sharded run).
        out.append(jax.device_put(got, ref.sharding) if isinstance(ref, jax.Array) else got)
    return jax.tree_util.tree_unflatten(treedef, out)


def restore_latest(run_dir: str, like: Any) -> Optional[tuple[int, Any]]:
    """(frame, state) of the newest checkpoint of `run_dir` that loads, or None if none does."""
    for frame in reversed(frames_saved(run_dir)):
        path = os.path.join(directory(run_dir), f"frame_{frame:012d}")
        try:
            return frame, restore(path, like)
        except Exception as err:  # a damaged checkpoint: say so, fall back to the one before
            warnings.warn(f"checkpoint {path} could not be restored ({type(err).__name__}: {err}); "
                          "falling back to the previous one.")
    return None
