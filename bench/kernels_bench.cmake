# dvo_gemm_bench: the kernel families' Linear kernels against XNNPACK (bench/gemm_bench.cc).
# Included by the project's CMake after kernels/ (target dvo_kernels); needs DVO_ROOT (the
# repository root). XNNPACK (Debian libxnnpack-dev) is optional: without it the bench still builds
# and times the families against each other. pthreadpool (libpthreadpool-dev) is required: both our
# kernels and XNNPACK run on the same pool.
find_library(DVO_PTHREADPOOL pthreadpool)
find_path(DVO_PTHREADPOOL_INCLUDE pthreadpool.h)
find_library(DVO_XNNPACK NAMES XNNPACK xnnpack)
find_path(DVO_XNNPACK_INCLUDE xnnpack.h)

if(NOT DVO_PTHREADPOOL OR NOT DVO_PTHREADPOOL_INCLUDE)
  message(STATUS "pthreadpool not found: dvo_gemm_bench is not built")
else()
  find_package(Threads REQUIRED)
  add_executable(dvo_gemm_bench ${DVO_ROOT}/bench/gemm_bench.cc)
  target_include_directories(dvo_gemm_bench PRIVATE ${DVO_PTHREADPOOL_INCLUDE})
  target_link_libraries(dvo_gemm_bench PRIVATE dvo_kernels ${DVO_PTHREADPOOL} Threads::Threads)
  target_compile_features(dvo_gemm_bench PRIVATE cxx_std_17)
  if(DVO_XNNPACK AND DVO_XNNPACK_INCLUDE)
    target_include_directories(dvo_gemm_bench PRIVATE ${DVO_XNNPACK_INCLUDE})
    target_link_libraries(dvo_gemm_bench PRIVATE ${DVO_XNNPACK})
    target_compile_definitions(dvo_gemm_bench PRIVATE DVO_BENCH_HAVE_XNNPACK=1)
  else()
    message(STATUS "XNNPACK not found: dvo_gemm_bench times the families without the peer")
    target_compile_definitions(dvo_gemm_bench PRIVATE DVO_BENCH_HAVE_XNNPACK=0)
  endif()
  if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
    target_compile_options(dvo_gemm_bench PRIVATE -O2 -Wall -Wextra)
  endif()
endif()
