# The main job end to end: dvo_run on the bundled sample stream with the bundled model; the
# check script verifies every output exists, is well-formed, and the trajectory has one pose a
# frame starting at the identity.
if(TARGET dvo_run)
  add_test(NAME tools.dvo_run_sample_stream
           COMMAND ${CMAKE_COMMAND} -E env bash ${DVO_ROOT}/tests/tools/check_dvo_run.sh
                   $<TARGET_FILE:dvo_run> ${DVO_ROOT} ${CMAKE_CURRENT_BINARY_DIR}/dvo_run_out)
endif()

# The real-camera evaluation's pieces (docs/EVALUATION.md, "Real cameras (ViSP)") on data the test
# makes: ViSP's file formats, the depth alignment, Spearman, the baselines, the motion statistics,
# the classical rotation; one test reads the visp-images-data package and skips without it.
if(TARGET dvo_eval_core)
  dvo_add_test(test_eval_real SOURCES ${DVO_ROOT}/tests/tools/test_eval_real.cc TEST_PREFIX tools.)
  target_link_libraries(test_eval_real PRIVATE dvo_eval_core)
endif()
