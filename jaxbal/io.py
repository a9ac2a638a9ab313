"""Writing results: one PNG + NPZ + JSON per figure id, written together or not at all.

Every experiment (and CLI verbs that write to ``--out``) uses :func:`write_result`, so that
``DIR/<id>.png``, ``DIR/<id>.npz`` (the time series behind the plot) and ``DIR/<id>.json``
(``{"id", "title", "config", "metrics", "thesis", "notes", "chapter"}``) always look the same, and
``experiments/run_all.py`` can turn any output folder into ``report.md`` (``--report-only``).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import secrets
import shutil
import signal
import tempfile
import threading
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

__all__ = ["write_result", "to_jsonable", "fig_sort_key", "dumps",
           "OutputError", "check_out_dir", "staged_dir", "discard_staged"]

#: Temporary folders of the :func:`staged_dir` blocks now open (removed by :func:`discard_staged`
#: when a process must stop at once).
_OPEN_STAGES: set[Path] = set()


class OutputError(ValueError):
    """An output folder cannot be written (it is a file, lies under a file, or is read-only)."""


def dumps(obj: Any, **kw) -> str:
    """Strict JSON of ``obj``: :func:`to_jsonable` first, then ``allow_nan=False``, so that the
    text parses with any strict JSON parser (non-finite floats become ``"nan"``/``"inf"``)."""
    return json.dumps(to_jsonable(obj), allow_nan=False, **kw)


def write_json(path: str | Path, obj: Any, indent: int | None = 1) -> Path:
    """Write ``obj`` as strict JSON (:func:`dumps`) to ``path`` through ``path + ".tmp"`` and a
    rename, so that an interrupted run never leaves a file that looks complete."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(dumps(obj, indent=indent))
    os.replace(tmp, path)
    return path


def check_out_dir(path: str | Path, what: str = "--out") -> Path:
    """Check, before any work, that the folder ``path`` can be created or written.

    Refused (:class:`OutputError`, the message naming ``what`` and the path): ``path`` is an
    existing file; a component above it is a file; the nearest existing folder above it (or the
    folder itself) does not accept a new file (tested by creating and removing one, so that
    read-only mounts and permissions are both caught). Nothing is left behind.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{what} {p}: exists and is not a folder")
    anc = p
    while not anc.exists():
        if anc.is_symlink():
            raise OutputError(f"{what} {p}: {anc} is a broken link")
        anc = anc.parent
    if not anc.is_dir():
        raise OutputError(f"{what} {p}: {anc} is a file, not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".jaxbal-probe-", dir=anc)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{what} {p}: folder {anc} is not writable ({exc.strerror})") from None
    return p


@contextlib.contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Hold SIGINT back until the block ends, so that a group of renames completes.

    The Python-level handler is swapped (a signal mask would not do: the process-directed
    signal then goes to another thread, and Python raises in the main thread all the same);
    a SIGINT received meanwhile is passed on to the previous handler afterwards.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    old = signal.signal(signal.SIGINT, lambda signum, frame: got.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
    if got:
        if callable(old):
            old(signal.SIGINT, None)
        elif old == signal.SIG_DFL:
            raise KeyboardInterrupt


@contextlib.contextmanager
def staged_dir(out_dir: str | Path, what: str = "--out") -> Iterator[Path]:
    """Write a run's outputs into a temporary folder; publish them together at the end.

    Yields a fresh folder next to (or inside) ``out_dir`` on the same file system. When the
    block ends normally, a new ``out_dir`` is that folder renamed; into an existing one, each
    file is renamed over its namesake (other files there are kept), with SIGINT held back
    until the last rename. When the block raises (an error, Ctrl-C), the temporary folder is
    removed and ``out_dir`` is as it was: a run's files appear together or not at all.
    """
    out = check_out_dir(out_dir, what)
    anc = out if out.exists() else out.parent
    while not anc.exists():
        anc = anc.parent
    while True:  # registered before it exists, so that an interrupt handler never misses it
        tmp = anc / f".{out.name or 'out'}.partial-{secrets.token_hex(6)}"
        _OPEN_STAGES.add(tmp)
        try:
            tmp.mkdir()  # mode 0777 less the umask: the published folder's mode
            break
        except FileExistsError:
            _OPEN_STAGES.discard(tmp)
        except OSError:
            _OPEN_STAGES.discard(tmp)
            raise
    try:
        yield tmp
        with _sigint_deferred():
            if not out.exists():
                out.parent.mkdir(parents=True, exist_ok=True)
                os.rename(tmp, out)
                return
            for src in sorted(tmp.rglob("*")):
                if src.is_dir():
                    continue
                dst = out / src.relative_to(tmp)
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        _OPEN_STAGES.discard(tmp)


def discard_staged() -> None:
    """Remove the temporary folders of every open :func:`staged_dir` (their outputs were never
    published), for a process about to exit without unwinding (an interrupt handler)."""
    for tmp in list(_OPEN_STAGES):
        shutil.rmtree(tmp, ignore_errors=True)
        _OPEN_STAGES.discard(tmp)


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

    The three files are written to a temporary folder and renamed into ``out_dir`` together
    (:func:`staged_dir`); the JSON is strict (no NaN/Infinity literals).

    Args:
        fig: a matplotlib figure; saved at 120 dpi and closed.
        data: arrays behind the plot (saved with ``np.savez``).
        metrics: measured numbers.
        config: the inputs that produced the figure (so it can be reproduced).
        thesis: the thesis's values for the same quantities, where it states them.
        notes: free text shown under the figure in the report.
        chapter: heading under which the report groups the figure.
    """
    record = {
        "id": fig_id,
        "title": title,
        "chapter": chapter,
        "config": to_jsonable(dict(config or {})),
        "metrics": to_jsonable(dict(metrics or {})),
        "thesis": to_jsonable(dict(thesis or {})),
        "notes": notes,
    }
    text = json.dumps(record, indent=2, allow_nan=False)
    with staged_dir(out_dir, "output folder") as out:
        if fig is not None:
            import matplotlib.pyplot as plt

            try:
                fig.savefig(out / f"{fig_id}.png", dpi=120, bbox_inches="tight")
            finally:
                plt.close(fig)
        if data is not None:
            np.savez(out / f"{fig_id}.npz", **{k: np.asarray(v) for k, v in data.items()})
        (out / f"{fig_id}.json").write_text(text)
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
