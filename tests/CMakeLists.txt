find_package(GTest REQUIRED)
include(GoogleTest)

# Kernel tests: each kernel against an independent naive implementation.
include(${DVO_ROOT}/tests/cpp/kernels_tests.cmake)

# Runtime tests: parity with the PyTorch golden files, token reuse, memory, bad input.
add_executable(test_runtime
  cpp/test_parity.cc
  cpp/test_session.cc
  cpp/test_model_file.cc
  cpp/test_memory_plan.cc
  cpp/alloc_counter.cc
  cpp/test_util.cc)
target_include_directories(test_runtime PRIVATE ${DVO_ROOT}/runtime/src ${DVO_GEN_DIR} ${DVO_FLATBUFFERS_INCLUDE}
                                               ${DVO_ROOT}/tests/cpp)
target_link_libraries(test_runtime PRIVATE dvo dvo_kernels GTest::gtest_main)
target_compile_definitions(test_runtime PRIVATE DVO_GOLDEN_DIR="${DVO_ROOT}/tests/golden")
gtest_discover_tests(test_runtime DISCOVERY_TIMEOUT 60 DISCOVERY_MODE PRE_TEST)

include(${DVO_ROOT}/tests/tools_tests.cmake)
include(${DVO_ROOT}/tests/bench_tests.cmake)
include(${DVO_ROOT}/tests/cpp/families_tests.cmake)
include(${DVO_ROOT}/tests/cpp/quant_tests.cmake)

# Reliability (docs/RELIABILITY.md). Sanitizer builds (DVO_ALLOC_COUNTER=OFF) do not interpose
# malloc: test_runtime counts allocations through the sanitizer's allocator hooks instead.
if(NOT DVO_ALLOC_COUNTER)
  if(NOT DVO_SANITIZE)
    message(FATAL_ERROR "DVO_ALLOC_COUNTER=OFF counts allocations through a sanitizer's hooks: set DVO_SANITIZE")
  endif()
  set_source_files_properties(cpp/alloc_counter.cc PROPERTIES HEADER_FILE_ONLY ON)
  target_sources(test_runtime PRIVATE cpp/alloc_counter_sanitizer.cc)
endif()

# Hardened model checks, hostile frames, refusals and resets mid-stream, shared models on threads.
add_executable(test_reliability cpp/test_reliability.cc cpp/test_util.cc)
target_include_directories(test_reliability PRIVATE ${DVO_ROOT}/runtime/src ${DVO_GEN_DIR} ${DVO_FLATBUFFERS_INCLUDE} ${DVO_ROOT}/tests/cpp)
target_link_libraries(test_reliability PRIVATE dvo GTest::gtest_main)
target_compile_definitions(test_reliability PRIVATE DVO_GOLDEN_DIR="${DVO_ROOT}/tests/golden"
                                                    DVO_FUZZ_MODELS_DIR="${DVO_ROOT}/tests/fuzz/models")
gtest_discover_tests(test_reliability DISCOVERY_TIMEOUT 60 DISCOVERY_MODE PRE_TEST PROPERTIES LABELS reliability)

# The soak (label "soak"): a short stream in the default suite; scripts/ci_sanitizers.sh runs the
# binary for 10,000 frames (DVO_SOAK_FRAMES in the environment of a direct run sets the count).
set(DVO_SOAK_FRAMES 300 CACHE STRING "Frames of the soak test when ctest runs it")
add_executable(test_soak cpp/test_soak.cc cpp/test_util.cc)
target_include_directories(test_soak PRIVATE ${DVO_GEN_DIR} ${DVO_FLATBUFFERS_INCLUDE} ${DVO_ROOT}/tests/cpp)
target_link_libraries(test_soak PRIVATE dvo GTest::gtest_main)
target_compile_definitions(test_soak PRIVATE DVO_GOLDEN_DIR="${DVO_ROOT}/tests/golden")
gtest_discover_tests(test_soak DISCOVERY_TIMEOUT 60 DISCOVERY_MODE PRE_TEST PROPERTIES LABELS soak ENVIRONMENT DVO_SOAK_FRAMES=${DVO_SOAK_FRAMES} TIMEOUT 900)

if(DVO_FUZZ)
  include(${DVO_ROOT}/tests/fuzz/fuzz.cmake)
endif()

# The run-time self-check (docs/EVALUATION.md): kernels on ground truth, and its buffers in the plan
# (exact arena, no allocation per frame, threads).
add_executable(test_self_check cpp/test_self_check.cc cpp/alloc_counter.cc cpp/test_util.cc)
if(NOT DVO_ALLOC_COUNTER)
  target_sources(test_self_check PRIVATE cpp/alloc_counter_sanitizer.cc)
endif()
target_include_directories(test_self_check PRIVATE ${DVO_ROOT}/runtime/src ${DVO_GEN_DIR} ${DVO_FLATBUFFERS_INCLUDE}
                                                   ${DVO_ROOT}/tests/cpp)
target_link_libraries(test_self_check PRIVATE dvo dvo_kernels GTest::gtest_main)
target_compile_definitions(test_self_check PRIVATE DVO_GOLDEN_DIR="${DVO_ROOT}/tests/golden")
gtest_discover_tests(test_self_check DISCOVERY_TIMEOUT 60 DISCOVERY_MODE PRE_TEST)

# Photometric pose refinement (docs/API.md): kernels on the ray-cast room, the session option.
add_executable(test_pose_refine cpp/test_pose_refine.cc cpp/alloc_counter.cc cpp/test_util.cc)
if(NOT DVO_ALLOC_COUNTER)
  target_sources(test_pose_refine PRIVATE cpp/alloc_counter_sanitizer.cc)
endif()
target_include_directories(test_pose_refine PRIVATE ${DVO_ROOT}/runtime/src ${DVO_GEN_DIR} ${DVO_FLATBUFFERS_INCLUDE}
                                                    ${DVO_ROOT}/tests/cpp)
target_link_libraries(test_pose_refine PRIVATE dvo dvo_kernels GTest::gtest_main)
target_compile_definitions(test_pose_refine PRIVATE DVO_GOLDEN_DIR="${DVO_ROOT}/tests/golden")
gtest_discover_tests(test_pose_refine DISCOVERY_TIMEOUT 60 DISCOVERY_MODE PRE_TEST)

# Deployment: platform probe, firmware-style example, installed-package consumer (docs/DEPLOYMENT.md).
include(${DVO_ROOT}/tests/firmware_tests.cmake)
