"""A process that has stepped Warp physics exits, however its script ends.

With envs.core's exit hook unregistered, both scripts below hung for good on this repository's
CPU, 5 times of 5 each (2026-12-24). cartpole_swingup with 50 steps in flight, which these tests
ran before, hung only at times: 3 of 5 when it ended, 1 of 8 when it raised.
"""

import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# 400 steps dispatched and none waited for: most are still in flight when the script ends
SCRIPT = """
import jax, jax.numpy as jnp
import envs
env = envs.make("finger_spin", 2, render=False)
state = env.reset(jax.random.key(0))
step = jax.jit(env.step)
for _ in range(400):
    state = step(state, jnp.ones((2, env.action_size)))
{end}
"""


@pytest.mark.parametrize("end, returncode", [("", 0), ("raise RuntimeError('a bug in the script')", 1)],
                         ids=["ends", "raises"])
def test_a_script_with_warp_steps_in_flight_exits(end, returncode):
    try:
        done = subprocess.run([sys.executable, "-c", SCRIPT.format(end=end)], cwd=ROOT,
                              capture_output=True, text=True, timeout=240)
    except subprocess.TimeoutExpired:
        pytest.fail("the process hung at exit (240 s)")
    assert done.returncode == returncode, done.stderr[-2000:]
    if returncode:
        assert "a bug in the script" in done.stderr
