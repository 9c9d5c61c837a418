"""Where `piezorun run` spends its time and memory: thread CPU, wall and peak RSS per phase.

    python benchmarks/run_phases.py CONFIG [run options...]     e.g. configs/table4.toml --out /tmp/x

Runs the CLI in this process with the phases below wrapped: thread CPU (`time.thread_time`: the
main thread's, or the writer thread's for the `[thread]` rows) and wall per phase, summed over
calls; the process's user+sys CPU and peak RSS; the peak RSS sampled every 10 ms and charged to the
main thread's phase at that moment. On a shared machine read the CPU columns: wall is mostly
waiting (the load average is printed). The numbers of benchmarks/README.md ("Issue 24 items 3
and 6") come from this script.
"""

from __future__ import annotations

import collections
import os
import re
import resource
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))   # this checkout's piezorun

T0_WALL, T0_CPU = time.perf_counter(), time.thread_time()
ACC: dict[str, list] = collections.defaultdict(lambda: [0.0, 0.0, 0])
LOCK = threading.Lock()
CURRENT = ["outside the phases below"]
PEAKS: dict[str, float] = collections.defaultdict(float)
TASKS: dict[int, tuple[str, float]] = {}   # thread id -> (name, CPU [s] last seen)


def _tasks() -> None:
    """Every thread's user+sys CPU from /proc (Python's and the libraries' own, e.g. Rerun's encoder)."""
    tick = os.sysconf("SC_CLK_TCK")
    named = {t.native_id: t.name for t in threading.enumerate()}   # Python 3.11 leaves the OS name "python"
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                st = f.read()
        except OSError:
            continue
        name = named.get(int(tid)) or TASKS.get(int(tid), (st[st.index("(") + 1:st.rindex(")")],))[0]
        fields = st[st.rindex(")") + 2:].split()
        TASKS[int(tid)] = (name, (int(fields[11]) + int(fields[12])) / tick)


def _sampler() -> None:
    page = os.sysconf("SC_PAGE_SIZE") / 2**20
    k = 0
    while True:
        with open("/proc/self/statm") as f:
            rss = int(f.read().split()[1]) * page
        PEAKS[CURRENT[0]] = max(PEAKS[CURRENT[0]], rss)
        if k % 10 == 0:
            _tasks()
        k += 1
        time.sleep(0.01)


def wrap(owner, name: str, label: str) -> None:
    """Time ``owner.name`` under ``label`` (thread CPU of the calling thread, and wall)."""
    f = getattr(owner, name)

    def timed(*a, **k):
        main = threading.current_thread() is threading.main_thread()
        if main:
            before, CURRENT[0] = CURRENT[0], label
        w, c = time.perf_counter(), time.thread_time()
        try:
            return f(*a, **k)
        finally:
            if main:
                CURRENT[0] = before
            with LOCK:
                e = ACC[label]
                e[0] += time.thread_time() - c
                e[1] += time.perf_counter() - w
                e[2] += 1

    setattr(owner, name, timed)


def main() -> int:
    threading.Thread(target=_sampler, daemon=True).start()
    w, c = time.perf_counter(), time.thread_time()
    import piezorun.cli.main as cli  # noqa: PLC0415 - timed
    import piezorun.cli.run  # noqa: F401, PLC0415
    ACC["import the CLI"] = [time.thread_time() - c, time.perf_counter() - w, 1]
    w, c = time.perf_counter(), time.thread_time()
    import piezorun.experiments.runner as runner  # noqa: PLC0415
    import piezorun.experiments.table4 as t4  # noqa: PLC0415
    import piezorun.io.figures as fig  # noqa: PLC0415
    import piezorun.io.mcap_writer as mw  # noqa: PLC0415
    import piezorun.io.recorder as rec  # noqa: PLC0415
    import piezorun.io.rerun_writer as rw  # noqa: PLC0415
    ACC["import run's modules (rerun; matplotlib and pandas only if imported at the top)"] = [time.thread_time() - c, time.perf_counter() - w, 1]
    for owner, name, label in [
        (runner, "prepare", "prepare (quiet segment, designs)"),
        (runner.Loop, "advance", "loop kernel"),
        (t4, "run_scenario", "run_scenario (prepare + loop + chunks)"),
        (t4, "digest", "digest (tables' numbers, drop the log)"),
        (rw, "arrow_without_pandas", "pyarrow's pandas check, pandas hidden"),
        (rec.ScenarioRecorder, "__init__", "recorder: open both files (the first: pyarrow imports pandas, unless hidden)"),
        (rec.ScenarioRecorder, "write", "recorder.write (signal table)"),
        (rec.ScenarioRecorder, "finish", "recorder.finish (wait for writers, close)"),
        (rw.RerunWriter, "write", "[thread] .rrd writer"),
        (mw.McapWriter, "write", "[thread] .mcap writer"),
        (mw.McapWriter, "write_rows", "[thread] .mcap writer"),
        (fig, "time_series", "figure: time series (PNG + SVG)"),
        (fig, "hysteresis_loop", "figure: Fig. 3 loop (PNG + SVG)"),
        (t4, "render_loop_figure", "[thread] figures: Fig. 3 (import matplotlib, PNG + SVG)"),
        (t4, "render_time_series", "[thread] figures: time series (PNG + SVG)"),
        (fig, "png_bytes", "[thread] figures: PNG (draw and encode)"),
        (t4.InBackground, "result", "wait for the figures' threads"),
        (fig, "write", "figures: write the files"),
        (t4, "write_table", "tables"),
    ]:
        if hasattr(owner, name):
            wrap(owner, name, label)
    sys.argv = ["piezorun", "run", *sys.argv[1:]]
    code = 0
    try:
        cli.main()
    except SystemExit as exc:
        code = exc.code or 0
    wall, cpu = time.perf_counter() - T0_WALL, time.thread_time() - T0_CPU
    ru = resource.getrusage(resource.RUSAGE_SELF)
    err = sys.stderr
    print(f"{'phase':50s} {'CPU [s]':>8s} {'wall [s]':>8s} calls", file=err)
    for k, (c, w, n) in ACC.items():
        print(f"{k:50s} {c:8.2f} {w:8.2f} {n}", file=err)
    print(f"main thread CPU {cpu:.2f} s, wall {wall:.2f} s, process user+sys {ru.ru_utime + ru.ru_stime:.2f} s, "
          f"peak RSS {ru.ru_maxrss / 1024:.0f} MB, exit {code}", file=err)
    _tasks()
    by_name: dict[str, list] = collections.defaultdict(lambda: [0.0, 0])
    for name, c in TASKS.values():
        key = re.sub(r"-(ff|iss)\w*$", "-*", name)   # the writer threads of every scenario together
        by_name[key][0] += c
        by_name[key][1] += 1
    print("threads' CPU [s] (from /proc, sampled every 0.1 s: a thread's last 0.1 s can be missed): " + ", ".join(
        f"{k} {c:.2f} ({n})" for k, (c, n) in sorted(by_name.items(), key=lambda kv: -kv[1][0])), file=err)
    print("peak RSS [MB] by main-thread phase: " + ", ".join(f"{k} {v:.0f}" for k, v in PEAKS.items()), file=err)
    print(f"pandas imported: {'pandas' in sys.modules}; matplotlib imported: {'matplotlib' in sys.modules}", file=err)
    print("load average " + " ".join(f"{v:.1f}" for v in os.getloadavg()), file=err)
    return int(code)


if __name__ == "__main__":
    sys.exit(main())
