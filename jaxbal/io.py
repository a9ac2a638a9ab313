"""Writing results: one PNG + NPZ + JSON per figure id, and a Markdown report over a folder.

Every experiment (and CLI verbs that write to ``--out``) uses :func:`write_result`, so that
``DIR/<id>.png``, ``DIR/<id>.npz`` (the time series behind the plot) and ``DIR/<id>.json``
(``{"id", "title", "config", "metrics", "thesis", "notes", "chapter"}``) always look the same, and
:func:`build_report` can turn any output folder into ``report.md``.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["write_result", "build_report", "to_jsonable", "fig_sort_key"]


def to_jsonable(x: Any) -> Any:
    """Convert numpy/JAX scalars and arrays (recursively) into JSON-friendly Python values.

    Non-finite floats become the strings ``"nan"``, ``"inf"`` or ``"-inf"`` (JSON has no NaN).
    """
    if isinstance(x, Mapping):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if hasattr(x, "shape") and hasattr(x, "dtype"):
        arr = np.asarray(x)
        if arr.ndim == 0:
            return to_jsonable(arr.item())
        return [to_jsonable(v) for v in arr.tolist()]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return v
    return x


def write_result(
    out_dir: str | Path,
    fig_id: str,
    title: str,
    *,
    fig=None,
    data: Mapping[str, Any] | None = None,
    metrics: Mapping[str, Any] | None = None,
    config: Mapping[str, Any] | None = None,
    thesis: Mapping[str, Any] | None = None,
    notes: str | None = None,
    chapter: str | None = None,
) -> dict:
    """Write ``<id>.png`` (if ``fig``), ``<id>.npz`` (if ``data``) and ``<id>.json``.

    Args:
        fig: a matplotlib figure; saved at 120 dpi and closed.
        data: arrays behind the plot (saved with ``np.savez``).
        metrics: measured numbers.
        config: the inputs that produced the figure (so it can be reproduced).
        thesis: the thesis's values for the same quantities, where it states them.
        notes: free text shown under the figure in the report.
        chapter: heading under which the report groups the figure.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if fig is not None:
        import matplotlib.pyplot as plt

        fig.savefig(out / f"{fig_id}.png", dpi=120, bbox_inches="tight")
        plt.close(fig)
    if data is not None:
        np.savez(out / f"{fig_id}.npz", **{k: np.asarray(v) for k, v in data.items()})
    record = {
        "id": fig_id,
        "title": title,
        "chapter": chapter,
        "config": to_jsonable(dict(config or {})),
        "metrics": to_jsonable(dict(metrics or {})),
        "thesis": to_jsonable(dict(thesis or {})),
        "notes": notes,
    }
    (out / f"{fig_id}.json").write_text(json.dumps(record, indent=2))
    return record


def fig_sort_key(fig_id: str):
    """Sort ``fig3.10`` after ``fig3.9``: split into text and integer parts."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", fig_id)]


def _fmt(v: Any) -> str:
    """A metric for the report: floats to 4 significant digits; lists of up to 16 entries in
    full, longer ones as their first 6 and last 2 entries and their length (the record's JSON
    keeps every value)."""
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list) and len(v) <= 16:
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, list):
        head = ", ".join(_fmt(x) for x in v[:6])
        tail = ", ".join(_fmt(x) for x in v[-2:])
        return f"[{head}, …, {tail}] ({len(v)} values)"
    if isinstance(v, dict):
        return ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items())
    return str(v)


def build_report(out_dir: str | Path, title: str = "jaxbal report", preamble: str = "") -> Path:
    """Collect every ``<id>.json`` under ``out_dir`` into ``out_dir/report.md``.

    Sections are grouped by the record's ``chapter`` and ordered by figure id; each shows the
    picture (if any), the metrics, and the thesis's values where given.
    """
    out = Path(out_dir)
    records = []
    for p in sorted(out.rglob("*.json")):
        try:
            rec = json.loads(p.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue
        if not isinstance(rec, dict) or "id" not in rec or "metrics" not in rec:
            continue
        rec["_dir"] = p.parent.relative_to(out)
        records.append(rec)
    records.sort(key=lambda r: (str(r.get("chapter") or ""), fig_sort_key(str(r["id"]))))
    lines = [f"# {title}", ""]
    if preamble:
        lines += [preamble, ""]
    chapter = object()
    for rec in records:
        if rec.get("chapter") != chapter:
            chapter = rec.get("chapter")
            lines += [f"## {chapter or 'Other results'}", ""]
        lines += [f"### {rec['id']}: {rec['title']}", ""]
        png = out / rec["_dir"] / f"{rec['id']}.png"
        if png.exists():
            lines += [f"![{rec['id']}]({(rec['_dir'] / (rec['id'] + '.png')).as_posix()})", ""]
        if rec.get("notes"):
            lines += [rec["notes"], ""]
        if rec.get("metrics"):
            lines += ["| metric | jaxbal | thesis |", "|---|---|---|"]
            thesis = rec.get("thesis") or {}
            for k, v in rec["metrics"].items():
                lines.append(f"| {k} | {_fmt(v)} | {_fmt(thesis.get(k, ''))} |")
            extra = [k for k in thesis if k not in rec["metrics"]]
            for k in extra:
                lines.append(f"| {k} | | {_fmt(thesis[k])} |")
            lines.append("")
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
