"""Speed and memory of the simulation core, as ratios measured in one process on this machine.

    python benchmarks/bench_chain.py [--write]

1. Closed-loop controller samples per second for each scenario (plant substeps included, the
   in-memory signal log included, recordings excluded), against the same kernels run as plain
   Python (numba's ``py_func`` of every kernel, swapped in for the run) over a shorter horizon.
2. The full default `piezorun run configs/table4.toml` split into simulation, Rerun, MCAP and
   tables + figures.
3. `piezorun diagnose` of a 30 s, 10 kHz measured run split into nominal fit, effect fits, report.
4. Peak resident memory of a 10 s run at the default sample rate (a child process).
5. First-run JIT compilation (empty cache) against a cached start (child processes).

--write puts the report into benchmarks/README.md.
"""

from __future__ import annotations

import sys as _sys
from pathlib import Path as _Path

# this checkout's piezorun, not the installed one (from a worktree the editable install is another tree's)
_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))

import piezorun  # noqa: E402

piezorun.configure_process()   # as the command: BLAS threads, numba cache keyed on the sources

import argparse
import contextlib
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from piezorun import config  # noqa: E402
from piezorun.experiments.runner import prepare  # noqa: E402
from piezorun.experiments.scenarios import TABLE4  # noqa: E402

DEFAULT = ROOT / "configs" / "table4.toml"

NOTES = """
## Where the time goes (profile notes)

- **Closed loop**: every kernel call passes one flat block, and the small block kernels are inlined
  at numba IR level (`inline="always"`). perf (with a perf map of the jitted loop and an
  instruction histogram) showed numba's atomic reference counting still at about a quarter of a
  sample: an incref/decref pair around every inlined kernel that loops over its block, which
  numba's pruning pass leaves in place. The loops are now compiled without reference counting
  (`piezorun/jit.py`: they allocate nothing and borrow every array), with the numpy error model
  (no zero test per division) and fused multiply-adds: ff 425 -> 330 ns/sample best case. The
  filter kernels then take their block layout, read once per sample (reading n and S back from
  the float block in each of ~20 calls cost more than their arithmetic): open chain 186 -> 134 ns.
  The compensator moves W0 by Newton on the log form of w e^w = z (one log1p instead of three
  exp). Ablation of the present loop (interleaved best-of chunks, ISS + HC, ~370 ns/sample):
  the chain ~150 ns, identification (three RLS) ~65 ns, the board filter ~40 ns, the
  compensator's step ~40 ns, the observer ~10 ns.
- **This machine**: a shared VM; contended chunks come in bursts at about half speed. The same
  build has measured closed-loop medians from 1.5 to 3.5 M samples/s for one scenario within an
  hour (uncontended ~290 ns/sample for ff, ~360 ns for ISS + HC), and the command's wall 5.7-9.6 s
  (A/B runs on 2026-12-12). The scenarios are timed in turn, chunk by chunk, so contention hits
  them alike; 'best chunk' shows the uncontended speed, and the open-loop chain timed between
  the chunks shows the share of the machine the run had. The tables above are one run's: of the
  four written on the evening of 2026-12-12 two met every target and two, contended, read
  closed-loop medians of 1.6-2.0 M samples/s with the same best chunks (every other target met).
- **Full run**: the command had measured 13.6 s while the in-process figure read 9.4 s (start-up,
  imports - scipy.signal alone ~1 s - and first touches of fresh memory, which this VM serves at
  0.3-4 GB/s). Then: each recording is written by its own thread while the loop (nogil)
  simulates; MCAP chunks use zstd's fast level -5 (ratio 1.52 on the ISS + HC table against
  1.65 at -1 and at the default 3, in a quarter of the default's time) with the message index
  and protobuf encoding built in bulk; Rerun gets 25k-row batches (its per-call cost dominated at
  5k); a finished scenario keeps only the signals the tables and figures read (peak 970 -> 690
  MB). Since: the sensor errors are drawn once per config and shared by its eight runs
  (0.4 s); the command freezes the imported objects out of the garbage collector (`gc.freeze`;
  its full collections had scanned the ~1e6 objects of numba, scipy, rerun and matplotlib,
  0.4-0.8 s a run); the time-series figure has fixed margins (tight_layout drew every text twice:
  0.75 -> 0.35 s). Where the command's time goes now (per-thread CPU from /proc, py-spy with
  `--gil`): imports 2-3 s on one core; then per recorded scenario ~0.4 s of the main thread,
  ~0.4 s of the MCAP thread, ~0.25 s of the Rerun thread and ~0.4 s in Rerun's own encoder
  thread; the GIL is held ~5 s of a ~8 s run and the two cores are ~60 % busy, so neither is the
  single limit. Tried and not kept (no gain measurable above this VM's noise, A/B over 6 runs
  each): the writers in two forked processes fed through pipes (slower: 6.0 against 3.4 s for
  four tables, the children's own imports and the pipe transfer included), the section-9 study
  in a thread, recordings closed in the background while the next scenario runs, matplotlib
  imported in a background thread.
- **diagnose**: bases are cached by what they depend on (the drive path; the charge per hysteresis
  rate; the mechanics; a mode per frequency and damping), independent FOH recurrences run side
  by side writing only the sampled positions, the drift's hat functions are a sparse block, and
  the second mode's joint refinement holds the hysteresis rate. The second-resonance search
  (frequency and damping, two mode responses on the 4x grid per step) is still the largest part.
- **Compilation**: IR inlining makes the first compile slower (the cache folder is named by a hash
  of the sources, so a stale kernel is never loaded after an edit or upgrade).
- **Board restructuring (issue 13, 2026-12-14)**: the loop became board_step -> DAC -> chain -> log
  on declared block layouts (a Board named tuple of blocks, the board's constants read once per
  call, its outputs through a report block). Same machine, same evening, contended by other
  sessions, so only ratios within one run compare. `bench_chain.py` before the change (21:16,
  machine at 96 % of its best): closed-loop medians ff 2.32, ff_hc 2.01, iss 2.07, iss_hc 1.80 M
  samples/s (full log 2.59, 2.30, 2.30, 2.05); after (22:32, the machine at 26 %): 0.63, 0.53,
  0.56, 0.49 (full log 0.53, 0.50, 0.48, 0.48; stopped after the full-run split to free the
  machine); these two runs measure the load, not the code.
  Same run, alternating main and the branch three times each (`loop_rates`' chunks, logging
  excluded; median of each run's chunks, wall / thread CPU time, M samples/s): main ff
  1.15/2.14, 0.92/2.07, 1.14/2.17; branch 0.82/1.88, 1.20/2.35, 1.21/2.34; ff_hc main
  1.02/1.82, 0.76/1.79, 0.99/1.84, branch 0.74/1.79, 1.13/2.04, 1.10/2.00; iss main 0.78/1.89,
  0.83/1.86, 1.06/1.93, branch 0.84/1.74, 0.79/2.11, 1.12/2.06; iss_hc main 0.96/1.65,
  0.72/1.63, 0.93/1.66, branch 0.72/1.57, 1.05/1.83, 0.96/1.80. Median of the three CPU-time
  medians, branch / main: ff 1.10, ff_hc 1.09, iss 1.09, iss_hc 1.09: as fast (the RLS blocks'
  offsets are now constants; their order n stays a run-time read, since with n constant LLVM
  unrolls the loops and shares products, which changed the last bit of P).
- **Memory**: `run_scenario` alone holds the whole-run signal log (69 doubles per sample, the first
  figure above). The commands keep only what their tables and figures read (Table 4: 7 signals
  and the final estimates; the plant-effect runs, which had held twelve whole logs, 1.4 GB: the
  errors): the loop logs chunk by chunk into one buffer that the recorders copy from. The
  sensor-noise arrays on the plant grid (drawn once per config) are held whole; recordings are
  written in chunks while the run goes.

## Issue 24 items 1, 3, 4, 6 and issue 25 item 5 (perf branch, 2026-12-20)

Measured on this 2-core VM at load averages of 20-26 (six sessions compiling and testing): wall
times are mostly waiting, so speeds are given as thread CPU beside the reference kernel
(`../shared/tools/reference_kernel.py`, timed in the same process between the chunks).

- **bench_chain.py** now times each 10 000-sample chunk in thread CPU (`time.thread_time`) and wall,
  reports median and best of each, and loads the reference kernel's numba function into the process
  (`benchmarks/reference.py`: its imports, constants and functions, not its own timing loop); a
  figure in ns/sample is also a ratio to it. Smoke run (`loop_rates`, `configs/ci_short.toml`, one
  run, load ~20): thread-CPU median ff 576, ff_hc 616, iss 675, iss_hc 713 ns/sample against the
  reference's 273 (2.1x, 2.3x, 2.5x, 2.6x); open-loop chain 233 (0.85x); wall medians 3.6-4.8 us
  (6-8x the CPU time: the machine's other jobs). Issue 24's quiet figures were ff ~250, iss_hc ~350
  against 150-170 ns (1.5-2.3x); the loop kernels are unchanged here (item 2 waits for the board
  restructuring). `ablate_loop.py` reports a variant whose loop diverges ("diverged at sample k",
  e.g. ISS without its observer) instead of the few ns a stopped loop reads, and times thread CPU.
- **Imports of `run`**: scipy.signal is no longer imported (the Butterworth design and tf2ss's
  controller form in numpy, `lti.butterworth`/`lti.controllable_form`, bit-identical to scipy's on
  orders 1-8 x 7 cutoffs, tested to 1e-12): ~1.15 s of a quiet start (issue 24). pandas is still
  imported at the top of `experiments/table4.py` (another brief's file); `--help` and `check` import
  numba through `config -> plant.hysteresis` (0.8 s here under load), also another brief's file.
- **Figures**: each time-series line is drawn from its min/max per pixel column of the 200 dpi PNG
  (`io/figures.envelope`): 10 000 -> ~1 900 points per line at the default config; a line drawn
  from the envelope differs from the full one in 0.13 % (solid) / 0.34 % (dashed) of the PNG's
  pixels (anti-aliased edges; tests/test_figures.py).
- **Recordings** (item 4): every varying signal is one series of `/signals` (one row-id and one time
  column per row for all of them, instead of ~40 entities each with its own), the convergence on
  `/convergence` every 10th row. `bench_recordings.py --duration 0.4` before (main's writer, iss_hc,
  20 000 samples x 60 signals): .mcap 6.96, .rrd 13.77, one entity 6.76 bytes per value. After, the
  same writer code on a `configs/ci_short.toml` run (80 000 samples x 60 signals, the .mcap's data
  rewritten with the new RerunWriter): ff .mcap 6.35, .rrd 5.89 B/value (0.93x); iss_hc .mcap 6.90,
  .rrd 6.59 (0.96x). With the convergence at every row the .rrd was 1.03-1.05x the .mcap.
- **Viewer** (issue 25 item 5): checked by screenshot (the real viewer under xvfb, 1400x900) of ff and
  iss_hc: each panel shows only its series (`SeriesLines.visible_series` per view); the legend of the
  one entity would list all its ~50 series over the data, so those panels name their series and
  colours in the title and hide the legend; the convergence legend sits top right above the curves
  (45 % headroom); y ranges come from the data after the warm-up (sent with the blueprint at close):
  the ISS + HC error panel spans -6.5..5.4 nm, its 15 nm start transient off the scale. The viewer
  labels y ticks only at decade steps some 25 px apart (a test grid of six ranges showed it): at equal
  heights the +-6 nm error and the 1300 nm scan each showed one label, so the left column's heights
  are 1.3 : 1.4 : 0.8; then every panel's scale is labelled (screenshot of iss_hc at 1400x900). A
  smaller window can again hide labels.
- **Tests** (item 6): no second compile of a loop kernel: the loop's bias arrays are contiguous (a
  strided view, its one-sample slice and stability.py's `zeros_like` copies were three layouts of
  `closed_loop`, 85 s each on a fresh cache), `test_board` runs its sample through `closed_loop`
  rather than compiling `board_step` alone (23 s); `tests/conftest.py` fails the run when a loop
  kernel (`jit.LOOP_KERNELS`) has a second signature (it caught the one-sample slice of the strided
  biases). The full `pytest --durations` baseline was started once (fresh numba cache) and stopped
  at 12 % after 31 min at load 26: no full-suite figure from this session. Per file (this session,
  under load): tests/test_board.py + test_signatures.py 11 passed in 606-639 s (fresh cache for the
  edited sources, i.e. compiles included), test_lti.py 34 passed in 18-24 s, test_figures.py 2 passed
  in 27-35 s.

`python -m pytest -q --durations=15 tests/test_recordings.py tests/test_io_load.py tests/test_figures.py
tests/test_signatures.py` (15:34-15:44 UTC, load ~20, numba cache for this source state compiled by the
same run: the 115 s setup): 30 passed, 2 failed (the two subprocess runs that wait 180 s for a long
run's MCAP to pass 3 MB: at this load it did not; not told apart from the load here):

```
180.76s call     tests/test_recordings.py::test_killed_run_leaves_recoverable_partial_mcap
180.34s call     tests/test_recordings.py::test_interrupted_run_keeps_readable_recordings_and_no_table
115.50s setup    tests/test_recordings.py::test_rrd_holds_every_signal_and_reads_back_equal
30.12s call     tests/test_io_load.py::test_export_parquet_and_csv_read_back
20.22s call     tests/test_recordings.py::test_mcap_file_holds_what_mcaps_own_writer_holds
4.11s call     tests/test_figures.py::test_a_line_from_the_envelope_looks_like_the_full_line
3.59s call     tests/test_recordings.py::test_mcap_opens_in_rerun
1.97s call     tests/test_recordings.py::test_a_failing_writer_stops_the_run_and_keeps_what_was_written
1.20s call     tests/test_recordings.py::test_same_run_gives_rrd_files_equal_unordered_not_bytes
0.99s call     tests/test_signatures.py::test_noiseless_loop_keeps_the_closed_loop_signature
0.89s call     tests/test_recordings.py::test_same_config_and_seed_give_identical_tables_and_mcap
0.72s call     tests/test_recordings.py::test_config_log_start_sets_the_mcap_log_time
0.68s call     tests/test_recordings.py::test_record_every_decimates_recordings_not_tables
0.68s setup    tests/test_io_load.py::test_load_mcap_and_rrd_give_the_same_frame_in_si
0.62s call     tests/test_io_load.py::test_load_mcap_and_rrd_give_the_same_frame_in_si
```
"""


@contextlib.contextmanager
def plain_python():
    """Every numba kernel of piezorun replaced by its Python function (the same source) for the block."""
    from numba.core.registry import CPUDispatcher

    swapped = []
    for name, mod in list(sys.modules.items()):
        if not name.startswith("piezorun") or mod is None:
            continue
        for attr, val in list(vars(mod).items()):
            if isinstance(val, CPUDispatcher):
                swapped.append((mod, attr, val))
                setattr(mod, attr, val.py_func)
    try:
        yield
    finally:
        for mod, attr, val in swapped:
            setattr(mod, attr, val)


class _OpenChain:
    """The open-loop chain kernel (plant substeps, sensors, filters, converters) on a fixed
    10 000-sample input, timed between the loop's chunks beside the reference kernel."""

    N = 10_000

    def __init__(self, cfg):
        from piezorun.daq.chain import N_SIG, ChainModel, SensorErrors

        self.model = ChainModel.from_config(cfg)
        self.CH = self.model.pack()
        self.err = SensorErrors.generate(cfg, self.N)
        self.v = np.zeros(self.N)
        self.rec = np.empty((self.N, N_SIG))
        self.q = np.empty(self.N)
        self.run()

    def run(self) -> tuple[float, float]:
        """(wall, thread CPU) time of one pass [s]."""
        from piezorun.daq.chain import _open_loop

        w0, c0 = time.perf_counter(), time.thread_time()
        _open_loop(self.v, self.CH, self.err.x, self.err.i, self.err.d, self.rec, self.q, self.model.T)
        return time.perf_counter() - w0, time.thread_time() - c0


@dataclass
class Chunks:
    """Per-sample times of the timed chunks [ns]: wall and this thread's CPU time."""

    wall: list[float] = field(default_factory=list)
    cpu: list[float] = field(default_factory=list)

    def add(self, wall_s: float, cpu_s: float, n: int) -> None:
        self.wall.append(wall_s / n * 1e9)
        self.cpu.append(cpu_s / n * 1e9)

    def stats(self) -> dict[str, float]:
        """Median and best (minimum) of each clock [ns/sample]."""
        return {"cpu_median": float(np.median(self.cpu)), "cpu_best": float(np.min(self.cpu)),
                "wall_median": float(np.median(self.wall)), "wall_best": float(np.min(self.wall))}


def loop_rates(cfg, scenarios, runs: int = 5, log_all: bool = False) -> dict[str, dict[str, float]]:
    """{name: median and best ns/sample, thread CPU and wall} of the closed loop over chunks of
    10 000 samples. Each run prepares every scenario and advances them in turn, chunk by chunk,
    and times the reference kernel (../shared/tools/reference_kernel.py, key "reference") and the
    open-loop chain (key "open chain") between the chunks, so each figure reads as a ratio to the
    reference measured at the same moments. Thread CPU time (``time.thread_time``) leaves out the
    time slices this shared machine gives other jobs; wall time keeps them. log_all False: the loop
    logs only the tracking errors (the issue's "logging excluded"); True: every signal, as `run` does."""
    from reference import ReferenceKernel

    chunks: dict[str, Chunks] = {s.name: Chunks() for s in scenarios}
    chunks["reference"] = Chunks()
    chunks["open chain"] = Chunks()
    ref = ReferenceKernel(chunk=10_000)
    chain = _OpenChain(cfg)
    for _ in range(runs):
        loops = {s.name: prepare(cfg, s, log_all=log_all) for s in scenarios}
        total = min(len(lp.t) for lp in loops.values())
        for lp in loops.values():
            lp.advance(10)
        k = 10
        while k + 10_000 <= total:
            for name, lp in loops.items():
                w0, c0 = time.perf_counter(), time.thread_time()
                kf = lp.advance(10_000)
                chunks[name].add(time.perf_counter() - w0, time.thread_time() - c0, 10_000)
                if kf >= 0:
                    raise SystemExit(f"{name}: the loop diverged at sample {kf}; its time would not be a loop's")
            chunks["reference"].add(*ref.run(), ref.chunk)
            chunks["open chain"].add(*chain.run(), chain.N)
            k += 10_000
        del loops
    return {k: v.stats() for k, v in chunks.items()}


def python_ns(cfg, scenario, n: int = 3000) -> float:
    """Thread CPU time per sample [ns] of the same kernels run as plain Python (one chunk of n)."""
    loop = prepare(cfg, scenario, log_all=False)
    loop.advance(10)
    with plain_python():
        c0 = time.thread_time()
        loop.advance(n - 10)
        return (time.thread_time() - c0) / (n - 10) * 1e9


class TimedSink:
    """Wraps a ScenarioRecorder and times its Rerun and MCAP writers."""

    def __init__(self, rec):
        self.rec = rec
        self.t_rrd = 0.0
        self.t_mcap = 0.0
        self.t_table = 0.0

    def write(self, t, log, truth):
        from piezorun.io import signals as sig

        idx = np.nonzero((np.arange(self.rec.k, self.rec.k + len(t)) % self.rec.every) == 0)[0]
        self.rec.k += len(t)
        t0 = time.perf_counter()
        tab = sig.table(log[idx], truth)
        t1 = time.perf_counter()
        self.rec.rerun.write(t[idx], tab)
        t2 = time.perf_counter()
        self.rec.mcap.write(t[idx], tab)
        t3 = time.perf_counter()
        self.t_table += t1 - t0
        self.t_rrd += t2 - t1
        self.t_mcap += t3 - t2


def full_run_split(cfg) -> dict[str, float]:
    from piezorun.experiments import table4 as t4
    from piezorun.experiments.runner import run_scenario

    out = Path(tempfile.mkdtemp())
    sinks = []
    t_sim = 0.0
    orig = t4.run_scenario

    def timed_run(cfg_, s, sink=None, **kw):
        nonlocal t_sim
        if sink is None:
            t0 = time.perf_counter()
            r = orig(cfg_, s, **kw)
            t_sim += time.perf_counter() - t0
            return r
        ts = TimedSink(sink)
        sinks.append(ts)
        t0 = time.perf_counter()
        r = run_scenario(cfg_, s, sink=ts, **kw)
        t_sim += time.perf_counter() - t0 - ts.t_rrd - ts.t_mcap - ts.t_table
        return r

    t4.run_scenario = timed_run
    try:
        t0 = time.perf_counter()
        t4.run_table4(cfg, out)
        wall = time.perf_counter() - t0
    finally:
        t4.run_scenario = orig
    rrd = sum(s.t_rrd for s in sinks)
    mcap = sum(s.t_mcap for s in sinks)
    tab = sum(s.t_table for s in sinks)
    wall_cmd, cpu_cmd = command_wall()
    return {"command wall (median of 3)": wall_cmd, "command CPU, all threads (median of 3)": cpu_cmd, "in-process, parts one after another": wall,
            "simulation": t_sim, "rerun": rrd, "mcap": mcap, "signal table": tab,
            "tables, figures, closing files": wall - t_sim - rrd - mcap - tab}


def command_wall(repeats: int = 3) -> tuple[float, float]:
    """Median (wall, CPU of all its threads) time of `piezorun run configs/table4.toml` as a user runs
    it (start-up, imports and kernels from the on-disk cache included) [s]."""
    import resource

    walls, cpus = [], []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as out:
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "piezorun.cli", "run", str(DEFAULT), "--out", out],
                           cwd=ROOT, capture_output=True, check=True)
            walls.append(time.perf_counter() - t0)
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpus.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
    return float(np.median(walls)), float(np.median(cpus))


def diagnose_split() -> dict[str, float]:
    import piezorun.analysis.diagnose as D
    from piezorun.analysis.measured import read_run, write_csv
    from piezorun.analysis.report import write_outputs
    from piezorun.experiments.simulate import random_effect, simulate_run, with_effect

    base = config.load(ROOT / "configs" / "measured_run.toml")
    d = base.model_dump()
    seg = d["measurement"]["excitation"]
    scale = 30.0 / sum(s["duration"] * (len(s["levels_v"]) if s["kind"] == "steps" else 1) for s in seg)
    for s in seg:
        s["duration"] *= scale
    cfg = with_effect(config.from_dict(d), random_effect("creep", np.random.default_rng(1)), 1)
    cols, _ = simulate_run(cfg)
    tmp = Path(tempfile.mkdtemp())
    write_csv(tmp / "run.csv", cols)
    t0 = time.perf_counter()
    run = read_run(tmp / "run.csv")
    t_read = time.perf_counter() - t0
    timings = {"nominal": 0.0, "effects": 0.0}
    orig_fit = D.Problem.fit

    def fit(self, effect, *a, **k):
        t = time.perf_counter()
        r = orig_fit(self, effect, *a, **k)
        timings["nominal" if effect == D.NOMINAL else "effects"] += time.perf_counter() - t
        return r

    D.Problem.fit = fit
    try:
        t0 = time.perf_counter()
        res = D.diagnose(run)
        t_diag = time.perf_counter() - t0
    finally:
        D.Problem.fit = orig_fit
    t0 = time.perf_counter()
    write_outputs(res, tmp / "out")
    t_rep = time.perf_counter() - t0
    return {"samples": len(run.t), "read file": t_read, "nominal fit": timings["nominal"],
            "effect fits (incl. screening)": t_diag - timings["nominal"], "report": t_rep,
            "total": t_read + t_diag + t_rep, "effect": res["effect"]}


_CHILD_RUN = """
import sys, time
sys.path.insert(0, {root!r})
from piezorun import config
from piezorun.experiments.runner import run_scenario
from piezorun.experiments.scenarios import TABLE4
d = config.load({cfg!r}).model_dump()
d["reference"]["duration"] = {dur}
d["experiment"]["warmup"] = {dur} / 2
c = config.from_dict(d)
t0 = time.perf_counter()
run_scenario(c, TABLE4[3])
# VmHWM: the high-water mark of this process image (ru_maxrss would include the forked parent)
hwm = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM"))
print(time.perf_counter() - t0, hwm)
"""


def child(dur: float, cache_dir: str | None) -> tuple[float, float]:
    env = dict(os.environ)
    if cache_dir:
        env["NUMBA_CACHE_DIR"] = cache_dir
    code = _CHILD_RUN.format(root=str(ROOT), cfg=str(DEFAULT), dur=dur)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    wall = time.perf_counter() - t0
    _, rss_kb = out.stdout.split()
    return wall, float(rss_kb) / 1024.0


_CHILD_COMMAND = """
import sys
sys.path.insert(0, {root!r})
sys.argv = ["piezorun", "run", {cfg!r}, "--out", {out!r}]
from piezorun.cli.main import main
try:
    main()
except SystemExit:
    pass
print(next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM")))
"""


def command_memory(duration: float) -> tuple[float, float]:
    """(wall [s], peak resident memory [MB]) of `piezorun run` on the default config with a
    ``duration`` s scan: four recorded scenarios, the section 9 study, tables and figures."""
    import re

    text = DEFAULT.read_text()
    text, k = re.subn(r"^duration = [0-9.]+", f"duration = {duration}", text, count=1, flags=re.M)
    assert k == 1, "configs/table4.toml has no reference duration line"
    with tempfile.TemporaryDirectory() as tmp:
        cfg_path = Path(tmp) / "long.toml"
        cfg_path.write_text(text)
        code = _CHILD_COMMAND.format(root=str(ROOT), cfg=str(cfg_path), out=str(Path(tmp) / "out"))
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
        wall = time.perf_counter() - t0
    return wall, float(out.stdout.split()[-1]) / 1024.0


def _split_table(title: str, parts: dict[str, float], key: str, target: float, label: str = "") -> list[str]:
    """Markdown section of a time split [s], with the target on parts[key]; printed as it is made."""
    out = [f"\n## {title}\n", "| part | seconds |", "|---|---|"]
    out += [f"| {k} | {v:.2f} |" for k, v in parts.items()]
    v = parts[key]
    out.append(f"\nTarget <= {target:g} s{label}: {'met' if v <= target else 'missed by %.1f s' % (v - target)}.")
    print("\n".join(out), flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args()
    cfg = config.load(DEFAULT)
    lines = ["# Benchmarks\n", f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}. "
             "Command: `python benchmarks/bench_chain.py --write`.\n"]
    lines.append("## Closed loop (ns per controller sample, one core, beside the reference kernel)\n")
    lines.append(f"Default config: {cfg.daq.sample_rate_hz:g} Hz, {cfg.daq.substeps} plant substeps per sample.\n")
    lines.append("Logging excluded (the loop writes only the tracking errors); 10 000-sample chunks over 5 runs, the "
                 "four scenarios advanced in turn chunk by chunk, the reference kernel "
                 "(`../shared/tools/reference_kernel.py`, loaded into this process) and the open-loop chain timed "
                 "between them. Thread CPU time (`time.thread_time`) leaves out the time slices this shared machine "
                 "gives other jobs; wall time keeps them. 'x ref' is the thread-CPU median over the reference's. "
                 "'full log' is the thread-CPU median (3 runs) with every signal logged, as `piezorun run` does.\n")
    lines.append("| loop | CPU median [ns] | CPU best [ns] | wall median [ns] | wall best [ns] | x ref (CPU median) "
                 "| full log, CPU median [ns] | plain Python [us] | compiled / Python | target <= 150 ns (issue 24 item 2) |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|")
    rates = loop_rates(cfg, TABLE4)
    rates_full = loop_rates(cfg, TABLE4, runs=3, log_all=True)
    ref = rates["reference"]["cpu_median"]
    for name in [s.name for s in TABLE4] + ["open chain", "reference"]:
        r = rates[name]
        row = (f"| {name} | {r['cpu_median']:.0f} | {r['cpu_best']:.0f} | {r['wall_median']:.0f} | {r['wall_best']:.0f} "
               f"| {r['cpu_median'] / ref:.2f} |")
        s = next((s for s in TABLE4 if s.name == name), None)
        if s is not None:
            py = python_ns(cfg, s)
            row += (f" {rates_full[name]['cpu_median']:.0f} | {py / 1e3:.1f} | {py / r['cpu_median']:.0f}x | "
                    f"{'met' if r['cpu_median'] <= 150 else 'missed (%.2fx)' % (r['cpu_median'] / 150)} |")
        else:
            row += " - | - | - | - |"
        lines.append(row)
        print(row, flush=True)
    lines.append(f"\nWall median over thread-CPU median: reference {rates['reference']['wall_median'] / ref:.2f}, "
                 + ", ".join(f"{s.name} {rates[s.name]['wall_median'] / rates[s.name]['cpu_median']:.2f}" for s in TABLE4)
                 + " (above 1: the time slices the machine gave other jobs while the chunk ran).")
    print(lines[-1], flush=True)
    ref_ns = ref
    sp = full_run_split(cfg)
    target = 25 * ref_ns * 1e-9 * 1e6   # issue 24 item 3: 25x the reference kernel's time for 1 M samples
    lines += _split_table("Full `piezorun run configs/table4.toml` (4 scenarios with recordings, section 9 study, "
                          "tables, figures)", sp, "command wall (median of 3)", round(target, 2),
                          f" wall (25x the reference kernel's {ref_ns:.0f} ns x 1 M samples)")
    lines.append("The command writes each recording in its own thread while the loop (compiled nogil) "
                 "simulates; the in-process split times the same parts one after another in one thread "
                 "(after the imports and kernel loading that the command's wall includes).")
    dg = diagnose_split()
    title = f"`piezorun diagnose` of a 30 s, 10 kHz measured run ({dg.pop('samples')} samples, found `{dg.pop('effect')}`)"
    lines += _split_table(title, dg, "total", 30)
    with tempfile.TemporaryDirectory() as cold:
        t_cold, _ = child(0.2, cold)
        t_warm, _ = child(0.2, cold)
    child(0.2, None)  # make sure the default cache holds the compiled kernels (no LLVM memory in the figure)
    t10, rss = child(10.0, None)
    lines.append("\n## Memory and compilation\n")
    lines.append(f"- peak resident memory of a 10 s run (ISS + HC, {int(10 * cfg.daq.sample_rate_hz)} samples, signal log "
                 f"in memory): {rss:.0f} MB (target <= 1024 MB: {'met' if rss <= 1024 else 'missed'}); wall {t10:.1f} s")
    t_cmd, rss_cmd = command_memory(10.0)
    lines.append(f"- peak resident memory of `piezorun run` with a 10 s scan (the default config otherwise: four "
                 f"recorded scenarios, the section 9 study, tables, figures): {rss_cmd:.0f} MB (target <= 1024 MB: "
                 f"{'met' if rss_cmd <= 1024 else 'missed'}); wall {t_cmd:.1f} s")
    lines.append(f"- start-up and a 0.2 s run with an empty numba cache (JIT compilation): {t_cold:.1f} s; "
                 f"with the cache on disk: {t_warm:.1f} s")
    print("\n".join(lines[-4:]))
    if args.write:
        (ROOT / "benchmarks" / "README.md").write_text("\n".join(lines) + "\n" + NOTES)


if __name__ == "__main__":
    main()
