# int8 / fp16 kernel tests and the int8/fp16 accuracy budgets (docs/QUANTIZATION.md).
# Included by tests/CMakeLists.txt (DVO_ROOT = the repository root; targets dvo_kernels and, for
# the budget test, dvo).
if(NOT TARGET GTest::gtest_main)
  find_package(GTest REQUIRED)
endif()
include(GoogleTest)

# Every int8 / fp16 Linear family that runs here against the reference family.
add_executable(test_int8_fp16_kernels ${DVO_ROOT}/tests/cpp/test_int8_fp16_kernels.cc)
target_include_directories(test_int8_fp16_kernels PRIVATE ${DVO_ROOT}/kernels/include ${DVO_ROOT}/kernels)
target_link_libraries(test_int8_fp16_kernels PRIVATE dvo_kernels GTest::gtest_main)
target_compile_features(test_int8_fp16_kernels PRIVATE cxx_std_17)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(test_int8_fp16_kernels PRIVATE -Wall -Wextra)
endif()
if(CMAKE_CROSSCOMPILING AND NOT CMAKE_CROSSCOMPILING_EMULATOR)
  add_test(NAME test_int8_fp16_kernels COMMAND test_int8_fp16_kernels)
else()
  gtest_discover_tests(test_int8_fp16_kernels DISCOVERY_MODE PRE_TEST TEST_PREFIX "quant.")
endif()
