# Every C++ test binary goes through dvo_add_test() (tests/dvo_add_test.cmake).
include(${DVO_ROOT}/tests/dvo_add_test.cmake)

# Kernel tests: each kernel against an independent naive implementation.
include(${DVO_ROOT}/tests/cpp/kernels_tests.cmake)

# Runtime tests: parity with the PyTorch golden files, token reuse, memory, bad input.
dvo_add_test(test_runtime ALLOC_COUNTER
  SOURCES test_parity.cc test_session.cc test_model_file.cc test_memory_plan.cc test_util.cc)

include(${DVO_ROOT}/tests/tools_tests.cmake)
include(${DVO_ROOT}/tests/bench_tests.cmake)
include(${DVO_ROOT}/tests/cpp/families_tests.cmake)
include(${DVO_ROOT}/tests/cpp/quant_tests.cmake)

# Reliability (docs/RELIABILITY.md): hardened model checks, hostile frames, refusals and resets
# mid-stream, shared models on threads.
dvo_add_test(test_reliability SOURCES test_reliability.cc test_util.cc LABELS reliability)

# Faults injected (docs/RELIABILITY.md, "Faults injected"): every allocation of open and create
# failed in turn, a model file truncated or replaced after open, a worker thread that cannot start
# (pthread_create interposed: thread_faults.cc), many sessions from four threads, bad options.
# DVO_FAULT_SESSIONS: sessions of ManySessions (1,000; lower it for a slow emulator).
set(DVO_FAULT_SESSIONS 1000 CACHE STRING "Sessions ManySessions creates and destroys when ctest runs it")
dvo_add_test(test_faults ALLOC_FAULTS SOURCES test_faults.cc thread_faults.cc test_util.cc
  LABELS faults ENVIRONMENT DVO_FAULT_SESSIONS=${DVO_FAULT_SESSIONS} TIMEOUT 900)
target_link_libraries(test_faults PRIVATE ${CMAKE_DL_LIBS})
if(DVO_CORE_NO_EXCEPTIONS)  # nothing catches in that core: the sweeps that need it skip
  target_compile_definitions(test_faults PRIVATE DVO_CORE_NO_EXCEPTIONS=1)
endif()

# The soak (label "soak"): a short stream in the default suite; scripts/ci_sanitizers.sh runs the
# binary for 10,000 frames (DVO_SOAK_FRAMES in the environment of a direct run sets the count).
set(DVO_SOAK_FRAMES 300 CACHE STRING "Frames of the soak test when ctest runs it")
dvo_add_test(test_soak SOURCES test_soak.cc test_util.cc
  LABELS soak ENVIRONMENT DVO_SOAK_FRAMES=${DVO_SOAK_FRAMES} TIMEOUT 900)

if(DVO_FUZZ)
  include(${DVO_ROOT}/tests/fuzz/fuzz.cmake)
endif()

# The run-time self-check (docs/EVALUATION.md): kernels on ground truth, and its buffers in the plan
# (exact arena, no allocation per frame, threads).
dvo_add_test(test_self_check ALLOC_COUNTER SOURCES test_self_check.cc test_util.cc)

# Photometric pose refinement (docs/API.md): kernels on the ray-cast room, the session option.
dvo_add_test(test_pose_refine ALLOC_COUNTER SOURCES test_pose_refine.cc test_util.cc)

# Deployment: platform probe, firmware-style example, installed-package consumer (docs/DEPLOYMENT.md).
include(${DVO_ROOT}/tests/firmware_tests.cmake)
