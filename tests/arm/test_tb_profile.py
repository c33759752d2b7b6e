"""The instruction counter of bench/arm/predict.py (the tb_profile QEMU plugin), on aarch64
programs whose loops run a known number of instructions. Run by scripts/ci_arm.sh, which has
qemu-aarch64 and the cross compiler."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "bench", "arm"))
import predict  # noqa: E402

# Two threads each run a four-instruction loop in the stage "work": the caller N0 times, a second
# thread N1 times; then the caller runs a three-instruction wait loop (a yield hint) N2 times. The
# program repeats that argv[1] times. Markers as the runtime's (runtime/src/trace_markers.cc).
PROGRAM = r"""
#include <pthread.h>
#include <stdlib.h>
__attribute__((noipa)) void dvo_trace_stage_work(void) { __asm__ volatile(""); }
__attribute__((noipa)) void dvo_trace_stage_none(void) { __asm__ volatile(""); }
static void spin(long n) {
  __asm__ volatile("mov x9, %0\n1: add x10, x10, #1\n add x11, x11, #3\n subs x9, x9, #1\n b.ne 1b"
                   :: "r"(n) : "x9", "x10", "x11", "cc");
}
static void wait_loop(long n) {
  __asm__ volatile("mov x9, %0\n1: yield\n subs x9, x9, #1\n b.ne 1b" :: "r"(n) : "x9", "cc");
}
static void* worker(void* n) { spin((long)n); return 0; }
int main(int argc, char** argv) {
  const int reps = argc > 1 ? atoi(argv[1]) : 1;
  for (int r = 0; r < reps; ++r) {
    dvo_trace_stage_work();
    pthread_t t;
    pthread_create(&t, 0, worker, (void*)N1);
    spin(N0);
    pthread_join(t, 0);
    wait_loop(N2);
    dvo_trace_stage_none();
  }
  return 0;
}
"""
N0, N1, N2 = 50000, 20000, 30000


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    d = tmp_path_factory.mktemp("tb_profile")
    src = d / "loops.c"
    src.write_text(PROGRAM.replace("N0", str(N0)).replace("N1", str(N1)).replace("N2", str(N2)))
    exe = d / "loops"
    subprocess.run(["aarch64-linux-gnu-gcc", "-O2", "-pthread", "-o", str(exe), str(src)], check=True)
    return d, str(exe), predict.build_plugin(str(d))


def profile(built, reps: int) -> predict.Profile:
    d, exe, plugin = built
    out = str(d / f"loops_{reps}.prof")
    predict.run_profiled([exe, str(reps)], "aarch64", "cortex-a53", plugin, out)
    return predict.read_profile(out)


def stage_instructions(runs, stage):
    """{thread: instructions} of one stage, from per-frame block runs."""
    per = {}
    for b, rf in runs:
        for (t, s), r in rf.items():
            if s == stage:
                per[t] = per.get(t, 0.0) + r * b.n_insns
    return per


def test_counts_each_threads_loop_in_its_stage(built):
    prof = profile(built, 3)
    assert prof.entries["work"] == 3
    per = stage_instructions(predict.per_frame_runs(prof, {"work": 3}), "work")
    main_thread, worker = sorted(per.values(), reverse=True)[:2]
    # The loops' own instructions, plus thread creation and join (a few thousand at most).
    assert 4 * N0 + 3 * N2 <= main_thread <= 4 * N0 + 3 * N2 + 20000
    assert 4 * N1 <= worker <= 4 * N1 + 5000
    assert len(per) == 2


def test_difference_of_two_runs_is_one_repetition(built):
    one, three = profile(built, 1), profile(built, 3)
    per = stage_instructions(predict.difference(three, one, 2), "frame")
    total = sum(per.values())
    assert 4 * (N0 + N1) + 3 * N2 <= total <= 4 * (N0 + N1) + 3 * N2 + 25000


def test_llvm_mca_prices_the_loops_and_not_the_wait(built):
    prof = profile(built, 2)
    runs = predict.per_frame_runs(prof, {"work": 2})
    res = predict.predict(runs, "aarch64", ["cortex-a55"], ["work"])
    insns = sum(res["instructions"]["work"].values())
    assert 4 * (N0 + N1) <= insns <= 4 * (N0 + N1) + 25000  # the yield loop is waiting, not work
    cycles = sum(res["cycles"]["cortex-a55"]["work"].values())
    # Dual-issue in order: two to four instructions a cycle would be wrong, so would one in four.
    assert insns / 2.5 <= cycles <= insns * 1.5
