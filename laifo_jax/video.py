"""Evaluation videos: mp4 files of the agent's evaluation episodes beside the expert's.

`loop.train` records the first `EPISODES_PER_VIDEO` evaluation episodes of every lane at
chosen evaluation points and writes RUN_DIR/videos/frame_000010000_lane0.mp4: the
expert's first episode on the left, then the agent's episodes, side by side, one video
frame per env step (the frames the agent saw, 84x84 at the paper's size, scaled up
`SCALE` times so they can be watched). `videos/expert.mp4` holds the expert's first
episodes alone. Files are written to a temporary name and renamed, so a killed run
never leaves a half-written video.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import warnings
from typing import Optional, Sequence

import numpy as np

from laifo_jax.atomic import write_atomic

EPISODES_PER_VIDEO = 2
SCALE = 3
FPS = 50  # dm_control's control rate for most tasks (0.02 s per step): real time


def side_by_side(clips: Sequence[np.ndarray]) -> np.ndarray:
    """[T, H, W, 3] clips -> one [T, H, sum(W) + gaps, 3] clip; shorter clips hold their last frame."""
    t = max(len(c) for c in clips)
    padded = [np.concatenate([c, np.repeat(c[-1:], t - len(c), axis=0)]) if len(c) < t else c for c in clips]
    gap = np.full((t, padded[0].shape[1], 2, 3), 255, np.uint8)  # a white line between clips
    parts = []
    for i, c in enumerate(padded):
        parts += [gap, c] if i else [c]
    return np.concatenate(parts, axis=2)


def check_writer() -> None:
    """Raise if mp4s cannot be written (no ffmpeg): train.py asks before it renders or compiles anything."""
    try:
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError) as e:
        raise RuntimeError(f"evaluation videos need ffmpeg, which was not found ({e}). Install imageio-ffmpeg "
                           "with its binary (pip install imageio-ffmpeg; a binary unpacked without its execute bit "
                           "counts as missing: chmod +x it), or set IMAGEIO_FFMPEG_EXE to an ffmpeg executable, "
                           "or train without videos (train.py --video-every 0).") from None


def write_mp4(path: str, frames: np.ndarray, fps: int = FPS, scale: int = SCALE) -> str:
    """Write [T, H, W, 3] uint8 frames as an H.264 mp4 (atomically)."""
    import imageio.v2 as imageio

    frames = np.asarray(frames, np.uint8)
    if frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) == 0:
        raise ValueError(f"write_mp4: need [T, H, W, 3] frames, got shape {frames.shape}.")
    if scale > 1:
        frames = frames.repeat(scale, axis=1).repeat(scale, axis=2)
    # H.264 wants even sides.
    frames = np.pad(frames, ((0, 0), (0, frames.shape[1] % 2), (0, frames.shape[2] % 2), (0, 0)))
    with tempfile.TemporaryDirectory() as tmp:
        encoded = os.path.join(tmp, "video.mp4")
        with _no_fork_warning(), imageio.get_writer(
                encoded, format="FFMPEG", mode="I", fps=fps, codec="libx264", quality=8, macro_block_size=1,
                ffmpeg_log_level="error") as writer:
            for f in frames:
                writer.append_data(f)
        with open(encoded, "rb") as f:
            data = f.read()
    write_atomic(path, lambda f: f.write(data))
    return path


def read_frame_count(path: str) -> int:
    """Frames an mp4 decodes to (decoding every frame, not trusting the header)."""
    import imageio.v2 as imageio

    with _no_fork_warning(), imageio.get_reader(path, format="FFMPEG") as reader:
        return sum(1 for _ in reader)


@contextlib.contextmanager
def _no_fork_warning():
    """JAX warns on any fork; imageio's ffmpeg subprocess execs at once, which is safe."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
        yield


def eval_video(path: str, agent_episodes: np.ndarray, expert_episode: Optional[np.ndarray]) -> str:
    """agent_episodes: [V, T+1, H, W, 3]; expert_episode: [T'+1, H, W, 3] or None."""
    clips = ([] if expert_episode is None else [np.asarray(expert_episode)]) + list(np.asarray(agent_episodes))
    return write_mp4(path, side_by_side(clips))


def write_eval_videos(run_dir: str, frame: int, clips: np.ndarray, expert_episode: Optional[np.ndarray]) -> list:
    """clips: [K, V, T+1, H, W, 3] -> RUN_DIR/videos/frame_{frame}_lane{k}.mp4, one per lane."""
    clips = np.asarray(clips)
    return [eval_video(os.path.join(run_dir, "videos", f"frame_{frame:09d}_lane{k}.mp4"), clips[k], expert_episode)
            for k in range(len(clips))]


def write_expert_video(run_dir: str, expert_frames: np.ndarray) -> Optional[str]:
    """RUN_DIR/videos/expert.mp4: the first expert episodes ([E, T+1, H, W, 3]) side by side,
    unless it is there already."""
    path = os.path.join(run_dir, "videos", "expert.mp4")
    if os.path.exists(path):
        return None
    return write_mp4(path, side_by_side(list(np.asarray(expert_frames[:EPISODES_PER_VIDEO]))))
