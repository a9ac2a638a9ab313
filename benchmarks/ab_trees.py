"""Time workloads of benchmarks/contact_throughput.py in two or more source trees, alternating.

This machine's speed drifts by up to 2.5x over minutes, so trees timed one after the other do
not compare; here each round runs every tree once (a child process per tree and round), and the
ratio is read round by round. Example (the code as filed against this tree)::

    git worktree add --detach /tmp/filed 5f9663a
    python benchmarks/ab_trees.py --workloads hop_b1,b3d_b1 --rounds 3 /tmp/filed .
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

_CODE = r'''
import json, sys
tree, here, want = sys.argv[1], sys.argv[2], sys.argv[3].split(",")
sys.path.insert(0, tree); sys.path.insert(0, here)
import jax
jax.config.update("jax_enable_x64", True)
import contact_throughput as ct
import jaxbal
assert jaxbal.__file__.startswith(tree), jaxbal.__file__
gens = {"plant": ct._plant_workloads, "hop": ct._hop_workloads, "b2d": ct._b2d_workloads,
        "b3d": ct._b3d_workloads, "wheel": ct._wheel_workloads}
res = {}
for g in sorted({w.split("_")[0] for w in want}):
    for name, fn, args, B in gens[g](False):
        if name in want:
            r, _ = ct._timed(fn, args, 3)
            res[name] = {"compile_s": r["compile_s"], "run_s": r["run_s"]}
print(json.dumps(res))
'''


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trees", nargs="+", help="source trees (checkouts or git worktrees)")
    ap.add_argument("--workloads", required=True,
                    help="comma-separated names from contact_throughput.py (e.g. hop_b1)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", help="write the rounds here")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error(f"--rounds must be at least 1, got {args.rounds}")
    trees = [str(Path(t).resolve()) for t in args.trees]
    for t in trees:
        if not (Path(t) / "jaxbal" / "__init__.py").is_file():
            ap.error(f"{t}: not a jaxbal source tree (no jaxbal/__init__.py)")
    rounds = []
    for i in range(args.rounds):
        row = {}
        for t in trees:
            p = subprocess.run([sys.executable, "-c", _CODE, t, str(HERE), args.workloads],
                               capture_output=True, text=True, cwd="/")
            if p.returncode:
                print(p.stderr[-2000:], file=sys.stderr)
                return 1
            row[t] = json.loads(p.stdout)
            print(i, t, {k: round(v["run_s"], 4) for k, v in row[t].items()}, flush=True)
        rounds.append(row)
    if args.json:
        tmp = Path(args.json + ".tmp")
        tmp.write_text(json.dumps({"trees": trees, "rounds": rounds}, indent=2))
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
