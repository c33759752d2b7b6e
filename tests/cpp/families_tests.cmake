# Tests of the kernel families (fp32 Linear, fp32 / fp16 convolutions) against naive double
# implementations and the reference family: tests/cpp/test_kernel_families.cc. Included by
# tests/CMakeLists.txt; needs DVO_ROOT and the dvo_kernels target. The test reads the kernels'
# private headers (internal/impl.h: half conversion, the x86 AVX2 fallback driver).
if(NOT TARGET GTest::gtest_main)
  find_package(GTest REQUIRED)
endif()
include(GoogleTest)
find_package(Threads REQUIRED)

add_executable(test_kernel_families ${DVO_ROOT}/tests/cpp/test_kernel_families.cc)
target_include_directories(test_kernel_families PRIVATE ${DVO_ROOT}/kernels/include ${DVO_ROOT}/kernels)
target_link_libraries(test_kernel_families PRIVATE dvo_kernels GTest::gtest_main Threads::Threads)
target_compile_features(test_kernel_families PRIVATE cxx_std_17)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(test_kernel_families PRIVATE -O2 -Wall -Wextra)
endif()

if(CMAKE_CROSSCOMPILING AND NOT CMAKE_CROSSCOMPILING_EMULATOR)
  add_test(NAME test_kernel_families COMMAND test_kernel_families)
else()
  gtest_discover_tests(test_kernel_families DISCOVERY_MODE PRE_TEST TEST_PREFIX "families.")
endif()

# The families' float ops (attention, LayerNorm, GELU) against the reference: test_float_ops.cc.
add_executable(test_float_ops ${DVO_ROOT}/tests/cpp/test_float_ops.cc)
target_include_directories(test_float_ops PRIVATE ${DVO_ROOT}/kernels/include)
target_link_libraries(test_float_ops PRIVATE dvo_kernels GTest::gtest_main Threads::Threads)
target_compile_features(test_float_ops PRIVATE cxx_std_17)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(test_float_ops PRIVATE -O2 -Wall -Wextra)
endif()
if(CMAKE_CROSSCOMPILING AND NOT CMAKE_CROSSCOMPILING_EMULATOR)
  add_test(NAME test_float_ops COMMAND test_float_ops)
else()
  gtest_discover_tests(test_float_ops DISCOVERY_MODE PRE_TEST TEST_PREFIX "families.")
endif()
