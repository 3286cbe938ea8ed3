"""A process that has stepped Warp physics exits, however its script ends.

With envs.core's exit hook unregistered, the script that ends hung for good on a CPU every
time tried, and the one that raises some of the times (more often on a loaded machine).
"""

import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# 50 steps dispatched and none waited for: most are still in flight when the script ends
SCRIPT = """
import jax, jax.numpy as jnp
import envs
env = envs.make("cartpole_swingup", 2, render=False)
state = env.reset(jax.random.key(0))
step = jax.jit(env.step)
for _ in range(50):
    state = step(state, jnp.ones((2, 1)))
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
