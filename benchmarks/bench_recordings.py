"""Size and speed of the recordings of one scenario, per format.

    python benchmarks/bench_recordings.py [--config configs/table4.toml] [--scenario iss_hc] [--duration S]

Runs the scenario once (the signal table kept in memory), then writes it with each writer and
reads it back, timing each step, and prints bytes per sample per signal for: the .mcap (zstd
chunks of protobuf messages), the .rrd as piezorun writes it (every varying signal a series of one
entity on one time column, the convergence every 10th row, constants static) and, for reference,
the whole table sent to a single Rerun entity (every entity's chunks carry their own 16-byte row ids
and 8-byte time column: an entity per quantity, as before, had made the .rrd 2x the .mcap).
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

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from piezorun import config  # noqa: E402
from piezorun.experiments.runner import run_scenario  # noqa: E402
from piezorun.experiments.scenarios import by_name  # noqa: E402
from piezorun.io import signals as sig  # noqa: E402


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "table4.toml"))
    ap.add_argument("--scenario", default="iss_hc")
    ap.add_argument("--duration", type=float, default=None, help="override reference.duration [s]")
    args = ap.parse_args()

    import rerun as rr

    from piezorun.io.load import read_rrd
    from piezorun.io.mcap_writer import McapWriter, read
    from piezorun.io.rerun_writer import RerunWriter

    d = config.load(args.config).model_dump()
    if args.duration:
        d["reference"]["duration"] = args.duration
        d["experiment"]["warmup"] = min(d["experiment"]["warmup"], args.duration / 2)
    cfg = config.from_dict(d)
    res, t_sim = _timed(lambda: run_scenario(cfg, by_name(args.scenario)))
    tab = sig.table(res.log, res.truth)
    t = res.t
    n, m = tab.shape
    chunk = int(round(0.1 * cfg.daq.sample_rate_hz))   # the run hands the recorders 0.1 s chunks
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        def write(writer):
            for i in range(0, n, chunk):
                writer.write(t[i:i + chunk], tab[i:i + chunk])
            writer.close()

        mcap = Path(tmp, "a.mcap")
        _, w_mcap = _timed(lambda: write(McapWriter(mcap, metadata={"units": {s.name: s.unit for s in sig.SPECS}})))
        _, r_mcap = _timed(lambda: read(mcap))
        rows.append(("mcap (zstd protobuf)", mcap.stat().st_size, w_mcap, r_mcap))

        rrd = Path(tmp, "a.rrd")
        _, w_rrd = _timed(lambda: write(RerunWriter(rrd, config_hash="bench", scenario=args.scenario, properties={})))
        _, r_rrd = _timed(lambda: read_rrd(rrd))
        rows.append(("rrd (piezorun's entities)", rrd.stat().st_size, w_rrd, r_rrd))

        one = Path(tmp, "one.rrd")

        def single():
            rec = rr.RecordingStream("bench", recording_id="bench", send_properties=False)
            rec.save(str(one))
            for i in range(0, n, RerunWriter.BATCH):
                idx = [rr.TimeColumn("time", duration=sig.time_ns(t[i:i + RerunWriter.BATCH]).astype("timedelta64[ns]"))]
                rec.send_columns("/all", indexes=idx, columns=rr.Scalars.columns(scalars=tab[i:i + RerunWriter.BATCH]))
            rec.flush()
            rec.disconnect()

        _, w_one = _timed(single)
        rows.append(("rrd, one entity (reference)", one.stat().st_size, w_one, float("nan")))
    print(f"{args.scenario} of {Path(args.config).name}: {n} samples x {m} signals "
          f"({n * m * 8 / 1e6:.1f} MB of float64), simulated in {t_sim:.1f} s; {os.cpu_count()} cores, load "
          f"{os.getloadavg()[0]:.1f}")
    print(f"{'file':<30}{'bytes':>12}{'B/sample/signal':>17}{'write [s]':>11}{'read [s]':>10}")
    for name, size, w, r in rows:
        print(f"{name:<30}{size:>12}{size / (n * m):>17.2f}{w:>11.2f}{r:>10.2f}")
    const = sum(1 for j in range(m) if np.all(tab[:, j] == tab[0, j]) or np.all(np.isnan(tab[:, j])))
    print(f"{const} of {m} signals constant over this run (logged once, static, in the .rrd)")


if __name__ == "__main__":
    main()
