# Portable reference kernels (kernels/include/dvo/kernels/reference.h, docs/KERNELS.md).
# Added by the top-level CMakeLists.txt with add_subdirectory(kernels).
cmake_minimum_required(VERSION 3.16)

add_library(dvo_kernels STATIC
  reference/gemm.cc
  reference/norm_elementwise.cc
  reference/attention.cc
  reference/rope.cc
  reference/pos_embed.cc
  reference/conv.cc
  reference/resize.cc
  reference/patchify.cc
  reference/depth.cc
)
target_include_directories(dvo_kernels PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_compile_features(dvo_kernels PUBLIC cxx_std_17)
set_target_properties(dvo_kernels PROPERTIES POSITION_INDEPENDENT_CODE ON)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  # -O2 even in Debug builds: the reference kernels run whole test models in CI.
  # -ffp-contract=off: no compiler-chosen FMA contraction, so one output element is computed by the
  # same float operations in every code path (threading invariance, reproducible ground truth).
  target_compile_options(dvo_kernels PRIVATE -O2 -Wall -Wextra -ffp-contract=off)
endif()
