"""Sweep throughput on Dask: cases per second with 1 vs 2 workers, and the scheduling overhead per case.

    python benchmarks/bench_sweep.py [--cases 12]

Runs the same cases (short CI config, one scenario each) three ways in this process: a plain
loop of run_case, a LocalCluster with 1 worker, and one with 2 workers.
"""

from __future__ import annotations

import piezorun

piezorun.configure_process()   # as the command: BLAS threads, numba cache keyed on the sources

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from piezorun.experiments.sweep import load_sweep, run_case, run_sweep  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", type=int, default=12)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        sw = Path(tmp) / "sweep.toml"
        sw.write_text(f'base = "{ROOT / "configs" / "ci_short.toml"}"\nseeds = {args.cases}\nscenarios = ["ff_hc"]\n')
        _, _, cases = load_sweep(sw)
        run_case(cases[0].config_json, ["ff_hc"])  # warm the kernels' cache
        t0 = time.perf_counter()
        for c in cases:
            run_case(c.config_json, ["ff_hc"])
        plain = time.perf_counter() - t0
        res = {}
        for w in (1, 2):
            t0 = time.perf_counter()
            run_sweep(sw, Path(tmp) / f"out{w}", workers=w)
            res[w] = time.perf_counter() - t0
    n = len(cases)
    print(f"machine: {os.cpu_count()} cores; {n} cases (ci_short config, scenario ff_hc)")
    print(f"plain loop:        {n / plain:.3f} cases/s ({plain / n:.2f} s per case)")
    for w, dt in res.items():
        print(f"Dask, {w} worker(s): {n / dt:.3f} cases/s; speed-up vs plain {plain / dt:.2f}x "
              f"(includes cluster start-up); overhead per case vs plain loop x {w}: {(dt - plain / w) / n:.2f} s")


if __name__ == "__main__":
    main()
