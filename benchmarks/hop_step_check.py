"""Is the hop's RK4 step coarser than it needs to be? The same 128 hops at h = 1e-4, 5e-5 (the
configured step) and 2.5e-5 s, the controller at 10 kHz throughout.

The hops: the thesis's launch state, 63 states near it and 64 draws from twice the thesis's box
(the launch states of ``benchmarks/contact_throughput.py``). Printed: the largest change of hop
length, landing capture error, final foot x and flight time against h = 2.5e-5 s, over the near
states and over the box draws that rebalance, and whether the rebalanced flags agree.

Run: ``python benchmarks/hop_step_check.py`` (about a minute).
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from contact_throughput import _box, _near  # noqa: E402

from jaxbal.hopsim import THESIS_ETA, default_settings, hop_summary, simulate_hop  # noqa: E402
from jaxbal.robots import hopper2d as hop  # noqa: E402

KEYS = ("hop_length_m", "landing_capture_error_m", "rebalanced", "diverged", "final_foot_x_m",
        "flight_duration_s")


def batch(P, h):
    def one(eta):
        s = default_settings(eta_d=eta, hop_length=0.5, pole_balance=5.0)
        r = hop_summary(P, simulate_hop(P, s, h=h, period=1e-4, save_every=100,
                                        launch_duration=1.6, checkpoint=False))
        return tuple(r[k] for k in KEYS)

    return jax.jit(jax.vmap(one))


def main() -> None:
    P = hop.load_params()
    etas = jnp.asarray(np.vstack([np.asarray(THESIS_ETA)[None], _near(63), _box(64)]))
    res = {h: [np.asarray(o) for o in batch(P, h)(etas)] for h in (1e-4, 5e-5, 2.5e-5)}
    ref = res[2.5e-5]
    for h in (1e-4, 5e-5):
        r = res[h]
        ok = r[2] & ref[2]
        print(f"h = {h:g} s: rebalanced {int(r[2].sum())}/128 (reference {int(ref[2].sum())}), "
              f"flags equal: {bool((r[2] == ref[2]).all())}, diverged {int(r[3].sum())}")
        for i, k in enumerate(KEYS):
            if k in ("rebalanced", "diverged"):
                continue
            near = np.abs(r[i] - ref[i])[:64].max()
            box = np.abs(r[i] - ref[i])[64:][ok[64:]]
            print(f"  {k:26s} max |change| near {near:.2e}, box (rebalanced) "
                  f"{box.max() if box.size else float('nan'):.2e}")


if __name__ == "__main__":
    main()
