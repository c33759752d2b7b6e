cmake_minimum_required(VERSION 3.18)
project(crocodvo VERSION 0.3.0 LANGUAGES C CXX)

# The runtime core (runtime/ + kernels/) depends on the flatbuffers headers only. OpenCV is for
# the tools (dvo_run), GoogleTest for the tests; both are optional so the core builds alone.
option(DVO_BUILD_TOOLS "Build dvo_run (needs OpenCV)" ON)
option(DVO_BUILD_TESTS "Build the C++ test suite (needs GoogleTest)" ON)
# Reliability builds (scripts/ci_sanitizers.sh, scripts/ci_fuzz.sh, docs/RELIABILITY.md).
# DVO_ALLOC_COUNTER: test_runtime interposes malloc to count allocations; sanitizer builds turn it
# OFF (the interposition fights the sanitizer's allocator) and count through the sanitizer's
# allocator hooks instead (tests/cpp/alloc_counter_sanitizer.cc).
option(DVO_ALLOC_COUNTER "Count allocations in test_runtime by interposing malloc" ON)
set(DVO_SANITIZE "" CACHE STRING "Sanitizers for every target, e.g. address,undefined or thread")
option(DVO_FUZZ "Build the libFuzzer harnesses of tests/fuzz (clang; instruments every target)" OFF)
if(DVO_SANITIZE)
  add_compile_options(-fsanitize=${DVO_SANITIZE} -fno-omit-frame-pointer -fno-sanitize-recover=all)
  add_link_options(-fsanitize=${DVO_SANITIZE})
endif()
if(DVO_FUZZ)
  add_compile_options(-fsanitize=fuzzer-no-link)
endif()

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "" FORCE)
endif()
set(DVO_ROOT ${CMAKE_CURRENT_SOURCE_DIR})

find_package(Threads REQUIRED)

# ---- schema: flatc generates the C++ reader header into the build tree -------------------------
find_program(DVO_FLATC flatc REQUIRED)
find_path(DVO_FLATBUFFERS_INCLUDE flatbuffers/flatbuffers.h REQUIRED)
set(DVO_SCHEMA ${DVO_ROOT}/runtime/schema/dvo_model.fbs)
set(DVO_GEN_DIR ${CMAKE_CURRENT_BINARY_DIR}/generated)
add_custom_command(
  OUTPUT ${DVO_GEN_DIR}/dvo_model_generated.h
  COMMAND ${DVO_FLATC} --cpp --scoped-enums --gen-object-api -o ${DVO_GEN_DIR} ${DVO_SCHEMA}
  DEPENDS ${DVO_SCHEMA}
  COMMENT "flatc: generating the .dvo schema reader")
add_custom_target(dvo_schema DEPENDS ${DVO_GEN_DIR}/dvo_model_generated.h)

add_subdirectory(kernels)
add_subdirectory(runtime)
add_subdirectory(converter)

# dvo_dump_outputs (tools/dvo_dump_outputs.cc): the C API and dvo_tool_common (tools/common) alone,
# no OpenCV or Eigen, so it is built in every configuration, cross builds included:
# scripts/ci_arm.sh compares its outputs on aarch64 with those of the x86-64 build
# (docs/DEPLOYMENT.md).
add_subdirectory(tools/common)
add_executable(dvo_dump_outputs tools/dvo_dump_outputs.cc)
target_link_libraries(dvo_dump_outputs PRIVATE dvo dvo_tool_common)
target_compile_options(dvo_dump_outputs PRIVATE -Wall -Wextra)
set_target_properties(dvo_dump_outputs PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/tools)

if(DVO_BUILD_TOOLS)
  find_package(OpenCV QUIET COMPONENTS core imgproc imgcodecs videoio)
  if(OpenCV_FOUND)
    add_subdirectory(tools)
  else()
    message(STATUS "OpenCV not found: dvo_run is not built")
  endif()
endif()

option(DVO_BUILD_BENCH "Build dvo_bench and dvo_gemm_bench" ON)
if(DVO_BUILD_BENCH)
  add_subdirectory(bench)
  include(${DVO_ROOT}/bench/kernels_bench.cmake)
endif()

if(DVO_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
