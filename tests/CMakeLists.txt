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

