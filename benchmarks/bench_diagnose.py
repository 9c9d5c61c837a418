"""Many-seed check of `piezorun diagnose` on measured runs with undeclared effects: a confusion matrix.

    python benchmarks/bench_diagnose.py [--seeds 10] [--short]

For every effect of the library, plus null runs (no effect) and an effect outside the library
(a quadratic sensor nonlinearity), measured runs are simulated with random plausible
parameters, written to CSV, and diagnosed from the file alone.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from piezorun import config  # noqa: E402
from piezorun.analysis.diagnose import diagnose  # noqa: E402
from piezorun.analysis.measured import read_run, write_csv  # noqa: E402
from piezorun.experiments.simulate import random_effect, simulate_run, with_effect  # noqa: E402

TRUTHS = ["none", "creep", "second_resonance", "actuator_dynamics", "drift", "periodic_disturbance", "sensor_quadratic"]
ANSWERS = ["none", "creep", "second_resonance", "actuator_dynamics", "drift", "periodic_disturbance", "unexplained"]
EXPECTED = {"sensor_quadratic": "unexplained"}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--short", action="store_true", help="halve every excitation segment")
    ap.add_argument("--write", action="store_true", help="write the matrix to benchmarks/diagnose_confusion.md")
    args = ap.parse_args()
    base = config.load(ROOT / "configs" / "measured_run.toml")
    if args.short:
        d = base.model_dump()
        for seg in d["measurement"]["excitation"]:
            seg["duration"] /= 2
        base = config.from_dict(d)
    counts = {t: {a: 0 for a in ANSWERS} for t in TRUTHS}
    cuts = {t: [] for t in TRUTHS}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for truth in TRUTHS:
            for seed in range(args.seeds):
                rng = np.random.default_rng(10_000 + seed)
                cfg = with_effect(base, random_effect(truth, rng), 500 + seed)
                cols, _ = simulate_run(cfg)
                path = Path(tmp) / "run.csv"
                write_csv(path, cols)
                res = diagnose(read_run(path))
                counts[truth][res["effect"]] += 1
                cuts[truth].append(res["residual_rms_before"] / res["residual_rms_after"])
                print(f"{truth:22s} seed {seed}: {res['effect']:22s} cut {cuts[truth][-1]:6.2f}x", flush=True)
    dt = time.perf_counter() - t0
    lines = ["# Diagnosis on runs with undeclared effects", "",
             f"Command: `python benchmarks/bench_diagnose.py --seeds {args.seeds}{' --short' if args.short else ''} --write`. "
             "Rows: the truth plant's effect (random plausible parameters); columns: what `diagnose` answered from "
             "the file alone. 'cut' is residual RMS before / after on the validation blocks.", "",
             "| truth \\ answer | " + " | ".join(ANSWERS) + " | correct | median cut |",
             "|---|" + "---|" * (len(ANSWERS) + 2)]
    for t in TRUTHS:
        want = EXPECTED.get(t, t)
        row = [str(counts[t][a]) for a in ANSWERS]
        lines.append(f"| {t} | " + " | ".join(row) + f" | {counts[t][want]}/{args.seeds} | {np.median(cuts[t]):.2f}x |")
    lines.append(f"\n{len(TRUTHS) * args.seeds} diagnoses in {dt:.0f} s ({dt / (len(TRUTHS) * args.seeds):.1f} s each)")
    print("\n".join(lines))
    if args.write:
        (ROOT / "benchmarks" / "diagnose_confusion.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
