"""Expert demonstrations on disk: one .npz file per task, validated on load.

Format (version 1), keys of a NumPy .npz archive (no pickled objects):

    frames        uint8   [E, T+1, H, W, 3]  rendered frames of E episodes of T steps;
                                             frames[e, 0] is the reset frame, frames[e, t+1]
                                             the frame after actions[e, t]; H == W == frame_size
    actions       float32 [E, T, A]          optional (LAIL / BC need them, LAIfO doesn't)
    rewards       float32 [E, T]             optional, task reward of each step
    states        float32 [E, T+1, S]        optional, flat state observation at each frame
    episode_returns float32 [E]              with rewards: each episode's undiscounted return
    expert_return float32 (0-d array)        with rewards: the mean of episode_returns
    task          str  (0-d array)           e.g. "walker_walk"
    frame_size    int  (0-d array)           84
    camera        int  (0-d array)           camera id the frames were rendered from
    policy        str  (0-d array)           optional: what produced the episodes, e.g.
                                             "random" (a smoke-test stand-in, not an expert)
    code_version  str  (0-d array)           optional: the laifo-jax version that wrote it
    format_version int (0-d array)           1

`save_expert_data` validates first and writes atomically (temporary file in the target
directory, fsync, `os.replace`), so a crash never leaves a half-written file under the
final name. `load_expert_data` raises `ExpertDataError` (a ValueError; the missing-file
case is also a FileNotFoundError) naming the file, what is wrong and what to do.
"""

from __future__ import annotations

import dataclasses
import os
import zipfile
from typing import Optional

import numpy as np

from laifo_jax.atomic import write_atomic

FORMAT_VERSION = 1
_REGENERATE = "re-collect the expert data (or restore the file from a backup)"


class ExpertDataError(ValueError):
    """The expert data file is missing, unreadable or not in the expected format."""


class ExpertDataNotFound(ExpertDataError, FileNotFoundError):
    """The expert data file does not exist."""


@dataclasses.dataclass
class ExpertData:
    frames: np.ndarray  # uint8 [E, T+1, H, W, 3]
    task: str
    camera: int = 0
    actions: Optional[np.ndarray] = None  # float32 [E, T, A]
    rewards: Optional[np.ndarray] = None  # float32 [E, T]
    states: Optional[np.ndarray] = None  # float32 [E, T+1, S]
    policy: str = "unknown"  # what produced the episodes ("random" is not an expert)
    code_version: str = "unknown"

    @property
    def num_episodes(self) -> int:
        return int(self.frames.shape[0])

    @property
    def episode_steps(self) -> int:
        return int(self.frames.shape[1]) - 1

    @property
    def frame_size(self) -> int:
        return int(self.frames.shape[2])

    @property
    def returns(self) -> Optional[np.ndarray]:
        """[E] undiscounted episode returns, if rewards are stored."""
        return None if self.rewards is None else self.rewards.sum(axis=1)


def _scalar(arrays, key, kind, source):
    v = arrays[key]
    if v.shape != ():
        raise ExpertDataError(f"{source}: '{key}' must be a scalar, got shape {v.shape}; {_REGENERATE}.")
    if kind == "str":
        if v.dtype.kind != "U":
            raise ExpertDataError(f"{source}: '{key}' must be a str, got dtype {v.dtype}; {_REGENERATE}.")
        return str(v)
    if kind == "float":
        if v.dtype.kind != "f" or not np.isfinite(v):
            raise ExpertDataError(f"{source}: '{key}' must be a finite float, got {v!r}; {_REGENERATE}.")
        return float(v)
    if v.dtype.kind not in "iu":
        raise ExpertDataError(f"{source}: '{key}' must be an int, got dtype {v.dtype}; {_REGENERATE}.")
    return int(v)


def _check_float(arrays, key, shape_prefix, ndim, source):
    v = arrays.get(key)
    if v is None:
        return None
    if v.dtype != np.float32:
        raise ExpertDataError(f"{source}: '{key}' must be float32, got {v.dtype}; "
                              f"convert with .astype(np.float32) and save again.")
    if v.ndim != ndim or v.shape[:len(shape_prefix)] != shape_prefix:
        want = "[" + ", ".join(map(str, shape_prefix)) + (", ...]" if ndim > len(shape_prefix) else "]")
        raise ExpertDataError(f"{source}: '{key}' has shape {v.shape}, expected {want} to match "
                              f"frames; {_REGENERATE}.")
    if not np.all(np.isfinite(v)):
        raise ExpertDataError(f"{source}: '{key}' contains NaN or inf; {_REGENERATE}.")
    return v


def validate(arrays: dict, source: str = "expert data", task: Optional[str] = None,
             frame_size: Optional[int] = None, require_actions: bool = False) -> ExpertData:
    """Check a dict of arrays against the format; return it as `ExpertData`."""
    for key in ("frames", "task", "frame_size", "camera"):
        if key not in arrays:
            raise ExpertDataError(f"{source}: required key '{key}' is missing (keys: {sorted(arrays)}); "
                                  f"{_REGENERATE} with laifo_jax.expert_data.save_expert_data.")
    version = _scalar(arrays, "format_version", "int", source) if "format_version" in arrays else FORMAT_VERSION
    if version != FORMAT_VERSION:
        raise ExpertDataError(f"{source}: format_version {version}, this code reads {FORMAT_VERSION}; "
                              f"{_REGENERATE} with this version.")
    frames = arrays["frames"]
    if frames.dtype != np.uint8:
        raise ExpertDataError(f"{source}: 'frames' must be uint8, got {frames.dtype}; "
                              f"store raw 0..255 RGB frames (np.uint8).")
    if frames.ndim != 5 or frames.shape[-1] != 3:
        raise ExpertDataError(f"{source}: 'frames' must be [E, T+1, H, W, 3], got shape {frames.shape}; "
                              f"{_REGENERATE}.")
    e, t1, h, w, _ = frames.shape
    if e < 1 or t1 < 2:
        raise ExpertDataError(f"{source}: 'frames' {frames.shape} holds no transition (need E >= 1 "
                              f"episodes of >= 1 step, i.e. T+1 >= 2 frames); {_REGENERATE}.")
    stored_task = _scalar(arrays, "task", "str", source)
    stored_size = _scalar(arrays, "frame_size", "int", source)
    camera = _scalar(arrays, "camera", "int", source)
    policy = _scalar(arrays, "policy", "str", source) if "policy" in arrays else "unknown"
    code_version = _scalar(arrays, "code_version", "str", source) if "code_version" in arrays else "unknown"
    if (h, w) != (stored_size, stored_size):
        raise ExpertDataError(f"{source}: frames are {h}x{w} but frame_size says {stored_size}; "
                              f"{_REGENERATE}.")
    if frame_size is not None and stored_size != frame_size:
        raise ExpertDataError(f"{source}: frames are {stored_size}x{stored_size}, the agent expects "
                              f"{frame_size}x{frame_size}; re-render the expert data at {frame_size} "
                              f"or set Config.frame_size={stored_size}.")
    if task is not None and stored_task != task:
        raise ExpertDataError(f"{source}: holds task {stored_task!r}, expected {task!r}; "
                              f"pass the expert file of {task!r}.")
    t = t1 - 1
    actions = _check_float(arrays, "actions", (e, t), 3, source)
    rewards = _check_float(arrays, "rewards", (e, t), 2, source)
    states = _check_float(arrays, "states", (e, t1), 3, source)
    episode_returns = _check_float(arrays, "episode_returns", (e,), 1, source)
    if episode_returns is not None:
        if rewards is None:
            raise ExpertDataError(f"{source}: has 'episode_returns' but no 'rewards'; {_REGENERATE}.")
        if not np.allclose(episode_returns, rewards.sum(axis=1), rtol=1e-4, atol=1e-2):
            raise ExpertDataError(f"{source}: 'episode_returns' do not match the sums of 'rewards'; "
                                  f"the file is inconsistent: {_REGENERATE}.")
    if "expert_return" in arrays:
        expert_return = _scalar(arrays, "expert_return", "float", source)
        if episode_returns is None or not np.isclose(expert_return, episode_returns.mean(), rtol=1e-4, atol=1e-2):
            raise ExpertDataError(f"{source}: 'expert_return' {expert_return} is not the mean of "
                                  f"'episode_returns'; the file is inconsistent: {_REGENERATE}.")
    if require_actions and actions is None:
        raise ExpertDataError(f"{source}: has no 'actions', which LAIL, DAC and BC need; "
                              f"use algo='laifo' or collect expert data with actions.")
    return ExpertData(frames=frames, task=stored_task, camera=camera, actions=actions,
                      rewards=rewards, states=states, policy=policy, code_version=code_version)


def _to_arrays(data: ExpertData) -> dict:
    out = {
        "frames": np.asarray(data.frames),
        "task": np.array(str(data.task)),
        "frame_size": np.array(int(np.shape(data.frames)[2]) if np.ndim(data.frames) == 5 else -1, np.int64),
        "camera": np.array(int(data.camera), np.int64),
        "format_version": np.array(FORMAT_VERSION, np.int64),
        "policy": np.array(str(data.policy)),
        "code_version": np.array(str(data.code_version)),
    }
    for key in ("actions", "rewards", "states"):
        v = getattr(data, key)
        if v is not None:
            v = np.asarray(v)
            out[key] = v.astype(np.float32) if v.dtype.kind == "f" else v
    if "rewards" in out and out["rewards"].ndim == 2:
        out["episode_returns"] = out["rewards"].sum(axis=1, dtype=np.float64).astype(np.float32)
        out["expert_return"] = np.array(out["episode_returns"].mean(), np.float32)
    return out


def save_expert_data(path, data: ExpertData, compress: bool = False) -> None:
    """Validate `data` and write it atomically to `path` (float arrays stored as float32)."""
    path = os.fspath(path)
    arrays = _to_arrays(data)
    validate(arrays, source=f"save_expert_data({path!r})")
    write_atomic(path, lambda f: (np.savez_compressed if compress else np.savez)(f, **arrays))


def load_expert_data(path, task: Optional[str] = None, frame_size: Optional[int] = None,
                     require_actions: bool = False) -> ExpertData:
    """Read and validate an expert file; `task`/`frame_size` are checked when given."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ExpertDataNotFound(f"expert data file {path!r} does not exist; collect expert "
                                 f"demonstrations for this task first or fix the path.")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, EOFError, ValueError, OSError, KeyError) as err:
        raise ExpertDataError(f"expert data file {path!r} is corrupt or truncated ({type(err).__name__}: "
                              f"{err}); delete it and {_REGENERATE}.") from err
    return validate(arrays, source=f"expert data file {path!r}", task=task, frame_size=frame_size,
                    require_actions=require_actions)
