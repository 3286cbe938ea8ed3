"""Checkpoints of the whole training state, for exact resume (Orbax).

A checkpoint is everything `loop.train` needs to go on as if never stopped: every lane's
parameters, optimiser states and swept values, the replay buffers (so a resumed run
samples the same transitions; at the paper's sizes that is ~21 GB per 1M-slot lane), the
env worlds' physics state, the running episode returns, the frame counter and every
random key, including the evaluation key. It is written at an evaluation point, so
resuming replays the same chunks.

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


def _flat(tree) -> dict:
    """The tree's leaves as {index: array}: typed PRNG keys as their uint32 data, empty
    arrays left out (Orbax refuses them; `like` supplies them on restore)."""
    out = {}
    for i, x in enumerate(jax.tree_util.tree_leaves(tree)):
        x = jax.random.key_data(x) if _is_key(x) else x
        if np.size(x):
            out[f"{i:06d}"] = x
    return out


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
    leaves, treedef = jax.tree_util.tree_flatten(like)
    abstract = {k: jax.ShapeDtypeStruct(np.shape(v), v.dtype) for k, v in _flat(like).items()}
    checkpointer = ocp.PyTreeCheckpointer()
    saved = checkpointer.restore(os.path.abspath(path), item=abstract,
                                 restore_args=ocp.checkpoint_utils.construct_restore_args(abstract))
    if set(saved) != set(abstract):
        raise ValueError(f"checkpoint {path} holds {len(saved)} arrays, this run has {len(abstract)}; "
                         "resume with the run's own config and code version.")
    out = []
    for i, ref in enumerate(leaves):
        got = saved.get(f"{i:06d}")
        if got is None:
            out.append(ref)
            continue
        want = abstract[f"{i:06d}"]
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
