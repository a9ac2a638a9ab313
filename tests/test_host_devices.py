"""jaxbal's CPU host devices: one per core by default, set at import, batches split bitwise."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import jaxbal

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import jaxbal, jax, jax.numpy as jnp, numpy as np
from jaxbal import parallel
from jaxbal.optimise import gains as og
from jaxbal.control import bend_swivel as bs
from jaxbal.robots import balancer3d as b3
p = b3.load_params()
y1 = np.asarray(og.table53_initial()[0])
def one(y0):
    z = jnp.zeros(())
    sc = og.Scenario(y0=y0, psi_d=z, theta_d0=z, rate=z, theta_on=z)
    return og.simulate(p, bs.HAND_TUNED, sc, dt=1e-3, T=0.5, save_every=50).y[-1]
pert = np.random.default_rng(0).uniform(-0.01, 0.01, (6, 5)); pert[:, 0] = 0.0
compiles = []
jax.monitoring.register_event_duration_secs_listener(
    lambda name, _, **kw: compiles.append(1) if name.endswith("backend_compile_duration") else 0)
out = parallel.batch_map(jax.vmap(one), y1 + pert, chunk=3)
print(jax.local_device_count())
print(" ".join(v.hex() for v in np.asarray(out).ravel()))
print(len(compiles))
"""


def _probe(**env_overrides):
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXBAL_HOST_DEVICES")}
    env.update(env_overrides, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True,
                         cwd=ROOT)
    assert out.returncode == 0, out.stderr
    n, values, compiles = out.stdout.split("\n")[:3]
    return int(n), values, int(compiles)


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


@pytest.mark.parametrize("name, read, default", [
    ("JAXBAL_HOST_DEVICES", jaxbal.host_devices,
     lambda: max(1, min(_cores(), jaxbal.MAX_HOST_DEVICES))),
    ("JAXBAL_SMALL_LOOP_BYTES", jaxbal.small_loop_bytes, lambda: jaxbal.SMALL_LOOP_BYTES)])
def test_settings_from_the_environment_are_checked(monkeypatch, name, read, default):
    """The host-device count and the loop threshold: the default when unset, a positive
    integer when set, and anything else refused with the variable's name."""
    monkeypatch.delenv(name, raising=False)
    assert read() == default()
    monkeypatch.setenv(name, "3")
    assert read() == 3
    for bad in ("0", "-2", "2.5", "1e6", "all"):
        monkeypatch.setenv(name, bad)
        with pytest.raises(ValueError, match=name):
            read()


def test_devices_follow_the_setting_and_a_split_batch_is_bitwise_the_one_device_batch():
    """Importing jaxbal gives JAXBAL_HOST_DEVICES CPU devices (a count the user's XLA_FLAGS
    names wins); a batch of 3D closed loops split over 1, 2 or 3 devices in blocks of 3 rows
    gives the same bits (each device runs the one-device program on its block), and the program
    is compiled as often as on one device (once, then loaded onto the other devices)."""
    n1, one, c1 = _probe(JAXBAL_HOST_DEVICES="1")
    n2, two, c2 = _probe(JAXBAL_HOST_DEVICES="2")
    n3, users, c3 = _probe(JAXBAL_HOST_DEVICES="2",
                           XLA_FLAGS="--xla_force_host_platform_device_count=3")
    assert (n1, n2, n3) == (1, 2, 3)
    assert one == two == users
    assert c1 >= 1 and c2 == c1 and c3 == c1
    assert np.all(np.isfinite([float.fromhex(v) for v in one.split()]))
