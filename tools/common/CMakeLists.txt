# dvo_tool_common: what the tools and dvo_bench share (the argument parser, the JSON writer, the
# model-and-session helper, intrinsics, the TUM text files). The C API and the standard library
# only, no OpenCV or Eigen: dvo_dump_outputs and dvo_bench link it in every configuration, cross
# builds included. Added by the top-level CMakeLists.txt, before dvo_dump_outputs.
add_library(dvo_tool_common STATIC args.cc intrinsics.cc json.cc session.cc tum.cc)
target_include_directories(dvo_tool_common PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/..)
target_link_libraries(dvo_tool_common PUBLIC dvo)
target_compile_options(dvo_tool_common PRIVATE -Wall -Wextra)
