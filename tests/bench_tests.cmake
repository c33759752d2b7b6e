# dvo_bench smoke tests (issue 4): the bundled model, both modes, --json checked for its fields and
# sane values (tests/bench/check_bench_json.cmake). No timing thresholds. Included from
# tests/CMakeLists.txt; needs the dvo_bench target (add_subdirectory(bench) before the tests).
if(TARGET dvo_bench)
  set(_dvo_bench_model ${DVO_ROOT}/models/zoo/crocodvo-small-dpt-ad.dvo)
  # stream with the kernels the runtime picks; pair pinned to the reference family (DVO_KERNELS).
  foreach(_mode stream pair)
    if(_mode STREQUAL "pair")
      set(_kernels -DKERNELS=reference)
    else()
      set(_kernels)
    endif()
    add_test(NAME dvo_bench.${_mode}_json
             COMMAND ${CMAKE_COMMAND}
                     -DDVO_BENCH=$<TARGET_FILE:dvo_bench>
                     -DMODEL=${_dvo_bench_model}
                     -DMODE=${_mode}
                     -DFRAMES=3
                     ${_kernels}
                     -DOUT=${CMAKE_CURRENT_BINARY_DIR}/dvo_bench_${_mode}.json
                     -P ${DVO_ROOT}/tests/bench/check_bench_json.cmake)
    set_tests_properties(dvo_bench.${_mode}_json PROPERTIES TIMEOUT 120 LABELS bench)
  endforeach()
  # --input: frames of another size through the session's resize.
  add_test(NAME dvo_bench.resize_json
           COMMAND ${CMAKE_COMMAND}
                   -DDVO_BENCH=$<TARGET_FILE:dvo_bench>
                   -DMODEL=${_dvo_bench_model}
                   -DMODE=stream
                   -DFRAMES=2
                   -DINPUT=200x150
                   -DOUT=${CMAKE_CURRENT_BINARY_DIR}/dvo_bench_resize.json
                   -P ${DVO_ROOT}/tests/bench/check_bench_json.cmake)
  set_tests_properties(dvo_bench.resize_json PROPERTIES TIMEOUT 120 LABELS bench)
else()
  message(STATUS "dvo_bench target not defined (add_subdirectory(bench) before tests/): bench tests skipped")
endif()
