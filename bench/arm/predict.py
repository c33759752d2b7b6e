#!/usr/bin/env -S /usr/bin/python3
"""Predicted per-stage cost of a frame on named cores: instructions counted under QEMU, cycles from
llvm-mca's scheduling models.

    bench/arm/predict.py MODEL.dvo [--arch aarch64|x86_64] [--family NAME] [--threads 2]
                         [--mcpu cortex-a76,...] [--clock cortex-a76=2.4,...] [--measure] [--json F]
    bench/arm/predict.py --command "PROGRAM ARGS" --frames-between 1,3 ...   (any program: ONNX Runtime)

The method, in four steps:
1. Count. dvo_bench runs the model under qemu-user (aarch64: -cpu neoverse-n1 unless --qemu-cpu)
   with the tb_profile plugin (bench/arm/tb_profile.c): every translated block's bytes and how
   often each thread ran it in each stage (the runtime marks its stages, runtime/src/trace_markers.h).
2. Price. The blocks that make up 99.5 % of each stage's instructions (at most 5000 blocks) go
   through llvm-mca, one region each, per -mcpu: a block's cost is its cycles per run with the
   block repeated (for a loop body, its steady-state throughput). The remaining blocks cost their
   stage's mean cycles per instruction.
3. Sum. Cycles per stage and thread = sum over blocks of runs per frame x cost. A stage's time on
   N cores is its busiest thread's cycles / the clock. Waiting is not counted: the runtime pool's
   polling (POOL_POLLING) and any block with a spin-wait hint (SPIN_HINTS: how ONNX Runtime's
   caller waits for its workers); how long a thread waits under qemu depends on the host's
   scheduling of qemu's threads, not on the program.
4. Report. Stage, instructions per frame (all threads), predicted cycles (busiest thread), and ms
   at the stated clock.

What the model leaves out: cache and memory stalls, branch mispredictions, the latency chains
between blocks, the threads' wake-up. --measure (x86_64 only, on this machine) runs dvo_bench
natively too and prints predicted against measured per stage: that error is the error bar of
the Arm figures. --command profiles any other program (the peer's ONNX Runtime driver) the same
way: its per-frame counts are the difference of two runs with different frame counts.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
STAGES = ["preprocess", "encoder", "decoder", "depth_head", "pose_head", "pose_refine", "other"]
DEFAULT_MCPU = {"aarch64": "cortex-a76,cortex-a55,neoverse-n1,neoverse-v1", "x86_64": "znver4,znver3"}
DEFAULT_CLOCK_GHZ = {"cortex-a76": 2.4, "cortex-a55": 1.8, "neoverse-n1": 2.5, "neoverse-v1": 2.6,
                     "cortex-a78": 2.2}
MATTR = {"aarch64": "+v8.6a,+dotprod,+i8mm,+bf16,+fullfp16,+fp16fml,+rcpc",
         "x86_64": "+avx2,+fma,+f16c,+avx512f,+avx512bw,+avx512vl,+avx512vnni,+avxvnni,+avx512bf16"}
COVERAGE = 0.995
MAX_PRICED_BLOCKS = 5000


@dataclass
class Block:
    code: str                      # hex bytes ("-" when too long to keep)
    n_insns: int
    symbol: str
    runs: dict = field(default_factory=dict)   # (thread, stage) -> runs


@dataclass
class Profile:
    entries: dict                  # stage -> times entered
    blocks: list


def tool(*names: str) -> str:
    for n in names:
        if shutil.which(n):
            return n
    raise SystemExit(f"predict: none of {', '.join(names)} is installed (bench/arm/predict.sh installs them)")


def build_plugin(out_dir: str) -> str:
    so = os.path.join(out_dir, "tb_profile.so")
    src = os.path.join(ROOT, "bench", "arm", "tb_profile.c")
    if not os.path.exists(so) or os.path.getmtime(so) < os.path.getmtime(src):
        subprocess.run(["cc", "-O2", "-shared", "-fPIC", "-Wall", "-Wextra", "-o", so, src], check=True)
    return so


def run_profiled(cmd: list, arch: str, qemu_cpu: str, plugin: str, out: str, sysroot: str = "/") -> None:
    qemu = "qemu-aarch64" if arch == "aarch64" else "qemu-x86_64"
    root = ["-L", sysroot] if arch == "aarch64" else []
    if arch == "aarch64" and sysroot != "/":  # a tree of extracted :arm64 packages (node_arm64.sh)
        root += ["-E", f"LD_LIBRARY_PATH={sysroot}/usr/lib/aarch64-linux-gnu"]
    full = [qemu, "-cpu", qemu_cpu, *root, "-plugin", f"{plugin},out={out}", *cmd]
    r = subprocess.run(full, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"predict: {' '.join(full)} failed ({r.returncode}):\n{r.stdout[-2000:]}{r.stderr[-2000:]}")


def read_profile(path: str) -> Profile:
    with open(path) as f:
        head = f.readline().split()
        assert head[0] == "stages", path
        names = [h.rsplit(":", 1)[0] for h in head[1:]]
        entries = {h.rsplit(":", 1)[0]: int(h.rsplit(":", 1)[1]) for h in head[1:]}
        blocks: dict = {}
        for line in f:
            p = line.split()
            vaddr, n, code, sym, thread = p[0], int(p[1]), p[2], p[3], int(p[4])
            b = blocks.setdefault((vaddr, code), Block(code, n, sym))
            for name, r in zip(names, p[5:]):
                if int(r):
                    key = (thread, name)
                    b.runs[key] = b.runs.get(key, 0) + int(r)
    return Profile(entries, list(blocks.values()))


# The runtime's pool (runtime/src/thread_pool.cc) polls up to 20,000 times before it sleeps, in
# these two functions. How many polls run depends on how the host schedules qemu's threads, not on
# the program, so their blocks are not counted: a waiting thread does no work.
POOL_POLLING = ("_ZN3dvo10ThreadPool11worker_main", "_ZN3dvo10ThreadPool12parallel_for")
SPIN_HINTS = {"yield", "isb", "wfe", "pause"}


def per_frame_runs(prof: Profile, frames_by_stage: dict) -> list:
    """(block, {(thread, stage): runs per frame}) for the stages in frames_by_stage, the pool's
    polling left out."""
    out = []
    for b in prof.blocks:
        if b.symbol.startswith(POOL_POLLING):
            continue
        rf = {k: v / frames_by_stage[k[1]] for k, v in b.runs.items() if k[1] in frames_by_stage}
        if rf:
            out.append((b, rf))
    return out


def difference(p_long: Profile, p_short: Profile, frames: int) -> list:
    """Per-frame runs of a program profiled twice, `frames` frames apart: the difference per block,
    all in one stage "frame" on the threads that ran it. A block that ran more in the shorter run
    (code a JIT placed differently) keeps its negative difference, so that noise cancels in the
    sums instead of adding up."""
    diff: dict = {}
    for sign, prof in ((1, p_long), (-1, p_short)):
        for b in prof.blocks:
            key = (b.code, b.symbol)
            blk, rf = diff.setdefault(key, (b, {}))
            for (t, _), v in b.runs.items():
                rf[(t, "frame")] = rf.get((t, "frame"), 0) + sign * v
    out = []
    for blk, rf in diff.values():
        rf = {k: v / frames for k, v in rf.items() if v}
        if rf:
            out.append((blk, rf))
    return out


def disassemble(code: str, arch: str, mc: str) -> list:
    data = " ".join("0x" + code[i:i + 2] for i in range(0, len(code), 2))
    triple = "aarch64" if arch == "aarch64" else "x86_64"
    r = subprocess.run([mc, "--disassemble", f"-triple={triple}", f"-mattr={MATTR[arch]}"], input=data,
                       capture_output=True, text=True)
    lines = []
    for line in r.stdout.splitlines():
        t = line.split("//")[0].split("#", 1)[0] if arch == "x86_64" else line.split("//")[0]
        t = t.strip()
        if not t or t.startswith("."):
            continue
        lines.append(t)
    return lines


def mca_costs(asm_by_block: dict, arch: str, mcpu: str, mca: str) -> dict:
    """Cycles per run of each block (llvm-mca, 100 iterations of the block), in one call with a
    region per block; a block llvm-mca cannot take is left out (priced at its stage's mean)."""
    triple = "aarch64" if arch == "aarch64" else "x86_64"

    def run(keys):
        text = "".join(f"# LLVM-MCA-BEGIN b{k}\n" + "\n".join(asm_by_block[k]) + f"\n# LLVM-MCA-END b{k}\n"
                       for k in keys)
        r = subprocess.run([mca, f"-mtriple={triple}", f"-mcpu={mcpu}", "-iterations=100",
                            "-summary-view", "-instruction-info=false", "-resource-pressure=false"],
                           input=text, capture_output=True, text=True)
        if r.returncode != 0:
            return None
        got = {}
        for name, cycles in re.findall(r"\[\d+\] Code Region - b(\d+)\s+Iterations:\s+\d+\s+"
                                       r"Instructions:\s+\d+\s+Total Cycles:\s+(\d+)", r.stdout):
            got[int(name)] = int(cycles) / 100.0
        return got

    def split(keys):
        if not keys:
            return {}
        got = run(keys)
        if got is not None:
            return got
        if len(keys) == 1:
            return {}
        return {**split(keys[:len(keys) // 2]), **split(keys[len(keys) // 2:])}

    keys = sorted(asm_by_block)
    chunks = [keys[i:i + 200] for i in range(0, len(keys), 200)]
    costs = {}
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        for got in pool.map(split, chunks):
            costs.update(got)
    return costs


def predict(frame_runs: list, arch: str, mcpus: list, stages: list) -> dict:
    """{mcpu: {stage: {thread: cycles}}} and the instruction counts, from per-frame block runs."""
    mc, mca = tool("llvm-mc-16", "llvm-mc"), tool("llvm-mca-16", "llvm-mca")
    # Per stage, the blocks that make up COVERAGE of its instructions (a short stage is priced as
    # carefully as a long one), MAX_PRICED_BLOCKS in all.
    hot_set: set = set()
    total = acc = 0.0
    for s in stages:
        weight = {i: sum(abs(r) for (t, st), r in rf.items() if st == s) * b.n_insns
                  for i, (b, rf) in enumerate(frame_runs)}
        stage_total = sum(weight.values()) or 1.0
        stage_acc = 0.0
        for i in sorted(weight, key=lambda i: -weight[i]):
            if stage_acc >= COVERAGE * stage_total or len(hot_set) >= MAX_PRICED_BLOCKS:
                break
            if frame_runs[i][0].code != "-":
                hot_set.add(i)
                acc += weight[i]
            stage_acc += weight[i]
        total += stage_total
    hot = sorted(hot_set)
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        asm = dict(zip(hot, pool.map(lambda i: disassemble(frame_runs[i][0].code, arch, mc), hot)))
    asm = {k: v for k, v in asm.items() if v}
    # A block with a spin-wait hint is a thread waiting for another (ONNX Runtime's caller waits
    # for its workers that way): not counted, like the runtime's own polling (POOL_POLLING).
    waiting = {k for k, v in asm.items() if any(line.split()[0] in SPIN_HINTS for line in v)}
    frame_runs = [br if i not in waiting else (br[0], {}) for i, br in enumerate(frame_runs)]
    asm = {k: v for k, v in asm.items() if k not in waiting}
    insns = {s: {} for s in stages}
    for (b, rf) in frame_runs:
        for (t, s), r in rf.items():
            insns[s][t] = insns[s].get(t, 0.0) + r * b.n_insns
    result = {"instructions": insns, "coverage": acc / (total or 1.0), "cycles": {}, "functions": {},
              "waiting_blocks": len(waiting)}
    for cpu in mcpus:
        cost = mca_costs(asm, arch, cpu, mca)
        priced_insn = {s: 0.0 for s in stages}
        priced_cyc = {s: 0.0 for s in stages}
        cyc = {s: {} for s in stages}
        funcs: dict = {}
        for i, (b, rf) in enumerate(frame_runs):
            if i in cost:
                for (t, s), r in rf.items():
                    priced_insn[s] += r * b.n_insns
                    priced_cyc[s] += r * cost[i]
                    cyc[s][t] = cyc[s].get(t, 0.0) + r * cost[i]
                    funcs[b.symbol] = funcs.get(b.symbol, 0.0) + r * cost[i]
        for i, (b, rf) in enumerate(frame_runs):
            if i not in cost:
                for (t, s), r in rf.items():
                    cpi = priced_cyc[s] / priced_insn[s] if priced_insn[s] else 1.0
                    cyc[s][t] = cyc[s].get(t, 0.0) + r * b.n_insns * cpi
                    funcs[b.symbol] = funcs.get(b.symbol, 0.0) + r * b.n_insns * cpi
        result["cycles"][cpu] = cyc
        result["functions"][cpu] = funcs
    return result


def measured_clock_ghz() -> float:
    """This machine's core clock: a chain of dependent adds (one per cycle), timed."""
    src = r"""
#include <stdio.h>
#include <time.h>
int main(void) {
  long x = 0, n = 400000000;
  struct timespec a, b;
  clock_gettime(CLOCK_MONOTONIC, &a);
  for (long i = 0; i < n; i += 8)
    __asm__ volatile("add $1,%0\n add $1,%0\n add $1,%0\n add $1,%0\n add $1,%0\n add $1,%0\n add $1,%0\n add $1,%0" : "+r"(x));
  clock_gettime(CLOCK_MONOTONIC, &b);
  printf("%f\n", n / ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)));
  return x == 0;
}
"""
    with tempfile.TemporaryDirectory() as d:
        with open(os.path.join(d, "c.c"), "w") as f:
            f.write(src)
        subprocess.run(["cc", "-O1", "-o", os.path.join(d, "c"), os.path.join(d, "c.c")], check=True)
        return max(float(subprocess.run([os.path.join(d, "c")], capture_output=True, text=True,
                                        check=True).stdout) for _ in range(5))


def measured_stages(bench: str, model: str, family: str, threads: int, frames: int) -> dict:
    with tempfile.NamedTemporaryFile(suffix=".json") as js:
        subprocess.run([bench, "--model", model, "--kernels", family, "--threads", str(threads),
                        "--warmup", "2", "--frames", str(frames), "--no-peak", "--json", js.name],
                       check=True, capture_output=True)
        j = json.load(open(js.name))
    j = j.get("results", j)
    st = {k: v["median"] for k, v in j["stages"].items()}
    st["other"] = j["other_ms_median"]
    st["frame"] = j["latency_ms"]["median"]
    return st


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("model", nargs="?")
    p.add_argument("--arch", choices=["aarch64", "x86_64"], default="aarch64")
    p.add_argument("--family", help="kernel family (default: the dispatch's pick on --qemu-cpu)")
    p.add_argument("--qemu-cpu", help="QEMU CPU model (default neoverse-n1 on aarch64, max on x86_64)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--frames", type=int, default=2)
    p.add_argument("--mcpu", help="llvm-mca CPU models, comma-separated")
    p.add_argument("--clock", default="", help="GHz per model, e.g. cortex-a76=2.4 (defaults: "
                   + ", ".join(f"{k} {v}" for k, v in DEFAULT_CLOCK_GHZ.items()) + "; x86_64: measured)")
    p.add_argument("--bench", help="dvo_bench to run (default build/aarch64/bench/dvo_bench or build/bench/dvo_bench)")
    p.add_argument("--command", help="profile this command instead of dvo_bench; FRAMES in it is replaced")
    p.add_argument("--frames-between", default="1,3", help="with --command: the two frame counts")
    p.add_argument("--sysroot", default="/", help="qemu -L: where the aarch64 program's libraries are "
                   "(with --command: the tree bench/arm/node_arm64.sh extracts)")
    p.add_argument("--reuse-profiles", action="store_true",
                   help="price the profiles a previous run left in --work instead of running qemu again")
    p.add_argument("--measure", action="store_true", help="x86_64: also time dvo_bench natively per stage")
    p.add_argument("--top", type=int, default=0, help="also print the N costliest functions")
    p.add_argument("--json", help="write every figure to this file")
    p.add_argument("--work", default=os.path.join(ROOT, "build", "predict"))
    a = p.parse_args(argv)
    if not a.model and not a.command:
        p.error("a MODEL or --command is required")
    os.makedirs(a.work, exist_ok=True)
    plugin = build_plugin(a.work)
    qemu_cpu = a.qemu_cpu or ("neoverse-n1" if a.arch == "aarch64" else "max")
    mcpus = (a.mcpu or DEFAULT_MCPU[a.arch]).split(",")
    clocks = dict(DEFAULT_CLOCK_GHZ)
    for kv in filter(None, a.clock.split(",")):
        k, v = kv.split("=")
        clocks[k] = float(v)
    if a.arch == "x86_64":
        ghz = measured_clock_ghz()
        for cpu in mcpus:
            clocks.setdefault(cpu, ghz)
            if cpu not in a.clock:
                clocks[cpu] = ghz

    if a.command:
        n1, n2 = (int(x) for x in a.frames_between.split(","))
        profs = []
        for n in (n1, n2):
            out = os.path.join(a.work, f"command_{n}.prof")
            if not (a.reuse_profiles and os.path.exists(out)):
                run_profiled(shlex.split(a.command.replace("FRAMES", str(n))), a.arch, qemu_cpu, plugin, out,
                             a.sysroot)
            profs.append(read_profile(out))
        frame_runs = difference(profs[1], profs[0], n2 - n1)
        stages = ["frame"]
    else:
        bench = a.bench or os.path.join(ROOT, "build", "aarch64" if a.arch == "aarch64" else "", "bench", "dvo_bench")
        out = os.path.join(a.work, "dvo_bench.prof")
        cmd = [bench, "--model", a.model, "--threads", str(a.threads), "--warmup", "0",
               "--frames", str(a.frames), "--no-peak", "--no-pin"]
        if a.family:
            cmd += ["--kernels", a.family]
        if not (a.reuse_profiles and os.path.exists(out)):
            run_profiled(cmd, a.arch, qemu_cpu, plugin, out)
        prof = read_profile(out)
        stages = [s for s in STAGES if prof.entries.get(s)]
        frame_runs = per_frame_runs(prof, {s: prof.entries[s] for s in stages})
    res = predict(frame_runs, a.arch, mcpus, stages)

    measured = None
    if a.measure:
        if a.arch != "x86_64" or a.command:
            p.error("--measure is for dvo_bench on x86_64 (this machine)")
        measured = measured_stages(bench, a.model, a.family or "auto", a.threads, 10)

    title = a.command or f"{os.path.basename(a.model)}, {a.family or 'dispatch pick'} on qemu -cpu {qemu_cpu}"
    print(f"predicted per frame: {title}, {a.threads} threads; {100 * res['coverage']:.1f} % of the "
          f"instructions priced by llvm-mca block by block, the rest at their stage's mean")
    head = f"  {'stage':<12} {'Minsn':>9}"
    for cpu in mcpus:
        head += f" | {cpu + ' Mcyc':>18} {'ms @' + format(clocks.get(cpu, 0), '.2f') + 'GHz':>13}"
    if measured:
        head += " | measured ms  pred/meas"
    print(head)
    table = []
    for s in stages + ["frame"] if "frame" not in stages else stages:
        rows = stages if s == "frame" and len(stages) > 1 else [s]
        ins = sum(sum(res["instructions"][r].values()) for r in rows)
        line = f"  {s:<12} {ins / 1e6:>9.1f}"
        row = {"stage": s, "instructions": ins}
        for cpu in mcpus:
            cyc = sum(max(res["cycles"][cpu][r].values(), default=0.0) for r in rows)
            ms = cyc / (clocks[cpu] * 1e6) if cpu in clocks else float("nan")
            line += f" | {cyc / 1e6:>18.1f} {ms:>13.2f}"
            row[cpu] = {"cycles": cyc, "ms": ms, "clock_ghz": clocks.get(cpu)}
        if measured:
            m = measured.get(s)
            pred = row[mcpus[0]]["ms"]
            if m:
                line += f" | {m:>11.2f} {pred / m:>10.2f}"
                row["measured_ms"] = m
        print(line)
        table.append(row)
    if a.top:
        for cpu in mcpus[:1]:
            f = res["functions"][cpu]
            tot = sum(f.values()) or 1.0
            print(f"  costliest functions on {cpu} (share of the frame's cycles, all threads):")
            for name, c in sorted(f.items(), key=lambda kv: -kv[1])[:a.top]:
                print(f"    {100 * c / tot:5.1f} %  {name}")
    if a.json:
        with open(a.json, "w") as f:
            f0 = res["functions"][mcpus[0]]
            top = sorted(f0.items(), key=lambda kv: -kv[1])[:30]
            json.dump({"title": title, "threads": a.threads, "coverage": res["coverage"], "stages": table,
                       "clocks_ghz": clocks, "measured": measured,
                       "top_functions": {"mcpu": mcpus[0], "cycles": dict(top)}}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
