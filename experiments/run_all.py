"""Run every chapter's experiments and write ``OUT/report.md`` (the ``make demo`` job).

Each ``experiments/ch*.py`` module with a ``main(argv)`` function is run with
``--out OUT/<module>``; a chapter that fails is reported (with its traceback in the report) and
makes the whole run exit non-zero, after the others have run.

The report (:func:`write_report`) shows every figure's metrics one per row, with units, and
beside each metric that the thesis states (``experiments/thesis_values.py``) the thesis's value,
the ratio jaxbal/thesis, the difference and a mark (pass / near / far against the registry's
tolerance). A summary table of all those comparisons opens the report. Nested metric dicts are
flattened (``a.b.c``; lists of dicts as ``a[0].b``); figures written from the same run (identical
metrics in the same folder) share one table, under the first of them.

``python -m experiments.run_all --report-only --out DIR`` rewrites ``DIR/report.md`` from the
JSON files already there, without running anything.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import pkgutil
import re
import sys
import time
import traceback
from pathlib import Path
from typing import Any

if not __package__:  # run by path (python experiments/X.py): the repository root on the path
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import experiments
from experiments.thesis_values import NEAR_FACTOR, NOT_REPRODUCED, REGISTRY, ThesisValue
from jaxbal.io import _fmt, fig_sort_key

MISSING = object()
MARKS = ("pass", "near", "far", "missing")

# unit suffixes of metric names, longest first; matched at the end of the last key component
_UNIT_SUFFIXES = (
    ("_m_s", "m/s"), ("_rad_s", "rad/s"), ("_per_s2", "1/s²"), ("_per_s", "1/s"),
    ("_pct", "%"), ("_deg", "deg"), ("_rad", "rad"), ("_ms", "ms"), ("_Nm", "N m"),
    ("_nm", "N m"), ("_N", "N"), ("_V", "V"), ("_kg", "kg"), ("_s", "s"), ("_m", "m"),
)


def chapter_modules() -> list[str]:
    names = [m.name for m in pkgutil.iter_modules(experiments.__path__) if m.name.startswith("ch")]
    return sorted(names)


# ----------------------------------------------------------------------------- metric handling

def flatten(metrics: Any, prefix: str = "") -> dict[str, Any]:
    """Flatten nested dicts into ``{"a.b.c": value}``; a list whose items are all dicts is
    flattened with indices (``a[0].b``); other lists and scalars are kept as values."""
    out: dict[str, Any] = {}
    if isinstance(metrics, dict):
        if not metrics and prefix:
            out[prefix] = {}
        for k, v in metrics.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(metrics, list) and metrics and all(isinstance(x, dict) for x in metrics):
        for i, v in enumerate(metrics):
            out.update(flatten(v, f"{prefix}[{i}]"))
    else:
        out[prefix] = metrics
    return out


_INDEX = re.compile(r"^(.*?)((?:\[\d+\])+)$")


def lookup(flat: dict[str, Any], key: str) -> Any:
    """The value of ``key`` in a flattened metric dict, where ``key`` may end in list indices
    (``"eta_actual[0]"``, ``"intervals[0][1]"``); :data:`MISSING` if absent."""
    if key in flat:
        return flat[key]
    m = _INDEX.match(key)
    if not m or m.group(1) not in flat:
        return MISSING
    v = flat[m.group(1)]
    for i in (int(s) for s in re.findall(r"\[(\d+)\]", m.group(2))):
        if not isinstance(v, list) or i >= len(v):
            return MISSING
        v = v[i]
    return v


def as_number(v: Any) -> Any:
    """JSON's stand-ins for non-finite floats ("nan", "inf", "-inf") back to floats."""
    if isinstance(v, str) and v in ("nan", "inf", "-inf"):
        return float(v)
    return v


def unit_of(key: str) -> str:
    """The unit a metric's name ends in (``settling_time_s`` -> ``s``), or ``""``."""
    last = key.split(".")[-1]
    last = re.sub(r"(\[\d+\])+$", "", last)
    for suffix, unit in _UNIT_SUFFIXES:
        if last.endswith(suffix) and len(last) > len(suffix):
            return unit
    return ""


def tolerance_text(tv: ThesisValue) -> str:
    u = f" {tv.unit}" if tv.unit else ""
    if tv.kind == "rel":
        return f"±{tv.tol * 100:g} %"
    if tv.kind == "abs":
        return f"±{tv.tol:g}{u}"
    if tv.kind == "factor":
        return f"×÷{tv.tol:g}"
    if tv.kind == "equal":
        return "equal"
    return f"{tv.kind} {_fmt(float(tv.value)) if not isinstance(tv.value, bool) else tv.value}{u}"


def mark(tv: ThesisValue, j: Any) -> str:
    """pass / near / far for a jaxbal value ``j`` against a registry entry (see
    experiments/thesis_values.py for the rules), ``missing`` if there is no value."""
    if j is MISSING:
        return "missing"
    t = tv.value
    if tv.kind == "equal":
        if isinstance(t, bool) or isinstance(j, bool):
            return "pass" if bool(j) == bool(t) and isinstance(j, bool) else "far"
        return "pass" if isinstance(j, (int, float)) and float(j) == float(t) else "far"
    if isinstance(j, bool) or not isinstance(j, (int, float)):
        return "far"
    j = float(j)
    if not math.isfinite(j):
        return "far"
    if tv.kind in ("<", "<=", ">", ">="):
        ok = {"<": j < t, "<=": j <= t, ">": j > t, ">=": j >= t}[tv.kind]
        return "pass" if ok else "far"
    if tv.kind == "abs":
        d, lim = abs(j - t), tv.tol
        return "pass" if d <= lim else "near" if d <= NEAR_FACTOR * lim else "far"
    if t == 0:
        return "far"
    r = j / t
    if tv.kind == "rel":
        d = abs(r - 1.0)
        return "pass" if d <= tv.tol else "near" if d <= NEAR_FACTOR * tv.tol else "far"
    if tv.kind == "factor":
        if r <= 0:
            return "far"
        d = max(r, 1.0 / r)
        return "pass" if d <= tv.tol else "near" if d <= tv.tol ** NEAR_FACTOR else "far"
    raise ValueError(f"unknown comparison kind {tv.kind!r}")


def jaxbal_value(tv: ThesisValue, flats: dict[str, dict[str, Any]]) -> Any:
    """The jaxbal side of a registry entry: the metric (``|metric|`` if ``magnitude``), or
    ``metric / over`` where ``over`` is given; :data:`MISSING` if any part is absent."""
    flat = flats.get(tv.fig)
    if flat is None:
        return MISSING
    j = as_number(lookup(flat, tv.key))
    if j is MISSING:
        return MISSING
    if tv.over is not None:
        fig, key = tv.over.split(":", 1) if ":" in tv.over else (tv.fig, tv.over)
        den = as_number(lookup(flats.get(fig, {}), key))
        if den is MISSING:
            return MISSING
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in (j, den)):
            return float("nan")
        if tv.magnitude:
            j, den = abs(j), abs(den)
        return j / den if den != 0 else float("nan")
    if tv.magnitude and isinstance(j, (int, float)) and not isinstance(j, bool):
        return abs(j)
    return j


def compare(tv: ThesisValue, j: Any) -> dict[str, Any]:
    """One comparison row: jaxbal and thesis values, ratio, difference, mark."""
    row = {"jaxbal": j, "thesis": tv.value, "ratio": None, "difference": None,
           "mark": mark(tv, j)}
    numeric = (isinstance(j, (int, float)) and not isinstance(j, bool)
               and isinstance(tv.value, (int, float)) and not isinstance(tv.value, bool))
    if numeric and math.isfinite(float(j)):
        row["difference"] = float(j) - float(tv.value)
        if tv.value != 0:
            row["ratio"] = float(j) / float(tv.value)
    return row


def comparison_label(tv: ThesisValue) -> str:
    label = tv.key
    if tv.over is not None:
        label = f"{tv.key} / {tv.over}"
    if tv.magnitude:
        label = f"abs({label})"
    return label


def _cell(v: Any) -> str:
    if v is MISSING:
        return "—"
    if v is None:
        return ""
    return _fmt(v).replace("|", "\\|")


def _thesis_cell(tv: ThesisValue) -> str:
    v = _fmt(tv.value) if not isinstance(tv.value, bool) else ("yes" if tv.value else "no")
    if tv.kind in ("<", "<=", ">", ">="):
        v = f"{tv.kind} {v}"
    if tv.stated:
        v = f"{v} ({tv.stated})"
    return v.replace("|", "\\|")


def _jaxbal_cell(j: Any) -> str:
    if isinstance(j, bool):
        return "yes" if j else "no"
    return _cell(j)


# ----------------------------------------------------------------------------- the report

def load_records(out: Path) -> list[dict]:
    """Every result JSON under ``out``: records written by ``write_result`` and, as records
    with ``id`` = the file's stem, other JSON objects (such as ``hop.json``)."""
    recs, plain = [], []
    for p in sorted(out.rglob("*.json")):
        try:
            rec = json.loads(p.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError, OSError):
            continue
        if not isinstance(rec, dict):
            continue
        d = p.parent.relative_to(out)
        if "id" in rec and "metrics" in rec:
            recs.append({**rec, "_dir": d})
        elif "id" not in rec:
            plain.append({"id": p.stem, "title": f"{p.name} (numbers of this folder's run)",
                          "metrics": rec, "_dir": d, "_plain": True})
    chapters = {r["_dir"]: r.get("chapter") for r in recs}
    for r in plain:
        r["chapter"] = chapters.get(r["_dir"])
    records = recs + plain
    records.sort(key=lambda r: (str(r.get("chapter") or "~"), fig_sort_key(str(r["id"]))))
    return records


def _summary(comparisons: list[tuple[ThesisValue, dict]]) -> list[str]:
    counts = {m: sum(1 for _, c in comparisons if c["mark"] == m) for m in MARKS}
    lines = ["## Summary: jaxbal against the thesis", "",
             f"{len(comparisons)} comparisons: " + ", ".join(f"{counts[m]} {m}" for m in MARKS)
             + f". Marks: `pass` within the tolerance, `near` within {NEAR_FACTOR:g}× it "
             f"(for ×÷ tolerances: within its square), `far` beyond, `missing` when no output "
             "has the metric. Thesis values and tolerances: `experiments/thesis_values.py`.", "",
             "| figure | quantity | jaxbal | thesis | jaxbal/thesis | jaxbal − thesis | "
             "tolerance | mark | thesis source |",
             "|---|---|---|---|---|---|---|---|---|"]
    for tv, c in comparisons:
        u = f" {tv.unit}" if tv.unit else ""
        what = (tv.what or tv.key).replace("|", "\\|")
        lines.append(f"| {tv.fig} | {what} (`{comparison_label(tv)}`){u and ','}{u} | "
                     f"{_jaxbal_cell(c['jaxbal'])} | {_thesis_cell(tv)} | {_cell(c['ratio'])} | "
                     f"{_cell(c['difference'])} | {tolerance_text(tv)} | **{c['mark']}** | "
                     f"{tv.cite} |")
    if NOT_REPRODUCED:
        lines += ["", "Thesis numbers that no experiment measures yet:", ""]
        lines += [f"- {where}: {what} ({value})" for where, what, value in NOT_REPRODUCED]
    return lines + [""]


def write_report(out_dir: str | Path, title: str = "jaxbal: reproduction report",
                 preamble: str = "", registry: tuple[ThesisValue, ...] = REGISTRY) -> Path:
    """Collect every result JSON under ``out_dir`` into ``out_dir/report.md`` (written to a
    temporary name, then renamed)."""
    out = Path(out_dir)
    records = load_records(out)
    flats: dict[str, dict[str, Any]] = {}
    for r in records:
        flats.setdefault(str(r["id"]), flatten(r.get("metrics") or {}))
    comparisons = [(tv, compare(tv, jaxbal_value(tv, flats))) for tv in registry]
    by_fig: dict[str, list[tuple[ThesisValue, dict]]] = {}
    for tv, c in comparisons:
        by_fig.setdefault(tv.fig, []).append((tv, c))

    # figures with identical metrics in the same folder share the first one's table
    owner: dict[str, str] = {}
    first_of: dict[tuple, str] = {}
    for r in records:
        if not r.get("metrics"):
            continue
        sig = (str(r["_dir"]), json.dumps(r["metrics"], sort_keys=True))
        owner[r["id"]] = first_of.setdefault(sig, r["id"])
    members: dict[str, list[str]] = {}
    for fid, own in owner.items():
        members.setdefault(own, []).append(fid)

    lines = [f"# {title}", ""]
    if preamble:
        lines += [preamble, ""]
    lines += _summary(comparisons)
    chapter = object()
    for rec in records:
        fid = str(rec["id"])
        if rec.get("chapter") != chapter:
            chapter = rec.get("chapter")
            lines += [f"## {chapter or 'Other results'}", ""]
        lines += [f"### {fid}: {rec['title']}", ""]
        png = out / rec["_dir"] / f"{fid}.png"
        if png.exists():
            lines += [f"![{fid}]({(rec['_dir'] / (fid + '.png')).as_posix()})", ""]
        if rec.get("notes"):
            lines += [rec["notes"], ""]
        own = owner.get(fid)
        if own is not None and own != fid:
            lines += [f"Metrics: the same run as {own}; its table (above) lists them"
                      + (" and this figure's thesis comparisons." if fid in by_fig else "."), ""]
            continue
        if not rec.get("metrics") and fid not in by_fig:
            continue
        flat = flats.get(fid, {})
        shown = set()
        rows = []
        for member in members.get(fid, [fid]):
            for tv, c in by_fig.get(member, []):
                name = comparison_label(tv) + (f" ({member})" if member != fid else "")
                unit = tv.unit or ("" if tv.over else unit_of(tv.key))
                rows.append(f"| {name} | {unit} | {_jaxbal_cell(c['jaxbal'])} | "
                            f"{_thesis_cell(tv)} | {_cell(c['ratio'])} | "
                            f"{_cell(c['difference'])} | **{c['mark']}** ({tolerance_text(tv)};"
                            f" {tv.cite}) |")
                if tv.over is None and not tv.magnitude:
                    shown.add(tv.key)
        legacy = {k: v for k, v in (rec.get("thesis") or {}).items()
                  if v not in ("", None, "[withheld]")
                  and not any(re.sub(r"(\[\d+\])+$", "", tv.key) == k
                              for m in members.get(fid, [fid]) for tv, _ in by_fig.get(m, []))}
        for k, v in flat.items():
            if k in shown:
                continue
            rows.append(f"| {k} | {unit_of(k)} | {_jaxbal_cell(as_number(v))} | "
                        f"{_cell(legacy.pop(k)) if k in legacy else ''} | | | |")
        for k, v in legacy.items():
            rows.append(f"| {k} | {unit_of(k)} | | {_cell(v)} | | | |")
        lines += ["| metric | unit | jaxbal | thesis | jaxbal/thesis | jaxbal − thesis | mark |",
                  "|---|---|---|---|---|---|---|", *rows, ""]
    path = out / "report.md"
    tmp = out / f".report.md.{os.getpid()}.tmp"
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)
    return path


def metric_snapshot(out_dir: str | Path, registry: tuple[ThesisValue, ...] = REGISTRY) -> dict:
    """``{figure id: flattened metrics}`` for every figure the registry refers to (its own
    figure and any ``over`` figure) that ``out_dir`` holds: the stored outputs that
    tests/test_report.py checks the registry against."""
    flats = {}
    for r in load_records(Path(out_dir)):
        flats.setdefault(str(r["id"]), flatten(r.get("metrics") or {}))
    figs = {tv.fig for tv in registry}
    figs |= {tv.over.split(":", 1)[0] for tv in registry if tv.over and ":" in tv.over}
    return {f: flats[f] for f in sorted(figs, key=fig_sort_key) if f in flats}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out", help="output folder (default: out)")
    ap.add_argument("--only", default=None, help="comma-separated chapter modules to run")
    ap.add_argument("--report-only", action="store_true",
                    help="only rewrite OUT/report.md from the JSON files in OUT")
    ap.add_argument("--snapshot", default=None, metavar="FILE",
                    help="with --report-only: also write the metrics of the figures the thesis "
                         "registry refers to into FILE (JSON)")
    args = ap.parse_args(argv)
    from experiments._common import check_out_arg

    check_out_arg(ap, args.out)
    out = Path(args.out)
    if args.snapshot and not args.report_only:
        ap.error("--snapshot needs --report-only")
    if args.report_only:
        if not out.is_dir():
            ap.error(f"--out: no such folder {str(out)!r}")
        print(f"report: {write_report(out)}")
        if args.snapshot:
            snap = Path(args.snapshot)
            tmp = snap.with_name(f".{snap.name}.{os.getpid()}.tmp")
            tmp.write_text(json.dumps(metric_snapshot(out), indent=1, sort_keys=True) + "\n")
            tmp.replace(snap)
            print(f"snapshot: {snap}")
        return 0
    out.mkdir(parents=True, exist_ok=True)
    mods = chapter_modules()
    if args.only:
        wanted = args.only.split(",")
        unknown = [w for w in wanted if w not in mods]
        if unknown:
            ap.error(f"unknown chapter module(s) {unknown}; known: {mods}")
        mods = wanted
    timings, failures = {}, {}
    for name in mods:
        print(f"== {name}", flush=True)
        t0 = time.perf_counter()
        try:
            mod = importlib.import_module(f"experiments.{name}")
            rc = mod.main(["--out", str(out / name)])
            if rc:
                failures[name] = f"exit code {rc}"
        except Exception:  # noqa: BLE001 - report and continue with the other chapters
            failures[name] = traceback.format_exc()
            print(failures[name], file=sys.stderr)
        timings[name] = time.perf_counter() - t0
        print(f"   {name}: {timings[name]:.1f} s", flush=True)
    pre = ["Generated by `make demo` (`python -m experiments.run_all`). All numbers are float64.",
           "", "| chapter script | wall time (s) | status |", "|---|---|---|"]
    for name in mods:
        status = "ok" if name not in failures else "FAILED"
        pre.append(f"| {name} | {timings[name]:.1f} | {status} |")
    for name, tb in failures.items():
        pre += ["", f"**{name} failed:**", "", "```", tb.strip(), "```"]
    path = write_report(out, preamble="\n".join(pre))
    print(f"report: {path}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
