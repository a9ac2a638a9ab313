"""Every robot module has the same face: ``Params``, ``State``, ``load_params(path) -> Params``
(where the robot has a config file), ``dynamics(p, s, u) -> State`` and ``energy(p, s)``; the
energy is a first integral of the dynamics without input (and, for the hopper, in flight)."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxbal import hardware as hwm
from jaxbal.config import ConfigError
from jaxbal.robots import balancer2d, balancer3d, curved_foot, hopper2d, sphere

ROBOTS = {"balancer2d": balancer2d, "balancer3d": balancer3d, "curved_foot": curved_foot,
          "hopper2d": hopper2d, "sphere": sphere}


def _state(name, mod, p):
    """A moving, non-equilibrium state (the hopper's foot 0.3 m and the sphere 8 cm above the
    ground)."""
    rng = np.random.default_rng(3)
    if name == "sphere":
        return mod.initial_state()._replace(w=jnp.array([1.0, -2.0, 0.5]))
    if name == "balancer3d":
        return mod.State(jnp.asarray(rng.uniform(-0.5, 0.5, 5)), jnp.asarray(rng.normal(0, 1, 5)))
    if name == "hopper2d":
        return mod.State(q=jnp.array([0.1, 0.3, 1.2, -0.4]), dq=jnp.array([0.5, 1.0, -0.7, 2.0]),
                         u=jnp.zeros(()))
    return mod.State(q=jnp.array([0.3, -0.6]), dq=jnp.array([0.8, -1.5]))


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_face_and_energy_first_integral(name):
    mod = ROBOTS[name]
    p = mod.load_params()
    assert isinstance(p, mod.Params)
    s = _state(name, mod, p)
    u = {"balancer3d": jnp.zeros(2), "sphere": None}.get(name, jnp.zeros(()))
    ds = mod.dynamics(p, s, u)
    assert type(ds) is type(s)
    # dE/dt along the flow, by one jvp: zero without input (no contact in the hopper's flight)
    _, de = jax.jvp(lambda x: mod.energy(p, x), (s,), (ds,))
    e = float(mod.energy(p, s))
    assert abs(float(de)) < 1e-9 * max(1.0, abs(e)), (name, float(de), e)


def test_sphere_parameters_are_the_thesis_values_and_bad_ones_are_named(tmp_path):
    assert sphere.load_params() == sphere.thesis_params()
    text = (Path(sphere.__file__).parents[1] / "configs" / "sphere.toml").read_text()
    bad = tmp_path / "sphere.toml"
    bad.write_text(text.replace("R = 0.0165", "R = -0.0165"))
    with pytest.raises(ConfigError, match=r"\[sphere\].*'R'"):
        sphere.load_params(bad)
    bad.write_text(text + "\n[extra]\nx = 1\n")
    with pytest.raises(ConfigError, match=r"unknown table \[extra\]"):
        sphere.load_params(bad)


def test_hardware_config_unpacks_and_reads_by_field():
    cfg = hwm.load_hardware()
    hw, chain, n_sub = cfg
    assert (cfg.params, cfg.chain, cfg.n_substeps) == (hw, chain, n_sub)
    assert isinstance(n_sub, int) and n_sub >= 1
    assert float(cfg.params.period) > 0
