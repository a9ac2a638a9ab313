"""Configuration files: every bad field is reported with file, field and value."""

import re

import pytest

from jaxbal.config import ConfigError
from jaxbal.robots import balancer2d as b2d

GOOD = """
g = 9.81
[simulator]
m1 = 0.49
l1 = 0.4
lc1 = 0.1714
I1 = 0.0036
m2 = 0.11
l2 = 0.6
lc2 = 0.4364
I2 = 0.0043
"""


def _write(tmp_path, text):
    p = tmp_path / "bal.toml"
    p.write_text(text)
    return p


def test_shipped_rows_are_table_3_1():
    sim = b2d.load_params("balancer2d", "simulator")
    ctl = b2d.load_params("balancer2d", "controller")
    assert (sim.m1, sim.lc1, sim.I1, sim.m2, sim.lc2, sim.I2) == (0.49, 0.1714, 0.0036, 0.11,
                                                                  0.4364, 0.0043)
    assert (ctl.m1, ctl.lc1, ctl.I1, ctl.m2, ctl.lc2, ctl.I2) == (0.44, 0.1543, 0.0032, 0.1,
                                                                  0.4078, 0.0039)
    assert sim.l1 == ctl.l1 == 0.4 and sim.l2 == ctl.l2 == 0.6


@pytest.mark.parametrize(
    "edit, pattern",
    [
        (lambda s: s.replace("lc2 = 0.4364\n", ""), r"required field 'lc2' is missing"),
        (lambda s: s + "foo = 3\n", r"unknown field 'foo' = 3"),
        (lambda s: s.replace("m1 = 0.49", 'm1 = "heavy"'), r"field 'm1' must be a number, got 'heavy'"),
        (lambda s: s.replace("I2 = 0.0043", "I2 = -0.0043"), r"field 'I2' must be positive, got -0.0043"),
        (lambda s: s.replace("l1 = 0.4", "l1 = 0"), r"field 'l1' must be positive, got 0"),
        (lambda s: s.replace("g = 9.81", "g = -9.81"), r"field 'g' must be positive, got -9.81"),
        (lambda s: s.replace("m2 = 0.11", "m2 = true"), r"field 'm2' must be a number, got True"),
    ],
)
def test_bad_field_is_named_with_file_and_value(tmp_path, edit, pattern):
    p = _write(tmp_path, edit(GOOD))
    with pytest.raises(ConfigError, match=pattern) as err:
        b2d.load_params(p, "simulator")
    assert str(p) in str(err.value)


def test_missing_table_and_bad_toml(tmp_path):
    p = _write(tmp_path, GOOD)
    with pytest.raises(ConfigError, match=re.escape("no table [controller]")):
        b2d.load_params(p, "controller")
    q = _write(tmp_path, "m1 = = 3")
    with pytest.raises(ConfigError, match="not valid TOML"):
        b2d.load_params(q, "simulator")
    with pytest.raises(ConfigError, match="no such configuration file"):
        b2d.load_params(tmp_path / "nope.toml")


def test_cli_reports_config_errors_without_traceback(tmp_path, capsys):
    from jaxbal.cli import main

    p = tmp_path / "sweep.toml"
    p.write_text("[sweep]\nkind = 'nonsense'\n")
    assert main(["sweep", str(p)]) == 2
    err = capsys.readouterr().err
    assert "unknown kind 'nonsense'" in err and "Traceback" not in err


def test_report_metrics_keep_every_value_of_short_lists_and_count_long_ones():
    from jaxbal.io import _fmt

    assert _fmt(0.123456) == "0.1235"
    nine = [0.5042612400882305] * 9
    assert _fmt(nine) == "[" + ", ".join(["0.5043"] * 9) + "]"
    long = [float(k) for k in range(40)]
    assert _fmt(long) == "[0, 1, 2, 3, 4, 5, …, 38, 39] (40 values)"


def test_a_switch_table_is_refused_by_field_and_value():
    """``validate_switches``: the switches set are returned as given; an unknown name, a value
    that is not true/false and a table that is not a table are refused, naming what is wrong."""
    from jaxbal.config import validate_switches

    known = ("quantise", "motor")
    assert validate_switches(None, known, "f [chain]") == {}
    assert validate_switches({"motor": False}, known, "f [chain]") == {"motor": False}
    with pytest.raises(ConfigError, match=r"f \[chain\]: unknown field 'observer'"):
        validate_switches({"observer": True}, known, "f [chain]")
    with pytest.raises(ConfigError, match=r"field 'motor' must be true/false, got 1"):
        validate_switches({"motor": 1}, known, "f [chain]")
    with pytest.raises(ConfigError, match="expected a table"):
        validate_switches(3, known, "f [chain]")
