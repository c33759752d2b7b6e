# The runtime core: model file, memory plan, session, stages, C API.
add_library(dvo
  src/c_api.cc
  src/errors.cc
  src/hparams.cc
  src/memory_plan.cc
  src/model.cc
  src/model_file.cc
  src/session.cc
  src/stages/blocks.cc
  src/thread_pool.cc
  src/weights.cc
  src/stages/decoder.cc
  src/stages/dpt_head.cc
  src/stages/encoder.cc
  src/stages/linear_head.cc
  src/stages/pose_head.cc
  src/stages/preprocess.cc
  src/stages/self_check.cc)
add_dependencies(dvo dvo_schema)
target_include_directories(dvo
  PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src ${DVO_GEN_DIR} ${DVO_FLATBUFFERS_INCLUDE})
target_link_libraries(dvo PUBLIC Threads::Threads PRIVATE dvo_kernels)
target_compile_options(dvo PRIVATE -Wall -Wextra)
