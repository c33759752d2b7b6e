# Tests of the kernel families (fp32 Linear, fp32 / fp16 convolutions; float ops) against naive double
# implementations and the reference family: tests/cpp/test_kernel_families.cc, test_float_ops.cc. Included by
# tests/CMakeLists.txt; needs DVO_ROOT and the dvo_kernels target. The test reads the kernels'
# private headers (internal/impl.h: half conversion, the x86 AVX2 fallback driver).
if(NOT TARGET GTest::gtest_main)
  find_package(GTest REQUIRED)
endif()
include(GoogleTest)
find_package(Threads REQUIRED)

# One test binary per source: the family tests read the kernels' private headers (kernels/).
function(dvo_family_test name)
  add_executable(${name} ${DVO_ROOT}/tests/cpp/${name}.cc)
  target_include_directories(${name} PRIVATE ${DVO_ROOT}/kernels/include ${DVO_ROOT}/kernels)
  # dvo and the golden models: KernelFamilies.ReportWhichRun opens a model with DVO_KERNELS_AUTO.
  target_link_libraries(${name} PRIVATE dvo dvo_kernels GTest::gtest_main Threads::Threads)
  target_compile_definitions(${name} PRIVATE DVO_GOLDEN_DIR="${DVO_ROOT}/tests/golden")
  target_compile_features(${name} PRIVATE cxx_std_17)
  if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
    target_compile_options(${name} PRIVATE -O2 -Wall -Wextra)
  endif()
  if(CMAKE_CROSSCOMPILING AND NOT CMAKE_CROSSCOMPILING_EMULATOR)
    add_test(NAME ${name} COMMAND ${name})
  else()
    gtest_discover_tests(${name} DISCOVERY_MODE PRE_TEST TEST_PREFIX "families.")
  endif()
endfunction()

dvo_family_test(test_kernel_families)
# The families' float ops (attention, LayerNorm, GELU) against the reference: test_float_ops.cc.
dvo_family_test(test_float_ops)
