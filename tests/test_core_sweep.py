"""Batch sweeps: grid parsing, chunking/padding, and agreement with single simulations."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxbal.config import ConfigError
from jaxbal.robots import balancer2d as b2d
from jaxbal.sim import simulate_balancer2d
from jaxbal.sweep import build_grid, parse_axis, run_grid, simulate_batch

P = b2d.load_params()


def test_axis_forms_and_errors():
    np.testing.assert_allclose(parse_axis("q2_0", {"start": -1, "stop": 1, "num": 5}, "w"),
                               [-1, -0.5, 0, 0.5, 1])
    np.testing.assert_allclose(parse_axis("pole", [5, 7], "w"), [5, 7])
    with pytest.raises(ConfigError, match="axis 'pole' must be positive"):
        parse_axis("pole", [7, -1], "w")
    with pytest.raises(ConfigError, match="num must be a positive integer, got 2.5"):
        parse_axis("q1_0", {"start": 0, "stop": 1, "num": 2.5}, "w")
    with pytest.raises(ConfigError, match="must be a non-empty list of numbers"):
        parse_axis("q1_0", [1, "a"], "w")
    with pytest.raises(ConfigError, match="unknown axis 'q3_0'"):
        build_grid({"q3_0": 1.0}, P, "w")


def test_batch_agrees_with_single_runs_and_padding_is_harmless():
    cols, varying = build_grid({"q2_0": [-1.5, -0.5, 0.7], "pole": [5.0, 7.0], "q2d": 0.0}, P,
                               "w")
    assert varying == ["q2_0", "pole"] and cols["q1_0"].shape == (6,)
    # chunk 4 -> the second chunk of 2 is padded to 4
    res = simulate_batch(P, cols, t_final=3.0, dt=1e-3, tolerance=0.01, chunk=4,
                         progress=False)
    for i in range(6):
        x0 = b2d.State(q=jnp.array([cols["q1_0"][i], cols["q2_0"][i]]), dq=jnp.zeros(2))
        run = simulate_balancer2d(P, x0, pole=cols["pole"][i], t_final=3.0, dt=1e-3)
        fin = np.asarray(run.traj.ys.q[-1]) - np.array([np.pi / 2, 0.0])
        assert res["final_error_q1_rad"][i] == pytest.approx(fin[0], abs=1e-12)
        assert res["final_error_q2_rad"][i] == pytest.approx(fin[1], abs=1e-12)
        assert bool(res["success"][i]) == bool(np.max(np.abs(fin)) < 0.01
                                                 and np.max(np.abs(run.traj.ys.dq[-1])) < 0.01)


def test_falling_robot_is_not_a_success(tmp_path):
    cfg = {"sweep": {"kind": "grid", "t_final": 3.0, "out": str(tmp_path)},
           "grid": {"q2_0": -1.5707963267948966, "pole": [7.0, 16.0]}}
    r = run_grid(cfg, "inline", progress=False)
    assert list(r["results"]["success"]) == [True, False]
    assert np.isinf(r["results"]["settling_time_s"][1])
    text = (tmp_path / "sweep.csv").read_text().splitlines()
    assert text[0].startswith("q1_0,q2_0,dq1_0,dq2_0,pole,q2d,success") and len(text) == 3
    assert (tmp_path / "sweep.png").stat().st_size > 1000


def test_bad_sweep_options_are_named(tmp_path):
    cfg = {"sweep": {"kind": "grid", "t_final": -1.0}, "grid": {"pole": 7.0}}
    with pytest.raises(ConfigError, match="field 't_final' must be positive, got -1.0"):
        run_grid(cfg, "s.toml", out=tmp_path, progress=False)
    cfg = {"sweep": {"kind": "grid", "stepsize": 1.0}, "grid": {"pole": 7.0}}
    with pytest.raises(ConfigError, match="unknown field 'stepsize'"):
        run_grid(cfg, "s.toml", out=tmp_path, progress=False)


def test_module_example_is_the_shipped_roa_config():
    import tomllib
    from pathlib import Path

    import jaxbal.sweep as sw

    doc = sw.__doc__
    block = doc[doc.index("Example (``configs/sweep_roa.toml``"):].split("::", 1)[1]
    example = tomllib.loads("\n".join(line[4:] for line in block.splitlines()))
    root = Path(__file__).resolve().parents[1]
    shipped = tomllib.loads((root / "configs" / "sweep_roa.toml").read_text())
    assert example == shipped
