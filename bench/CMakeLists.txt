# dvo_bench: latency per frame and per stage, FLOP count, machine peak, memory (docs/PERFORMANCE.md).
# Added by the top-level CMakeLists.txt with add_subdirectory(bench). Needs only the runtime (and
# dvo_tool_common, tools/common: the argument parser and the JSON writer); with
# OpenCV it also reads .png/.jpg frames (--images), without it .ppm only.
add_executable(dvo_bench dvo_bench.cc bench_util.cc flops.cc peak_probe.cc)
target_link_libraries(dvo_bench PRIVATE dvo dvo_tool_common Threads::Threads)
target_compile_options(dvo_bench PRIVATE -Wall -Wextra)

find_package(OpenCV QUIET COMPONENTS core imgproc imgcodecs)
if(OpenCV_FOUND)
  target_compile_definitions(dvo_bench PRIVATE DVO_BENCH_HAVE_OPENCV=1)
  target_include_directories(dvo_bench PRIVATE ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(dvo_bench PRIVATE ${OpenCV_LIBS})
endif()
