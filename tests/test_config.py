"""Config defaults (paper / reference), per-task values and validation."""

import pytest

from laifo_jax.config import TASKS, Config


def test_defaults_are_the_papers():
    c = Config()
    assert (c.feature_dim, c.hidden_dim, c.lr, c.discriminator_lr) == (50, 1024, 1e-4, 4e-4)
    assert (c.critic_target_tau, c.discount, c.n_step, c.batch_size) == (0.01, 0.99, 3, 256)
    assert (c.stddev_init, c.stddev_final, c.stddev_duration, c.stddev_clip) == (1.0, 0.1, 100_000, 0.3)
    assert (c.grad_penalty, c.update_every, c.seed_frames, c.num_expl_steps) == (10.0, 2, 4000, 2000)
    assert (c.replay_capacity, c.frame_stack, c.augment, c.aug_pad, c.algo) == (1_000_000, 3, True, 4, "laifo")
    assert c.obs_shape == (84, 84, 9)
    hash(c)  # static field of jitted pytrees


@pytest.mark.parametrize("task,want", [
    ("walker_walk", dict(n_step=1, batch_size=512, stddev_duration=100_000, num_train_frames=1_000_000)),
    ("walker_run", dict(n_step=1, batch_size=512, stddev_duration=100_000, num_train_frames=3_000_000)),
    ("cartpole_swingup", dict(n_step=3, batch_size=256, stddev_duration=100_000)),
    ("hopper_hop", dict(stddev_duration=500_000, num_train_frames=3_000_000)),
    ("cheetah_run", dict(stddev_duration=500_000, camera=0)),
    ("quadruped_run", dict(stddev_duration=500_000, camera=2)),
    ("humanoid_run", dict(stddev_duration=2_000_000, lr=8e-5, feature_dim=100, discriminator_lr=4e-4)),
])
def test_for_task(task, want):
    c = Config.for_task(task)
    assert c.task_name == task
    for k, v in want.items():
        assert getattr(c, k) == v, k


def test_for_task_overrides_and_errors():
    c = Config.for_task("walker_walk", batch_size=8, algo="lail")
    assert c.batch_size == 8 and c.n_step == 1 and c.algo == "lail"
    with pytest.raises(ValueError, match="unknown task 'walker_fly'"):
        Config.for_task("walker_fly")
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['batchsize'\]"):
        Config.for_task("walker_walk", batchsize=8)
    assert all(Config.for_task(t) for t in TASKS)


@pytest.mark.parametrize("field,value", [
    ("algo", "gail"), ("conv_dtype", "float16"), ("n_step", 0), ("batch_size", 2.5), ("feature_dim", -1), ("lr", 0.0),
    ("critic_target_tau", 0.0), ("critic_target_tau", 1.5), ("discount", 1.2), ("grad_penalty", -1.0),
    ("augment", "yes"), ("stddev_clip", -0.1), ("seed_frames", -5), ("frame_stack", True),
    ("task_name", ""), ("physics", "c"), ("physics", "jax"),  # "jax" cannot render pixels
])
def test_validation_names_field(field, value):
    with pytest.raises(ValueError, match=rf"Config\.{field}="):
        Config(**{field: value})
