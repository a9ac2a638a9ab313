"""jaxbal's XLA CPU loop threshold: set at import, merged into XLA_FLAGS, results unchanged."""

import os
import subprocess
import sys
from pathlib import Path

import jaxbal

ROOT = Path(__file__).resolve().parents[1]

# one RK4 trajectory of the hopper's plant (stance, rocking), compiled; prints whether XLA
# compiled its loop as one function, and the final state
PROBE = """
import jaxbal, jax, jax.numpy as jnp, numpy as np
from jaxbal.integrate import rollout
from jaxbal.robots import hopper2d as hop
P = hop.load_params()
y0 = -(16.0 * 9.81 / 8.5e6) ** (2.0 / 3.0)
x0 = hop.HopperState(jnp.array([0.0, y0, np.pi / 2, 0.0]), jnp.array([0.0, 0.0, 0.3, 0.0]),
                     jnp.asarray(0.0))
def run(x):
    tr = rollout(lambda t, s, a: hop.dynamics(P, s, 0.0), x, dt=1e-4, n_steps=2000,
                 save_every=2000)
    return tr.ys.q[-1]
c = jax.jit(run).lower(x0).compile()
print(int("xla_cpu_small_call" in c.as_text()))
print(" ".join(repr(float(v)) for v in np.asarray(c(x0))))
"""


def _probe(**env_overrides):
    env = {k: v for k, v in os.environ.items()
           if k not in ("XLA_FLAGS", "JAXBAL_SMALL_LOOP_BYTES")}
    env.update(env_overrides, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True,
                         cwd=ROOT)
    assert out.returncode == 0, out.stderr
    flag, state = out.stdout.split("\n")[:2]
    return flag == "1", [float(v) for v in state.split()]


def test_backend_option_is_merged_into_xla_flags():
    """The threshold joins an existing --xla_backend_extra_options list instead of adding a
    second flag (which would replace the first), and other flags are kept."""
    f = jaxbal._with_backend_option
    key = jaxbal._SMALL_LOOP_OPTION
    assert f("", key, 7) == f"--xla_backend_extra_options={key}=7"
    assert (f("--xla_force_host_platform_device_count=2", key, 7)
            == f"--xla_force_host_platform_device_count=2 --xla_backend_extra_options={key}=7")
    assert (f("--a=1 --xla_backend_extra_options=foo=2 --b", key, 7)
            == f"--a=1 --xla_backend_extra_options=foo=2,{key}=7 --b")
    assert f("--xla_backend_extra_options=", key, 7) == f"--xla_backend_extra_options={key}=7"


def test_single_trajectory_loop_is_one_function_and_results_move_by_rounding_only():
    """Imported first, jaxbal makes XLA compile a single trajectory's RK4 loop as one function;
    XLA's default threshold (1 KiB) keeps it kernel by kernel, and so does a threshold the
    user's XLA_FLAGS already names. The two compilations give the same trajectory to rounding
    (2 000 RK4 steps of the stiff contact: 1e-12 relative)."""
    hoisted, a = _probe()
    default, b = _probe(JAXBAL_SMALL_LOOP_BYTES="1024")
    users, _ = _probe(XLA_FLAGS="--xla_backend_extra_options="
                      "xla_cpu_small_while_loop_byte_threshold=1024")
    assert hoisted and not default and not users
    scale = max(abs(v) for v in b)
    assert max(abs(x - y) for x, y in zip(a, b, strict=True)) < 1e-12 * scale
