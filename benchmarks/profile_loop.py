"""Where a closed-loop sample's time goes, by compiled function and by instruction (Linux perf).

    python benchmarks/profile_loop.py [--scenario ff] [--samples 1000000] [--annotate 25] [--out DIR]

Runs one Table 4 scenario's loop (logging excluded, as bench_chain's loop_rates) under
``perf record -p`` attached to this process for the loop only (not the preparation or the imports),
with a perf map (``/tmp/perf-PID.map``) of every function of the loop kernels' compiled objects:
the loop itself, the board (``board_call``), the chain (``chain_call``), and libm. Prints each
function's share of the samples and, with ``--annotate N``, the N hottest instructions of each of the
three kernels (offsets into their object code, which ``objdump -d`` of DIR/<kernel>.o shows in full).

The object code is numba's own, taken from the kernels it compiles in this process: the script uses
a numba cache folder of its own under DIR (a kernel loaded from a cache keeps only what it was
loaded from), so the first run compiles (minutes) and later runs of the same sources load it.
"""

from __future__ import annotations

import sys as _sys
from pathlib import Path as _Path

# this checkout's piezorun, not the installed one (from a worktree the editable install is another tree's)
_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))

import argparse
import bisect
import collections
import json
import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _symbols(obj: Path) -> dict[str, tuple[int, int]]:
    """{name: (offset, size)} of the functions defined in an object file (nm)."""
    out = subprocess.run(["nm", "-S", "--defined-only", str(obj)], capture_output=True, text=True,
                         check=True).stdout
    syms = {}
    for line in out.splitlines():
        p = line.split()
        if len(p) == 4 and p[2] in "tT":
            syms[p[3]] = (int(p[0], 16), int(p[1], 16))
    return syms


def kernel_map(out: Path) -> list[tuple[int, int, str, str]]:
    """(address, size, symbol, kernel) of every function in the loop kernels' compiled objects; writes
    each object to out/<kernel>.o and its symbols to out/<kernel>.json (a kernel loaded from the cache
    reads the symbols written when it was compiled)."""
    from piezorun import jit

    rows = []
    for k in jit.LOOP_KERNELS:
        for cres in k.overloads.values():
            name = k.py_func.__name__
            lib = cres.library
            entry = cres.fndesc.llvm_func_name
            js = out / f"{name}.json"
            try:
                obj = lib.serialize_using_object_code()[2][0]
            except RuntimeError:   # not compiled in this process (nor loaded): not run
                continue
            (out / f"{name}.o").write_bytes(obj)
            syms = _symbols(out / f"{name}.o")
            js.write_text(json.dumps(syms))
            base = lib.get_pointer_to_function(entry) - syms[entry][0]
            rows += [(base + off, size, sym, name) for sym, (off, size) in syms.items()]
    return sorted(rows)


def short(sym: str) -> str:
    """The Python path in a numba symbol (``_ZN8piezorun3daq5chain12chain_sample...`` ->
    piezorun.daq.chain.chain_sample), else the symbol."""
    s = sym[3:] if sym.startswith("_ZN") else ""
    names = []
    while s[:1].isdigit():
        n = re.match(r"\d+", s).group(0)
        names.append(s[len(n):len(n) + int(n)])
        s = s[len(n) + int(n):]
    return ".".join(names) if names else sym


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="ff")
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--annotate", type=int, default=0, help="hottest instructions shown per kernel")
    ap.add_argument("--out", default="/tmp/profile_loop")
    args = ap.parse_args()
    if shutil.which("perf") is None:
        raise SystemExit("profile_loop: needs Linux perf (apt-get install linux-perf)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    os.environ["NUMBA_CACHE_DIR"] = str(out / "numba")
    import piezorun

    piezorun.configure_process()
    from piezorun import config
    from piezorun.experiments.runner import prepare
    from piezorun.experiments.scenarios import TABLE4

    cfg = config.load(ROOT / "configs" / "table4.toml")
    fs = cfg.daq.sample_rate_hz
    dur = max(cfg.reference.duration, (args.samples + 100) / fs)
    cfg = cfg.model_copy(update={"reference": cfg.reference.model_copy(update={"duration": dur})})
    scenario = next(s for s in TABLE4 if s.name == args.scenario)
    loop = prepare(cfg, scenario, log_all=False)
    loop.advance(10)
    rows = kernel_map(out)
    pid = os.getpid()
    with open(f"/tmp/perf-{pid}.map", "w") as f:
        for addr, size, sym, _ in rows:
            f.write(f"{addr:x} {size:x} {sym}\n")
    data = out / f"perf_{args.scenario}.data"
    rec = subprocess.Popen(["perf", "record", "-F", "10000", "-o", str(data), "-p", str(pid)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(1.0)   # perf attached
    c0 = time.thread_time()
    kf = loop.advance(args.samples)
    cpu = time.thread_time() - c0
    rec.send_signal(signal.SIGINT)
    rec.wait()
    if kf >= 0:
        raise SystemExit(f"{args.scenario}: the loop diverged at sample {kf}")
    ips = subprocess.run(["perf", "script", "-i", str(data), "-F", "ip,sym"], capture_output=True,
                         text=True).stdout.splitlines()
    starts = [r[0] for r in rows]
    by_fn: collections.Counter = collections.Counter()
    by_ins: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for line in ips:
        p = line.split(None, 1)
        if not p:
            continue
        a = int(p[0], 16)
        i = bisect.bisect_right(starts, a) - 1
        if i >= 0 and a < rows[i][0] + rows[i][1]:
            addr, _, sym, kernel = rows[i]
            by_fn[short(sym)] += 1
            by_ins[sym][a - addr] += 1
        else:
            by_fn[p[1].strip() if len(p) > 1 else "?"] += 1
    total = sum(by_fn.values())
    print(f"{args.scenario}: {args.samples} samples, {cpu / args.samples * 1e9:.0f} ns/sample thread CPU "
          f"(under perf), {total} perf samples")
    for fn, n in by_fn.most_common(12):
        print(f"  {100 * n / total:5.1f} %  {fn}")
    if args.annotate:
        for sym, cnt in by_ins.items():
            n = sum(cnt.values())
            if n < 0.05 * total:
                continue
            kernel = next(r[3] for r in rows if r[2] == sym)
            off0 = json.loads((out / f"{kernel}.json").read_text())[sym][0]
            print(f"\n{short(sym)} ({100 * n / total:.1f} %): hottest instructions, offset in {kernel}.o")
            dis = subprocess.run(["objdump", "-d", "--no-show-raw-insn", str(out / f"{kernel}.o")],
                                 capture_output=True, text=True).stdout
            text = {int(m.group(1), 16): m.group(2) for m in re.finditer(r"^\s*([0-9a-f]+):\s+(.*)$", dis, re.M)}
            for off, c in cnt.most_common(args.annotate):
                print(f"  {100 * c / n:5.1f} %  {off0 + off:6x}  {text.get(off0 + off, '?')[:70]}")


if __name__ == "__main__":
    main()
