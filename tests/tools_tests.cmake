# The main job end to end: dvo_run on the bundled sample stream with the bundled model; the
# check script verifies every output exists, is well-formed, and the trajectory has one pose a
# frame starting at the identity.
if(TARGET dvo_run)
  add_test(NAME tools.dvo_run_sample_stream
           COMMAND ${CMAKE_COMMAND} -E env bash ${DVO_ROOT}/tests/tools/check_dvo_run.sh
                   $<TARGET_FILE:dvo_run> ${DVO_ROOT} ${CMAKE_CURRENT_BINARY_DIR}/dvo_run_out)
endif()
