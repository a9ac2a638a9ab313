"""Bad input to every verb: exit 2, one line on stderr naming the field or path, no traceback,
nothing written; the config and CSV readers load finite, valid values or refuse; an interrupted
sweep leaves the previous complete outputs or none; horizons are simulated in full."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxbal import restitution
from jaxbal.cli import build_parser, main
from jaxbal.config import ConfigError
from jaxbal.robots import balancer2d as b2d

ROOT = Path(__file__).resolve().parent.parent
COR = ROOT / "data" / "cor" / "synthetic_B.csv"


def _reject(name):
    raise ValueError(f"non-standard JSON constant {name}")


def strict_json(text: str):
    """``json.loads`` that refuses NaN, Infinity and -Infinity."""
    return json.loads(text, parse_constant=_reject)


# ------------------------------------------------------------------------------ fixtures


SWEEP_OK = """[sweep]
kind = "grid"
t_final = {t_final}
dt = {dt}
chunk = {chunk}
save_dt = 0.01
out = "{out}"

[grid]
q2_0 = {grid}
pole = 7.0
"""


def _sweep_toml(out, t_final="0.05", dt="0.001", chunk="8", grid="[0.0, 0.1, 0.2]"):
    return SWEEP_OK.format(out=out, t_final=t_final, dt=dt, chunk=chunk, grid=grid)


def _cor_with(path: Path, key: str, value: str) -> Path:
    lines = COR.read_text().splitlines()
    out, seen = [], False
    for line in lines:
        if line.startswith(f"# {key}:"):
            line, seen = f"# {key}: {value}", True
        out.append(line)
    if not seen:
        out.insert(0, f"# {key}: {value}")
    path.write_text("\n".join(out) + "\n")
    return path


@pytest.fixture()
def env(tmp_path):
    """Input files for the table; returns the placeholders of the argument templates."""
    d = tmp_path / "in"
    d.mkdir()
    (d / "afile").write_text("not a folder\n")
    (d / "folder").mkdir()
    (d / "latin1.toml").write_bytes("[sweep]\nkind = \"grid\"  # caf\xe9\n".encode("latin-1"))
    (d / "notoml.toml").write_text("[sweep\n")
    (d / "sweep.toml").write_text(_sweep_toml(tmp_path / "sweep_out"))
    (d / "sweep_dt0.toml").write_text(_sweep_toml(tmp_path / "o", dt="0.0"))
    (d / "sweep_dtnan.toml").write_text(_sweep_toml(tmp_path / "o", dt="nan"))
    (d / "sweep_dtbig.toml").write_text(_sweep_toml(tmp_path / "o", dt="1.0"))
    (d / "sweep_tinf.toml").write_text(_sweep_toml(tmp_path / "o", t_final="inf"))
    (d / "sweep_chunk.toml").write_text(_sweep_toml(
        tmp_path / "o", t_final="100.0", chunk="100000",
        grid="{start = 0.0, stop = 0.1, num = 100000}"))
    (d / "sweep_huge.toml").write_text(_sweep_toml(
        tmp_path / "o", grid="{start = 0.0, stop = 0.1, num = 100000}\nq1_0 = {start = 1.0, "
                             "stop = 2.0, num = 100000}"))
    (d / "sweep_outfile.toml").write_text(_sweep_toml(d / "afile"))
    (d / "sweep_kind.toml").write_text("[sweep]\nkind = \"nope\"\n")
    (d / "robust_draws.toml").write_text(
        f"[sweep]\nkind = \"robustness\"\nn_draws = 1e12\nout = \"{tmp_path / 'o'}\"\n")
    (d / "robust_out.toml").write_text(
        f"[sweep]\nkind = \"robustness\"\nn_draws = 4\nt_final = 0.01\nout = \"{d / 'afile'}\"\n")
    (d / "robust_t.toml").write_text(
        f"[sweep]\nkind = \"robustness\"\nt_final = nan\nout = \"{tmp_path / 'o'}\"\n")
    _cor_with(d / "mass_inf.csv", "mass", "inf")
    _cor_with(d / "mass_nan.csv", "mass", "nan")
    _cor_with(d / "rs_inf.csv", "radius_sphere", "inf")
    _cor_with(d / "rp_nan.csv", "radius_plate", "nan")
    _cor_with(d / "kn_inf.csv", "kn", "inf")
    _cor_with(d / "sphere.csv", "sphere", "unobtainium")
    (d / "latin1.csv").write_bytes(COR.read_bytes().replace(b"# notes:", b"# n\xe9tes:"))
    lines = COR.read_text().splitlines()
    (d / "e_big.csv").write_text("\n".join(lines[:-1] + ["1.0,1.5"]) + "\n")
    (d / "v_nan.csv").write_text("\n".join(lines[:-1] + ["nan,0.5"]) + "\n")
    return {"in": d, "out": tmp_path / "out", "root": tmp_path}


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


# (id, arguments, a word the message must contain). {in}: the input folder, {out}: a folder that
# does not exist yet (nothing may create it).
OUT_CASES = [
    ("--out {in}/afile", "afile"),
    ("--out {in}/afile/sub", "afile"),
]
CASES = [
    # inspect
    ("inspect", "inspect balancer3d --q 1,2,3", "--q"),
    ("inspect", "inspect balancer3d --q nan,0,0,0,0", "--q"),
    ("inspect", "inspect balancer3d --q 0,0,0,0,inf", "--q"),
    ("inspect", "inspect hopper --q 0,0,0,0,0", "hopper"),
    ("inspect", "inspect balancer3d --q 0,0,0,0,0 --config {in}/folder", "folder"),
    ("inspect", "inspect balancer3d --q 0,0,0,0,0 --config {in}/latin1.toml", "latin1.toml"),
    ("inspect", "inspect balancer3d --q 0,0,0,0,0 --config {in}/missing.toml", "missing.toml"),
    # tune-swivel
    *[("tune-swivel", f"tune-swivel {a}", w) for a, w in OUT_CASES],
    ("tune-swivel", "tune-swivel --out {out} --lr nan", "--lr"),
    ("tune-swivel", "tune-swivel --out {out} --lr 0", "--lr"),
    ("tune-swivel", "tune-swivel --out {out} --steps 0", "--steps"),
    ("tune-swivel", "tune-swivel --out {out} --n-robust 0", "--n-robust"),
    ("tune-swivel", "tune-swivel --out {out} --n-random -1", "--n-random"),
    ("tune-swivel", "tune-swivel --out {out} --simplex inf", "--simplex"),
    ("tune-swivel", "tune-swivel --out {out} --w-settle nan", "--w-settle"),
    ("tune-swivel", "tune-swivel --out {out} --seed -3", "--seed"),
    ("tune-swivel", "tune-swivel --out {out} --schedule 10 inf", "--schedule"),
    ("tune-swivel", "tune-swivel --out {out} --objective best", "--objective"),
    ("tune-swivel", "tune-swivel --out {out} --n-random 100000000", "--n-random"),
    ("tune-swivel", "tune-swivel --out {out} --n-robust 100000000000", "--n-robust"),
    ("tune-swivel", "tune-swivel --out {out} --config {in}/folder", "folder"),
    # sweep
    ("sweep", "sweep {in}/folder", "folder"),
    ("sweep", "sweep {in}/latin1.toml", "latin1.toml"),
    ("sweep", "sweep {in}/notoml.toml", "notoml.toml"),
    ("sweep", "sweep {in}/missing.toml", "missing.toml"),
    ("sweep", "sweep {in}/sweep_kind.toml", "kind"),
    ("sweep", "sweep {in}/sweep.toml --chunk 0", "--chunk"),
    ("sweep", "sweep {in}/sweep.toml --chunk 1.5", "--chunk"),
    *[("sweep", f"sweep {{in}}/sweep.toml {a}", w) for a, w in OUT_CASES],
    ("sweep", "sweep {in}/sweep_outfile.toml", "afile"),
    ("sweep", "sweep {in}/sweep_dt0.toml", "'dt'"),
    ("sweep", "sweep {in}/sweep_dtnan.toml", "'dt'"),
    ("sweep", "sweep {in}/sweep_dtbig.toml", "t_final"),
    ("sweep", "sweep {in}/sweep_tinf.toml", "t_final"),
    ("sweep", "sweep {in}/sweep_chunk.toml", "GiB"),
    ("sweep", "sweep {in}/sweep_huge.toml", "points"),
    ("sweep", "sweep {in}/robust_draws.toml", "n_draws"),
    ("sweep", "sweep {in}/robust_out.toml", "afile"),
    ("sweep", "sweep {in}/robust_t.toml", "t_final"),
    # restitution
    ("restitution", "restitution --dn 1 --kn 1e9 --mass 0.1 --v 1 --steps 0", "--steps"),
    ("restitution", "restitution --dn nan --kn 1e9 --mass 0.1 --v 1", "--dn"),
    ("restitution", "restitution --dn 1 --kn inf --mass 0.1 --v 1", "--kn"),
    ("restitution", "restitution --dn 1 --kn 1e9 --mass -1 --v 1", "--mass"),
    ("restitution", "restitution --dn 1 --kn 1e9 --mass 0.1 --v 1,nan", "--v"),
    ("restitution", "restitution --dn 1 --kn 1e9 --mass 0.1 --v 0", "--v"),
    ("restitution", "restitution --dn 1 --kn 1e9 --mass 0.1 --v 1,x", "--v"),
    ("restitution", "restitution --dn 1 --materials steel --radius 0.01 --v 1", "--materials"),
    ("restitution", "restitution --dn 1 --materials steel,steel --radius inf --v 1", "--radius"),
    ("restitution", "restitution --dn 1 --mass 0.1 --v 1", "--kn"),
    # fit-restitution
    ("fit-restitution", "fit-restitution {in}/missing.csv --out {out}", "missing.csv"),
    ("fit-restitution", "fit-restitution {in}/folder --out {out}", "folder"),
    ("fit-restitution", "fit-restitution {in}/latin1.csv --out {out}", "latin1.csv"),
    ("fit-restitution", "fit-restitution {in}/mass_inf.csv --out {out}", "'mass'"),
    ("fit-restitution", "fit-restitution {in}/mass_nan.csv --out {out}", "'mass'"),
    ("fit-restitution", "fit-restitution {in}/rs_inf.csv --out {out}", "radius_sphere"),
    ("fit-restitution", "fit-restitution {in}/rp_nan.csv --out {out}", "radius_plate"),
    ("fit-restitution", "fit-restitution {in}/kn_inf.csv --out {out}", "'kn'"),
    ("fit-restitution", "fit-restitution {in}/sphere.csv --out {out}", "unobtainium"),
    ("fit-restitution", "fit-restitution {in}/e_big.csv --out {out}", "column 'e'"),
    ("fit-restitution", "fit-restitution {in}/v_nan.csv --out {out}", "column 'v'"),
    *[("fit-restitution", f"fit-restitution {COR} {a}", w) for a, w in OUT_CASES],
    ("fit-restitution", f"fit-restitution {COR} --out {{out}} --law linear", "--law"),
    # charpoly
    ("charpoly", "charpoly --robot balancer2d --q2d 0 --pole 1e200", "--pole"),
    ("charpoly", "charpoly --robot balancer2d --q2d 0 --pole nan", "--pole"),
    ("charpoly", "charpoly --robot balancer2d --q2d 0 --pole 0", "--pole"),
    ("charpoly", "charpoly --robot balancer2d --q2d inf", "--q2d"),
    ("charpoly", "charpoly --robot balancer2d --q2d pi/0", "--q2d"),
    ("charpoly", "charpoly --robot wheelfoot --q2d 0 --radius -1", "--radius"),
    ("charpoly", "charpoly --robot wheelfoot --q2d 0", "--radius"),
    ("charpoly", "charpoly --robot hopper --q2d 0", "--robot"),
    # hop-to
    *[("hop-to", f"hop-to --x 2.0 {a}", w) for a, w in OUT_CASES],
    ("hop-to", "hop-to --x -1 --out {out}", "behind the robot"),
    ("hop-to", "hop-to --x 0 --out {out}", "behind the robot"),
    ("hop-to", "hop-to --x two --out {out}", "not a number"),
    ("hop-to", "hop-to --x nan --out {out}", "not a finite number"),
    ("hop-to", "hop-to --x 25 --out {out}", "beyond 20 m"),
    ("hop-to", "hop-to --x 2.0 --out {out} --tol 0", "--tol"),
    ("hop-to", "hop-to --x 2.0 --out {out} --config {in}/folder", "folder"),
    ("hop-to", "hop-to --x 1.0 -2 --out {out}", "behind the robot"),
    ("hop-to", "hop-to --x-range 1 30 4 --out {out}", "beyond 20 m"),
    ("hop-to", "hop-to --x-range 1 3 0 --out {out}", "--x-range N"),
    ("hop-to", "hop-to --x-range 1 3 2.5 --out {out}", "--x-range N"),
    ("hop-to", "hop-to --x-range 3 1 4 --out {out}", "must not exceed"),
    ("hop-to", "hop-to --x 2 --x-range 1 3 4 --out {out}", "one of the two"),
    ("hop-to", "hop-to --out {out}", "one of the two"),
    ("hop-to", "hop-to --x 2.0 --out {out} --launch-duration 1.2", "--launch-duration"),
    # optimise-launch
    *[("optimise-launch", f"optimise-launch --hop-length 0.4 --rounds 1 {a}", w)
      for a, w in OUT_CASES],
    ("optimise-launch", "optimise-launch --hop-length 0.4 --out {out} --tol nan", "--tol"),
    ("optimise-launch", "optimise-launch --hop-length 0.4 --out {out} --box-scale nan",
     "--box-scale"),
    ("optimise-launch", "optimise-launch --hop-length 0.4 --out {out} --search-launch-pole 5 inf",
     "--search-launch-pole"),
    ("optimise-launch", "optimise-launch --hop-length 0.4 --out {out} --search-launch-pole 9 5",
     "--search-launch-pole"),
    ("optimise-launch", "optimise-launch --hop-length 0.4 --out {out} --rounds 0", "--rounds"),
    ("optimise-launch", "optimise-launch --hop-length 0.4 --out {out} --starts 0", "--starts"),
    ("optimise-launch", "optimise-launch --hop-length nan --out {out}", "--hop-length"),
    ("optimise-launch", "optimise-launch --hop-length 5 --out {out}", "--hop-length"),
    ("optimise-launch", "optimise-launch --hop-length 0.4 --out {out} --launch-pole -2",
     "--launch-pole"),
    ("optimise-launch", "optimise-launch --hop-length 0.4 --out {out} --config {in}/folder",
     "folder"),
]


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse refusals
        rc = exc.code
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_table_covers_every_verb():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "verb")
    assert set(sub.choices) == {verb for verb, _, _ in CASES}


@pytest.mark.parametrize("verb,template,word", CASES,
                         ids=[f"{c[0]}:{c[1].split(' ', 1)[1][:60]}" for c in CASES])
def test_bad_input_one_line_exit_2_nothing_written(verb, template, word, env, capsys,
                                                   monkeypatch):
    monkeypatch.chdir(env["root"])
    argv = template.format(**env).split()
    assert argv[0] == verb
    before = _files(env["root"])
    rc, out, err = run_cli(argv, capsys)
    lines = err.strip().splitlines()
    assert rc == 2, (rc, out, err)
    assert len(lines) == 1, err
    assert "Traceback" not in err and "Error:" not in err.split("error:")[0]
    assert lines[0].startswith(f"jaxbal {verb}: error:"), lines[0]
    assert word in lines[0], lines[0]
    assert _files(env["root"]) == before  # nothing written, no folder created


@pytest.mark.skipif(os.geteuid() == 0, reason="permissions do not bind root")
def test_read_only_out_folder_refused_before_work(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        rc, _, err = run_cli(["fit-restitution", str(COR), "--out", str(ro / "x")], capsys)
    finally:
        ro.chmod(0o700)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "not writable" in err
    assert not (ro / "x").exists()


def test_unwritable_out_refused_by_probe(tmp_path, monkeypatch):
    """The write probe (not permission bits, which root ignores) decides: a folder where no
    file can be created is refused, naming it."""
    import tempfile

    from jaxbal.io import OutputError, check_out_dir

    def refuse(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    with pytest.raises(OutputError, match=f"{tmp_path}.*not writable"):
        check_out_dir(tmp_path / "new" / "deeper")


# ------------------------------------------------------------------------------ strict JSON


def test_stdout_documents_are_strict_json(capsys):
    rc, out, _ = run_cli(["charpoly", "--robot", "balancer2d", "--q2d", "0", "--pole", "7"],
                         capsys)
    assert rc == 0
    doc = strict_json(out)
    assert all(math.isfinite(v) for v in doc["gains"].values())
    # an impact that has not separated by the end: e is null, never NaN
    rc, out, _ = run_cli(["restitution", "--law", "hunt-crossley", "--kn", "1e9", "--dn", "1e11",
                          "--mass", "0.1", "--v", "0.01,1"], capsys)
    assert rc == 0
    doc = strict_json(out)
    assert None in doc["e"] and "note" in doc


def test_write_result_json_is_strict(tmp_path):
    from jaxbal.io import write_result

    rec = write_result(tmp_path / "r", "x", "t", metrics={"a": float("nan"),
                                                        "b": np.array([1.0, np.inf])})
    doc = strict_json((tmp_path / "r" / "x.json").read_text())
    assert doc["metrics"] == {"a": "nan", "b": [1.0, "inf"]} == rec["metrics"]


# ------------------------------------------------------------------------------ sweeps


def _read_outputs(out: Path):
    with open(out / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    return rows, strict_json((out / "sweep.json").read_text())


def test_sweep_diverged_rows_flagged_same_for_every_chunk(tmp_path, capsys):
    """A grid with diverging starts: peak torque nan on exactly the diverged rows, whatever the
    chunk size; every output parses strictly."""
    cfg = tmp_path / "s.toml"
    cfg.write_text(_sweep_toml(tmp_path / "o", t_final="0.3", grid="[0.0, 1.0]")
                   .replace("pole = 7.0", "pole = 7.0\ndq1_0 = [0.0, 50.0, 500.0]"))
    got = []
    for chunk in ("1", "4"):
        rc, _, err = run_cli(["sweep", str(cfg), "--chunk", chunk, "--out",
                              str(tmp_path / f"o{chunk}")], capsys)
        assert rc == 0, err
        rows, summary = _read_outputs(tmp_path / f"o{chunk}")
        got.append([(r["diverged"], r["peak_abs_tau_Nm"]) for r in rows])
        assert summary["n"] == len(rows) == 6
    assert got[0] == got[1]
    div = [d for d, _ in got[0]]
    assert "1" in div and "0" in div  # the grid has both kinds
    for d, tau in got[0]:
        assert (tau == "nan") == (d == "1")
        if d == "0":
            assert math.isfinite(float(tau))


def _pattern_outputs(out: Path):
    rows, summary = _read_outputs(out)
    assert summary["n"] == len(rows)  # csv and json of one run
    assert (out / "sweep.png").stat().st_size > 0
    return len(rows)


def test_sweep_interrupted_while_writing_keeps_previous_outputs(tmp_path, capsys, monkeypatch):
    import jaxbal.sweep as sw

    out = tmp_path / "o"
    first = tmp_path / "a.toml"
    first.write_text(_sweep_toml(out))
    assert run_cli(["sweep", str(first)], capsys)[0] == 0
    assert _pattern_outputs(out) == 3
    snapshot = {p.name: p.read_bytes() for p in out.iterdir()}

    second = tmp_path / "b.toml"
    second.write_text(_sweep_toml(out, grid="[0.0, 0.1, 0.2, 0.3]"))

    def interrupted(*a, **k):  # Ctrl-C after sweep.csv is written, before the PNG
        raise KeyboardInterrupt

    monkeypatch.setattr(sw, "plot", interrupted)
    rc, _, err = run_cli(["sweep", str(second)], capsys)
    assert rc == 130 and err.strip() == "jaxbal sweep: interrupted"
    assert {p.name: p.read_bytes() for p in out.iterdir()} == snapshot
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.toml", "b.toml", "o"]
    # into a folder that did not exist: nothing appears
    rc, _, _ = run_cli(["sweep", str(second), "--out", str(tmp_path / "new")], capsys)
    assert rc == 130 and not (tmp_path / "new").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.toml", "b.toml", "o"]


def test_sigint_during_publish_is_deferred_until_all_files_are_in(tmp_path):
    """Ctrl-C arriving while the staged files are renamed into place: the renames finish,
    then the interrupt is raised: the folder holds one run's files, all of them."""
    from jaxbal import io

    out = tmp_path / "o"
    out.mkdir()
    for name in ("a", "b", "c"):
        (out / name).write_text("old")
    real = os.replace
    calls = []

    def replace_and_interrupt(src, dst):
        if not calls:
            os.kill(os.getpid(), signal.SIGINT)
        calls.append(dst)
        real(src, dst)

    with pytest.raises(KeyboardInterrupt):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(io.os, "replace", replace_and_interrupt)
            with io.staged_dir(out) as stage:
                for name in ("a", "b", "c"):
                    (stage / name).write_text("new")
    assert len(calls) == 3
    assert sorted(p.name for p in out.iterdir()) == ["a", "b", "c"]
    assert {p.read_text() for p in out.iterdir()} == {"new"}


def test_sweep_killed_by_sigint_while_writing_leaves_one_complete_set(tmp_path):
    """A real SIGINT to a second run over the same folder (a separate process), sent as soon as
    its temporary output folder appears (it is writing): exit 130 with one line and the
    previous set in place, or (had it finished first) exit 0 with the new set; never a mixture,
    and no temporary folder left."""
    out = tmp_path / "o"
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text(_sweep_toml(out))
    b.write_text(_sweep_toml(out, grid="{start = 0.0, stop = 0.3, num = 2000}", chunk="2000"))
    cmd = [sys.executable, "-m", "jaxbal", "sweep"]
    subprocess.run(cmd + [str(a)], cwd=ROOT, check=True, capture_output=True, timeout=120)
    assert _pattern_outputs(out) == 3
    proc = subprocess.Popen(cmd + [str(b)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    t_end = time.monotonic() + 120
    while proc.poll() is None and time.monotonic() < t_end:
        if list(out.glob(".o.partial-*")):
            proc.send_signal(signal.SIGINT)
            break
        time.sleep(0.002)
    _, err = proc.communicate(timeout=120)
    assert "Traceback" not in err
    n = _pattern_outputs(out)
    if proc.returncode == 130:
        assert err.strip().splitlines() == ["jaxbal sweep: interrupted"]
        assert n == 3
    else:
        assert proc.returncode == 0 and n == 2000
    assert not list(tmp_path.rglob(".*partial*"))


def _time_to_start_handler() -> float:
    """Median wall time (s) of an interpreter that imports ``jaxbal._entry`` and exits: from
    then on a ``python -m jaxbal`` process has its start-up SIGINT handler in place. (A SIGINT
    before it, while the interpreter itself starts, is Python's to handle.)"""
    ts = []
    for _ in range(3):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import jaxbal._entry"], cwd=ROOT, check=True)
        ts.append(time.perf_counter() - t0)
    return sorted(ts)[1]


@pytest.mark.parametrize("when", ["importing", "running"])
def test_ctrl_c_during_start_up_is_one_line(tmp_path, when):
    """A SIGINT while the command line is still starting (importing its verbs and JAX: sent
    at twice the time an interpreter takes to reach the start-up handler, which is measured
    first because this machine's speed drifts) or already running (1 s) ends with exit 130 and
    one line, no traceback, and no output folder."""
    delay_s = 2.0 * _time_to_start_handler() if when == "importing" else 1.0
    cfg = tmp_path / "s.toml"
    out = tmp_path / "o"
    cfg.write_text(_sweep_toml(out, grid="{start = 0.0, stop = 0.3, num = 2000}", chunk="2000"))
    proc = subprocess.Popen([sys.executable, "-m", "jaxbal", "sweep", str(cfg)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].endswith("interrupted"), err
    assert not out.exists() and not list(tmp_path.rglob(".*partial*"))


def test_interrupt_handler_imports_nothing():
    """The start-up SIGINT handler may run in the middle of an import (NumPy's, when the
    signal comes while the command line is still loading); it must not import anything then.
    With every import refused and jaxbal.io not loaded, it still ends with exit 130 and one
    line."""
    code = ("import builtins, sys\n"
            "from jaxbal.cli import _interrupted\n"
            "h = _interrupted('sweep')\n"
            "sys.modules.pop('jaxbal.io', None)\n"
            "def refuse(*a, **k):\n"
            "    raise ImportError('import from a signal handler')\n"
            "builtins.__import__ = refuse\n"
            "h(2, None)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 130, r.stderr
    assert r.stderr.strip().splitlines() == ["jaxbal sweep: interrupted"]


# ------------------------------------------------------------------------------ horizons


def test_horizon_not_a_multiple_of_save_every_is_simulated_in_full():
    from jaxbal.sim import balanced_state, simulate_balancer2d

    p = b2d.load_params()
    x0 = balanced_state(p, 0.3)
    x0 = x0._replace(q=x0.q + jnp.array([0.02, 0.0]))
    sparse, dense = (jax.jit(lambda x, k=k: simulate_balancer2d(
        p, x, pole=7.0, t_final=0.019, dt=1e-3, save_every=k))(x0) for k in (10, 1))
    np.testing.assert_allclose(sparse.traj.ts, [0.0, 0.01, 0.019], atol=1e-15)
    np.testing.assert_array_equal(sparse.traj.ys.q[-1], dense.traj.ys.q[-1])
    np.testing.assert_array_equal(sparse.traj.ys.q[1], dense.traj.ys.q[10])


def test_sampled_rollout_tail_matches_dense():
    from jaxbal.integrate import sampled_rollout

    def plant(t, x, u, a):
        return jnp.stack([x[1], -x[0] + u])

    def ctrl(t, x, c, a):
        return -0.5 * x[1], c + 1

    kw = dict(period=0.01, n_substeps=2, n_periods=23)
    dense, sparse = (jax.jit(lambda x, k=k: sampled_rollout(plant, ctrl, x, 0, save_every=k,
                                                           **kw))(jnp.array([1.0, 0.0]))
                     for k in (1, 10))
    np.testing.assert_allclose(sparse.ts, [0.0, 0.1, 0.2, 0.23], atol=1e-15)
    np.testing.assert_array_equal(sparse.ys[-1], dense.ys[-1])
    np.testing.assert_array_equal(sparse.ys[:3], dense.ys[::10][:3])
    np.testing.assert_array_equal(sparse.us[:3], dense.us[::10][:3])
    assert int(sparse.c_final) == 23


@pytest.mark.parametrize("dt,word", [(0.0, "dt must be"), (float("nan"), "dt must be"),
                                     (1.0, "longer than t_final")])
def test_bad_step_names_the_fields(dt, word):
    from jaxbal.sim import balanced_state, simulate_balancer2d

    p = b2d.load_params()
    with pytest.raises(ValueError, match=word):
        simulate_balancer2d(p, balanced_state(p, 0.0), pole=7.0, t_final=0.019, dt=dt)


# ------------------------------------------------------------------------------ properties

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-10**30, max_value=10**30),
    st.sampled_from([0.0, -0.0, 1e-320, 1e308, -1.0, 0.5, 2.0]),
)
values = st.one_of(numbers, st.booleans(), st.text(max_size=8),
                   st.lists(st.integers(0, 3), max_size=3))


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    return "[" + ", ".join(_toml_value(x) for x in v) + "]"


def _fields_are_valid(p: b2d.Params) -> bool:
    vals = [float(getattr(p, f)) for f in p._fields]
    return all(math.isfinite(v) and v > 0 for v in vals)


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(field=st.sampled_from(["g", "m1", "l1", "lc1", "I1", "m2", "l2", "lc2", "I2", "extra"]),
       value=values, drop=st.booleans())
def test_parameter_file_loads_valid_or_refuses(tmp_path_factory, field, value, drop):
    """Any one field of the 2D balancer's file replaced (or removed, or an unknown one added):
    the loader returns finite positive parameters or raises ConfigError, nothing else."""
    base = (ROOT / "jaxbal" / "configs" / "balancer2d.toml").read_text().splitlines()
    lines = []
    for line in base:
        key = line.split("=")[0].strip()
        if key == field and line[:1] != "[":
            if drop:
                continue
            line = f"{field} = {_toml_value(value)}"
        lines.append(line)
    if field == "extra" and not drop:
        lines.insert(lines.index("[simulator]   # the plant (\"simulator's model\" row of "
                                 "Table 3.1)") + 1, f"extra = {_toml_value(value)}")
    path = tmp_path_factory.mktemp("cfg") / "b.toml"
    path.write_text("\n".join(lines) + "\n")
    try:
        p = b2d.load_params(path)
    except ConfigError as exc:
        assert str(path) in str(exc) and "\n" not in str(exc)
        return
    assert _fields_are_valid(p)


@settings(max_examples=100, deadline=None)
@given(data=st.binary(max_size=200))
def test_any_bytes_as_config_load_or_refuse(tmp_path_factory, data):
    from jaxbal.config import read_toml

    path = tmp_path_factory.mktemp("raw") / "x.toml"
    path.write_bytes(data)
    try:
        out = read_toml(path)
    except ConfigError as exc:
        assert str(path) in str(exc)
        return
    assert isinstance(out, dict)


meta_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["inf", "-inf", "nan", "0", "-0.0", "1e-320", "1e308", "", "x", "0.0127"]),
)


@settings(max_examples=150, deadline=None)
@given(key=st.sampled_from(["mass", "mass_plate", "kn", "radius_sphere", "radius_plate"]),
       value=meta_values,
       row=st.tuples(st.floats(allow_nan=True, allow_infinity=True),
                     st.floats(allow_nan=True, allow_infinity=True)))
def test_cor_csv_loads_valid_or_refuses(tmp_path_factory, key, value, row):
    """One metadata value and one data row of a COR file replaced by anything: the reader
    gives a finite positive K_n and mass and data with v > 0, 0 < e <= 1, or a ConfigError."""
    d = tmp_path_factory.mktemp("cor")
    path = _cor_with(d / "x.csv", key, value)
    with open(path, "a") as fh:
        fh.write(f"{row[0]!r},{row[1]!r}\n")
    try:
        ds = restitution.read_cor_csv(path)
    except ConfigError as exc:
        assert str(path) in str(exc) and "\n" not in str(exc)
        return
    assert math.isfinite(ds.kn) and ds.kn > 0
    assert math.isfinite(ds.mass) and ds.mass > 0
    assert np.all(np.isfinite(ds.v)) and np.all(ds.v > 0)
    assert np.all((ds.e > 0) & (ds.e <= 1))


def test_fit_memory_is_per_block_not_per_file(monkeypatch):
    """The fit simulates at most FIT_CHUNK impacts at once: with blocks of 8, a file of 20 rows
    is fitted by scanning three blocks (the impact is traced on 8 speeds only), and the damping
    found is the one the synthetic file was drawn with, within its standard error."""
    ds = restitution.read_cor_csv(COR)
    ds = dataclasses.replace(ds, v=ds.v[:20], e=ds.e[:20])
    shapes = []
    real = restitution.impact

    def spy(v, *a, **k):
        shapes.append(tuple(v.shape))
        return real(v, *a, **k)

    monkeypatch.setattr(restitution, "impact", spy)
    monkeypatch.setattr(restitution, "FIT_CHUNK", 8)
    (fit,) = restitution.fit_damping([ds], "new", n_iter=8, steps_per_contact=32)
    assert shapes and set(shapes) == {(8,)}
    assert fit.n == 20 and fit.converged
    dn_true = float(ds.meta["dn_true"])
    assert abs(fit.d - dn_true) < 4 * fit.d_sigma, (fit.d, dn_true, fit.d_sigma)
