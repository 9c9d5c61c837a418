"""Where a closed-loop sample's time goes: the loop with one block removed, against the loop itself.

    python benchmarks/ablate_loop.py [--scenarios ff_hc,iss_hc]

Each variant is the source of experiments/loop.py with one kernel call taken out (text
substitution, compiled with the same options as the loop). All variants of all scenarios are
prepared first and advanced in interleaved 10 000-sample chunks; the best chunk of each is
reported in ns/sample, so a contended moment of this shared machine hits every variant alike.
A removed block's cost is its difference to `base` (marginal: the rest of the sample may overlap
part of it, and without it the data differ).
"""

from __future__ import annotations

import argparse
import sys
import time
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from numba import njit  # noqa: E402

from piezorun import config  # noqa: E402
from piezorun.experiments import loop as loop_module  # noqa: E402
from piezorun.experiments import runner  # noqa: E402
from piezorun.experiments.scenarios import TABLE4  # noqa: E402
from piezorun.jit import _OPTIONS  # noqa: E402

VARIANTS: dict[str, list[tuple[str, str]]] = {
    "base": [],
    "no chain": [("        ax_, ai_ = chain_sample(k, v_dac, CH, ex, ei, ed)\n",
                  "        ax_, ai_ = v_dac * 0.1, v_dac * 0.01\n")],
    "no identification": [("        if identify:\n            dt = cp[CP_RATE] * T", "        if identify > 1:\n            dt = cp[CP_RATE] * T")],
    "no board filter": [("        lti_step(BF, Ls, us_app, us_app)\n", ""),
                        ("            lti_step(BF, Lu, u_app, u_app)\n", "            pass\n")],
    "no compensator step": [("            qh_hat = qh_hat_step(qh_hat, u_prev, u, du, a_h, b_h, c_h, kq_h)\n", "")],
    "no observer": [("        observer_step(O, x_m, q_m, us_f, dus_f, b0_h, a_h, b_h, c_h, cp[CP_B0CHK], cp[CP_ACHK], cp[CP_DUCHK])\n", "")],
}


def variant(subs: list[tuple[str, str]]):
    """closed_loop compiled from loop.py with the substitutions applied (not cached)."""
    src = Path(loop_module.__file__).read_text()
    for old, new in subs:
        if old not in src:
            raise SystemExit(f"ablate_loop.py: the loop no longer contains {old.strip()!r}; update VARIANTS")
        src = src.replace(old, new)
    src = src.replace("@loop_kernel\ndef closed_loop", "def closed_loop")
    src = src.replace('@njit(cache=True, inline="always")', '@njit(inline="always")')
    mod = types.ModuleType("piezorun.experiments._ablated")
    mod.__package__ = "piezorun.experiments"
    exec(compile(src, "<ablated loop>", "exec"), mod.__dict__)
    opts = {k: v for k, v in _OPTIONS.items() if k != "cache"}
    return njit(**opts)(mod.closed_loop)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenarios", default="ff_hc,iss_hc")
    ap.add_argument("--chunks", type=int, default=13)
    args = ap.parse_args()
    names = args.scenarios.split(",")
    cfg = config.load(ROOT / "configs" / "table4.toml")
    kernels = {name: variant(subs) for name, subs in VARIANTS.items()}
    loops = {(s.name, v): runner.prepare(cfg, s, log_all=False) for s in TABLE4 if s.name in names for v in kernels}
    original = runner.closed_loop
    try:
        for (_, v), lp in loops.items():
            runner.closed_loop = kernels[v]
            lp.advance(1000)       # compiles
        best = {key: float("inf") for key in loops}
        for _ in range(args.chunks):
            for (s, v), lp in loops.items():
                runner.closed_loop = kernels[v]
                t0 = time.perf_counter()
                lp.advance(10_000)
                best[(s, v)] = min(best[(s, v)], (time.perf_counter() - t0) / 10_000 * 1e9)
    finally:
        runner.closed_loop = original
    print("| variant | " + " | ".join(f"{s} [ns/sample]" for s in names) + " |")
    print("|---|" + "---|" * len(names))
    for v in kernels:
        print(f"| {v} | " + " | ".join(f"{best[(s, v)]:.0f}" for s in names) + " |")


if __name__ == "__main__":
    main()
