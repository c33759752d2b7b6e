#!/usr/bin/env -S /usr/bin/python3
"""The hot loop of one aarch64 kernel in the cross build's object code, through llvm-mca.

    bench/arm/mca_loop.py OBJECT.o SYMBOL_PART [--mcpu neoverse-n2,cortex-a76,cortex-a55] [--macs N]
                          [--mca llvm-mca-16] [--show]

Disassembles OBJECT.o (aarch64-linux-gnu-objdump), takes the first function whose demangled name
contains SYMBOL_PART, and in it the innermost loop (a backward branch and its body, enclosing no
other) holding the most multiply instructions (sdot, smmla, smull/smlal, sadalp, fmla, fmul): the micro-kernel's inner
loop. Prints its instruction count and, per -mcpu, llvm-mca's predicted cycles per iteration
(its reciprocal throughput over 100 iterations). The scheduling models: cortex-a55 in order (LLVM 14
and 16); Neoverse N2, also used for V1 (LLVM 16: apt-get install llvm-16); every other big core,
cortex-a76 and neoverse-n1 among them, on the Cortex-A57 model (both versions). With --macs (the multiply-adds one iteration does), also
instructions and cycles per 1024 multiply-adds. A prediction, not a measurement: no cache misses,
no branch mispredictions, the loop alone.
"""
from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys

MULTIPLY = re.compile(r"^\s*(sdot|udot|usdot|smmla|ummla|smull2?|smlal2?|sadalp|fmla|fmul|bfmmla|bfdot)\b")
INSN = re.compile(r"^\s*([0-9a-f]+):\s+(.*)$")
BRANCH = re.compile(r"^(b\.\w+|b|cbn?z|tbn?z)\s+(?:[wx]\d+,\s*(?:#\d+,\s*)?)?([0-9a-f]+)\b")


def function_lines(obj: str, part: str):
    out = subprocess.run(["aarch64-linux-gnu-objdump", "-d", "--no-show-raw-insn", "-C", obj],
                         capture_output=True, text=True, check=True).stdout
    body, name = [], None
    for line in out.splitlines():
        if line.endswith(">:") and "<" in line:
            if name is not None:
                break
            if part in line:
                name = line[line.index("<") + 1:-2]
            continue
        if name is not None:
            m = INSN.match(line)
            if m:
                body.append((int(m.group(1), 16), m.group(2).split("//")[0].strip()))
    if name is None:
        raise SystemExit(f"mca_loop: no function containing {part!r} in {obj}")
    return name, body


def hottest_loop(body):
    """The innermost loop (no other backward branch inside it) with the most multiplies."""
    loops = []
    for addr, text in body:
        m = BRANCH.match(text)
        if m and int(m.group(2), 16) < addr:
            loops.append((int(m.group(2), 16), addr))
    best = None
    for lo, hi in loops:
        if any(lo <= a < hi and lo <= b for b, a in loops if (b, a) != (lo, hi)):
            continue  # encloses another loop
        loop = [t for a, t in body if lo <= a <= hi]
        mults = sum(1 for t in loop if MULTIPLY.match(t))
        if best is None or mults > best[0]:
            best = (mults, loop)
    if best is None:
        raise SystemExit("mca_loop: the function has no loop")
    return best[1]


def default_mca() -> str:
    """llvm-mca-16 when installed (it has the Neoverse N2 model), else llvm-mca."""
    return "llvm-mca-16" if shutil.which("llvm-mca-16") else "llvm-mca"


def mca_cycles(loop, mcpu: str, mca: str = "llvm-mca") -> float:
    asm = "\n".join(re.sub(r"\s+<[^>]*>", "", t) for t in loop if not BRANCH.match(t)) + "\n"
    r = subprocess.run([mca, "-mtriple=aarch64", f"-mcpu={mcpu}", "-iterations=100"], input=asm,
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"mca_loop: {mca} -mcpu={mcpu}: {r.stderr.strip()}")
    cycles = int(re.search(r"Total Cycles:\s+(\d+)", r.stdout).group(1))
    return cycles / 100.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("object")
    p.add_argument("symbol")
    p.add_argument("--mcpu", default="neoverse-n2,cortex-a76,cortex-a55")
    p.add_argument("--mca", default=default_mca(), help="the llvm-mca to run (default: llvm-mca-16 if installed)")
    p.add_argument("--macs", type=int, help="multiply-adds per loop iteration")
    p.add_argument("--show", action="store_true", help="print the loop")
    a = p.parse_args(argv)
    name, body = function_lines(a.object, a.symbol)
    loop = hottest_loop(body)
    print(f"{name} ({a.mca}): loop of {len(loop)} instructions ({sum(1 for t in loop if MULTIPLY.match(t))} multiplies)")
    if a.show:
        print("\n".join("    " + t for t in loop))
    for cpu in a.mcpu.split(","):
        c = mca_cycles(loop, cpu, a.mca)
        extra = ""
        if a.macs:
            extra = f"; per 1024 multiply-adds: {1024 * len(loop) / a.macs:.1f} instructions, {1024 * c / a.macs:.1f} cycles"
        print(f"  -mcpu={cpu}: {c:.2f} cycles per iteration{extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
