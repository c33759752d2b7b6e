# libFuzzer harnesses (docs/RELIABILITY.md). Included by tests/CMakeLists.txt when DVO_FUZZ=ON
# (clang; the top level then instruments every target with -fsanitize=fuzzer-no-link). Built and
# run by scripts/ci_fuzz.sh, with DVO_SANITIZE=address,undefined.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "DVO_FUZZ needs clang (libFuzzer): configure with CXX=clang++")
endif()
foreach(harness fuzz_model_open fuzz_push_frame fuzz_session_options)
  add_executable(${harness} ${DVO_ROOT}/tests/fuzz/${harness}.cc)
  target_link_libraries(${harness} PRIVATE dvo)
  target_compile_options(${harness} PRIVATE -fsanitize=fuzzer)
  target_link_options(${harness} PRIVATE -fsanitize=fuzzer)
endforeach()
target_compile_definitions(fuzz_push_frame PRIVATE DVO_GOLDEN_DIR="${DVO_ROOT}/tests/golden"
                                                   DVO_FUZZ_MODELS_DIR="${DVO_ROOT}/tests/fuzz/models")
target_compile_definitions(fuzz_session_options PRIVATE DVO_FUZZ_MODELS_DIR="${DVO_ROOT}/tests/fuzz/models")
