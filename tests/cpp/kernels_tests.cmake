# Tests of the reference kernels. Included by the top-level CMakeLists.txt, which sets DVO_ROOT
# (the repository root), adds kernels/ (target dvo_kernels) and calls enable_testing().
if(NOT TARGET GTest::gtest_main)
  find_package(GTest REQUIRED)
endif()
include(GoogleTest)

# One source per op family (kernels/reference/*.cc); shared helpers in ref_kernels_util.h.
add_executable(test_reference_kernels
  ${DVO_ROOT}/tests/cpp/test_ref_attention.cc
  ${DVO_ROOT}/tests/cpp/test_ref_conv.cc
  ${DVO_ROOT}/tests/cpp/test_ref_depth.cc
  ${DVO_ROOT}/tests/cpp/test_ref_gemm.cc
  ${DVO_ROOT}/tests/cpp/test_ref_norm_elementwise.cc
  ${DVO_ROOT}/tests/cpp/test_ref_patchify.cc
  ${DVO_ROOT}/tests/cpp/test_ref_pos_embed.cc
  ${DVO_ROOT}/tests/cpp/test_ref_resize.cc
  ${DVO_ROOT}/tests/cpp/test_ref_rope.cc)
target_link_libraries(test_reference_kernels PRIVATE dvo_kernels GTest::gtest_main)
target_compile_features(test_reference_kernels PRIVATE cxx_std_17)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(test_reference_kernels PRIVATE -Wall -Wextra)
endif()

if(CMAKE_CROSSCOMPILING AND NOT CMAKE_CROSSCOMPILING_EMULATOR)
  # The binary cannot run on the build machine to list its tests: one ctest entry for all.
  add_test(NAME test_reference_kernels COMMAND test_reference_kernels)
else()
  gtest_discover_tests(test_reference_kernels DISCOVERY_MODE PRE_TEST TEST_PREFIX "kernels.")
endif()
