"""The report writer (experiments/run_all.py) and the thesis registry (experiments/thesis_values.py).

``tests/data/thesis_metrics.json`` holds the flattened metrics of the figures the registry
refers to, from a full ``make demo`` run; rewrite it after renaming a metric with
``python -m experiments.run_all --report-only --out OUT --snapshot tests/data/thesis_metrics.json``.
"""

import json
import math
from pathlib import Path

import pytest

from experiments import run_all as ra
from experiments.thesis_values import KINDS, NEAR_FACTOR, REGISTRY, ThesisValue
from jaxbal.io import write_result

SNAPSHOT = Path(__file__).resolve().parent / "data" / "thesis_metrics.json"


def test_flatten_nested_dicts_and_lists_of_dicts():
    m = {"a": 1.5, "b": {"c": 2, "d": {"e": [1, 2]}}, "f": [{"g": 3}, {"g": 4}], "h": {},
         "i": []}
    assert ra.flatten(m) == {"a": 1.5, "b.c": 2, "b.d.e": [1, 2], "f[0].g": 3, "f[1].g": 4,
                             "h": {}, "i": []}


def test_lookup_indexes_lists_and_reports_missing():
    flat = {"eta": [1.0, 2.0], "iv": [[0.1, 0.2]], "x.y": 3}
    assert ra.lookup(flat, "eta[1]") == 2.0
    assert ra.lookup(flat, "iv[0][1]") == 0.2
    assert ra.lookup(flat, "x.y") == 3
    assert ra.lookup(flat, "eta[2]") is ra.MISSING
    assert ra.lookup(flat, "x.y[0]") is ra.MISSING
    assert ra.lookup(flat, "nope") is ra.MISSING


@pytest.mark.parametrize("key,unit", [
    ("settling_time_s", "s"), ("q1_ss_error_deg", "deg"), ("foot_dy_at_landing_m_s", "m/s"),
    ("hop_length_m", "m"), ("stick_total_first_bounce_ms", "ms"), ("peak_abs_tau_Nm", "N m"),
    ("q1_overshoot_pct", "%"), ("p7.q1_rise_time_90pct_s", "s"), ("rms_new", ""),
    ("n_rolling_intervals", ""), ("rolling_starts_s[0]", "s"), ("s", "")])
def test_unit_from_the_metric_name(key, unit):
    assert ra.unit_of(key) == unit


def _tv(kind, value, tol=0.1, **kw):
    return ThesisValue("figX", "k", value, "", "test", kind, tol, **kw)


@pytest.mark.parametrize("j,expected", [(1.0, "pass"), (1.09, "pass"), (0.91, "pass"),
                                        (1.15, "near"), (0.8, "near"), (1.21, "far"),
                                        (0.79, "far"), (-1.0, "far"), (math.nan, "far"),
                                        (math.inf, "far")])
def test_relative_marks(j, expected):
    assert ra.mark(_tv("rel", 1.0, 0.1), j) == expected


@pytest.mark.parametrize("j,expected", [(0.04, "pass"), (0.0, "pass"), (0.06, "near"),
                                        (-0.01, "pass"), (0.081, "far")])
def test_absolute_marks(j, expected):
    # thesis 0.02, tolerance 0.03: pass up to 0.05, near up to 0.08
    assert ra.mark(_tv("abs", 0.02, 0.03), j) == expected


@pytest.mark.parametrize("j,expected", [(1.5, "pass"), (1 / 1.5, "pass"), (2.0, "near"),
                                        (2.25, "near"), (0.4, "far"), (2.3, "far"),
                                        (-1.0, "far"), (0.0, "far")])
def test_factor_marks(j, expected):
    assert ra.mark(_tv("factor", 1.0, 1.5), j) == expected


def test_bound_and_equality_marks():
    assert ra.mark(_tv("<", 1.0), 0.99) == "pass"
    assert ra.mark(_tv("<", 1.0), 1.0) == "far"
    assert ra.mark(_tv("<=", 1.0), 1.0) == "pass"
    assert ra.mark(_tv(">", 0.55), 0.56) == "pass"
    assert ra.mark(_tv(">=", 0.0), -1e-12) == "far"
    assert ra.mark(_tv("equal", True), True) == "pass"
    assert ra.mark(_tv("equal", True), False) == "far"
    assert ra.mark(_tv("equal", True), 1) == "far"  # a number is not a yes
    assert ra.mark(_tv("equal", 2), 2) == "pass"
    assert ra.mark(_tv("equal", 2), 3) == "far"
    assert ra.mark(_tv("rel", 1.0), ra.MISSING) == "missing"
    assert ra.mark(_tv("rel", 1.0), "a string") == "far"


def test_ratio_and_difference():
    c = ra.compare(_tv("rel", 0.286), 0.2597)
    assert c["ratio"] == pytest.approx(0.2597 / 0.286, rel=1e-15)
    assert c["difference"] == pytest.approx(0.2597 - 0.286, abs=1e-15)
    c0 = ra.compare(_tv("abs", 0.0, 1e-3), 2e-4)
    assert c0["ratio"] is None and c0["difference"] == 2e-4 and c0["mark"] == "pass"
    cb = ra.compare(_tv("equal", True), True)
    assert cb["ratio"] is None and cb["difference"] is None


def test_derived_values_over_and_magnitude():
    flats = {"f1": {"a": -6.0, "b": 3.0}, "f2": {"c": 4.0}}
    tv = ThesisValue("f1", "a", 2.0, "", "t", "rel", 0.1, magnitude=True, over="b")
    assert ra.jaxbal_value(tv, flats) == 2.0
    tv2 = ThesisValue("f1", "b", 0.75, "", "t", "rel", 0.1, over="f2:c")
    assert ra.jaxbal_value(tv2, flats) == 0.75
    tv3 = ThesisValue("f1", "a", 6.0, "", "t", "rel", 0.1, magnitude=True)
    assert ra.jaxbal_value(tv3, flats) == 6.0
    assert ra.jaxbal_value(ThesisValue("f3", "a", 1.0, "", "t"), flats) is ra.MISSING
    assert ra.jaxbal_value(ThesisValue("f1", "a", 1.0, "", "t", over="f2:zz"), flats) \
        is ra.MISSING


def test_registry_is_well_formed():
    seen = set()
    for tv in REGISTRY:
        assert tv.kind in KINDS and tv.cite, tv
        ident = (tv.fig, tv.key, tv.over)
        assert ident not in seen, f"duplicate registry entry {ident}"
        seen.add(ident)
        if tv.kind in ("rel", "abs", "factor"):
            assert isinstance(tv.value, (int, float)) and not isinstance(tv.value, bool)
            assert math.isfinite(tv.value) and tv.tol > 0
    assert NEAR_FACTOR > 1


def test_every_registry_key_exists_in_the_stored_outputs():
    flats = json.loads(SNAPSHOT.read_text())
    for tv in REGISTRY:
        assert tv.fig in flats, f"{tv.fig}: no stored output"
        j = ra.jaxbal_value(tv, flats)
        assert j is not ra.MISSING, f"{tv.fig}:{tv.key} (over {tv.over}) not in the outputs"
        if tv.kind in ("rel", "abs", "factor", "<", "<=", ">", ">="):
            assert isinstance(j, (int, float)) and not isinstance(j, bool), (tv, j)
        if tv.kind == "equal":
            assert isinstance(j, type(tv.value)) or (
                isinstance(j, int) and isinstance(tv.value, int)), (tv, j)


def test_report_on_hand_made_outputs(tmp_path):
    shared = {"bend_error_deg": 2.0, "nested": {"inner_s": 0.5, "deeper": {"n": 3}}}
    write_result(tmp_path / "chA", "figA.1", "first view", metrics=shared, chapter="Ch A")
    write_result(tmp_path / "chA", "figA.2", "second view", metrics=shared, chapter="Ch A")
    write_result(tmp_path / "chA", "figA.3", "other", metrics={"flag": True},
                 thesis={"flag": "[withheld]", "other": "about 3"}, chapter="Ch A")
    (tmp_path / "chA" / "run.json").write_text(json.dumps({"length_m": 0.5, "eta": [1, 2]}))
    reg = (ThesisValue("figA.2", "bend_error_deg", 1.0, "deg", "§9.9", "factor", 1.5,
                       "bend error"),
           ThesisValue("figA.1", "nested.inner_s", 0.5, "s", "§9.8", "rel", 0.1),
           ThesisValue("figA.3", "flag", False, "", "§9.7", "equal"),
           ThesisValue("run", "eta[1]", 2.0, "", "§9.6", "abs", 0.1),
           ThesisValue("figA.9", "absent", 1.0, "", "§9.5"))
    path = ra.write_report(tmp_path, registry=reg)
    text = path.read_text()
    summary = text.split("## Ch A")[0]
    assert "5 comparisons: 2 pass, 1 near, 1 far, 1 missing" in summary
    assert summary.count("| figA.2 | bend error") == 1
    body = text.split("## Ch A")[1]
    # one table for the two figures of the same run; the second points to the first
    assert body.count("| nested.deeper.n |  | 3 |") == 1
    assert "Metrics: the same run as figA.1" in body
    assert "| bend_error_deg (figA.2) | deg | 2 | 1 | 2 | 1 | **near**" in body
    assert "| nested.inner_s | s | 0.5 | 0.5 | 1 | 0 | **pass**" in body
    # legacy free-text thesis entries survive, placeholders do not
    assert "about 3" in body and "[withheld]" not in body
    # a plain JSON object becomes a record named after its file
    assert "### run:" in body and "| eta[1] |  | 2 | 2 | 1 | 0 | **pass**" in body
    assert not list(tmp_path.glob(".report.md.*"))


def test_report_only_rejects_a_missing_folder(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        ra.main(["--report-only", "--out", str(tmp_path / "nope")])
    assert exc.value.code == 2 and "--out" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["ch2_contact", "ch3_balancer", "ch3_curved_foot",
                                  "ch3_hardware", "ch4_hopper", "ch5_balancer3d", "run_all"])
def test_experiment_scripts_run_by_path(tmp_path, name):
    """``python experiments/X.py`` from any folder imports the script (its ``experiments``
    imports included) and parses its arguments, as ``python -m experiments.X`` does."""
    import subprocess
    import sys

    script = Path(__file__).resolve().parents[1] / "experiments" / f"{name}.py"
    r = subprocess.run([sys.executable, str(script), "--help"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage:") and "--out" in r.stdout, r.stdout
