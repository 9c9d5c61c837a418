#!/usr/bin/env python
# usage: python benchmarks/ab_loop.py CHECKOUT_A CHECKOUT_B [ROUNDS]   (two git worktrees of piezorun; 3 rounds)
"""A/B of the closed loop: alternate two checkouts in child processes (ROUNDS children each); thread-CPU
median per sample [ns] over the reference kernel timed in the same child (bench_chain.loop_rates), and
the best chunk over all of a checkout's children over the reference kernel's best; below 1 is faster.
On a loaded machine the best chunks are the steadier figure (a child's median moves with the load)."""
import json, os, subprocess, sys
CHILD = r'''
import sys, json, importlib.util
spec = importlib.util.spec_from_file_location("bc", sys.argv[1] + "/benchmarks/bench_chain.py")
bc = importlib.util.module_from_spec(spec); sys.modules["bc"] = bc; spec.loader.exec_module(bc)  # dataclasses look the module up
from piezorun import config
from piezorun.experiments.scenarios import TABLE4
cfg = config.load(sys.argv[1] + "/configs/table4.toml")
r = bc.loop_rates(cfg, TABLE4, runs=1)
print(json.dumps({k: [v["cpu_median"], v["cpu_best"]] for k, v in r.items()}))
'''
repos = sys.argv[1:3]
rounds = int(sys.argv[3]) if len(sys.argv) > 3 else 3
out = {r: [] for r in repos}
for it in range(rounds):
    for r in repos:
        env = dict(os.environ, PYTHONPATH=r)
        p = subprocess.run([sys.executable, "-c", CHILD, r], env=env, capture_output=True, text=True, cwd=r)
        if p.returncode:
            raise SystemExit(f"{r}: child failed:\n{p.stderr[-2000:]}")
        d = json.loads(p.stdout.strip().splitlines()[-1])
        out[r].append(d)
        print(r, {k: f"{v[0]:.0f} ns ({v[0] / d['reference'][0]:.2f}x), best {v[1]:.0f}" for k, v in d.items()},
              flush=True)
import numpy as np
for s in out[repos[0]][0]:
    if s == "reference":
        continue
    a, b = (np.median([d[s][0] / d["reference"][0] for d in out[r]]) for r in repos)
    print(f"{s}: x ref {repos[0]} {a:.3f}, {repos[1]} {b:.3f}; B / A = {b / a:.3f}")
    ns = [min(d[s][1] for d in out[r]) for r in repos]
    a, b = (n / min(d["reference"][1] for d in out[r]) for n, r in zip(ns, repos))
    print(f"{s}: best chunk x best ref {repos[0]} {a:.3f} ({ns[0]:.0f} ns), {repos[1]} {b:.3f} ({ns[1]:.0f} ns); "
          f"B / A = {b / a:.3f}")
