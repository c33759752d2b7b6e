# User tools on top of the runtime; OpenCV lives here, never in the runtime core.
#   dvo_run:  a folder, TUM sequence, video or camera through a model (outputs, preview, self-check)
#   dvo_eval: depth and odometry metrics against ground truth (docs/EVALUATION.md); needs Eigen and
#             OpenCV's calib3d and video (the classical reference of --classical)
# highgui (dvo_run --show) is optional: without it --show is refused with a message.
find_package(OpenCV QUIET COMPONENTS highgui)
set(DVO_HAVE_HIGHGUI ${OpenCV_highgui_FOUND})
if(NOT DVO_HAVE_HIGHGUI AND TARGET opencv_highgui)
  set(DVO_HAVE_HIGHGUI ON)
endif()
find_package(OpenCV QUIET COMPONENTS core imgproc imgcodecs videoio)

# What dvo_run and dvo_eval read: sequences, trajectories, depth PNGs (OpenCV). The parts without
# OpenCV are in dvo_tool_common (tools/common, added by the top-level CMakeLists.txt).
add_library(dvo_tool_data STATIC dataset.cc trajectory.cc visp.cc point_cloud.cc)
target_include_directories(dvo_tool_data PUBLIC ${OpenCV_INCLUDE_DIRS})
target_link_libraries(dvo_tool_data PUBLIC dvo_tool_common ${OpenCV_LIBS})
target_compile_options(dvo_tool_data PRIVATE -Wall -Wextra)

add_executable(dvo_run dvo_run.cc)
target_link_libraries(dvo_run PRIVATE dvo dvo_tool_data)
target_compile_options(dvo_run PRIVATE -Wall -Wextra)
if(DVO_HAVE_HIGHGUI)
  target_compile_definitions(dvo_run PRIVATE DVO_HAVE_HIGHGUI=1)
  target_link_libraries(dvo_run PRIVATE opencv_highgui)
endif()

# dvo_eval_core: the metrics, the baselines and the classical two-view reference (calib3d, video),
# which dvo_eval and the unit tests of tests/tools_tests.cmake link.
find_package(Eigen3 3.3 QUIET NO_MODULE)
find_package(OpenCV QUIET COMPONENTS calib3d video)
if(TARGET Eigen3::Eigen AND OpenCV_FOUND)
  add_library(dvo_eval_core STATIC metrics.cc umeyama.cc classical.cc baselines.cc)
  target_link_libraries(dvo_eval_core PUBLIC dvo_tool_data Eigen3::Eigen ${OpenCV_LIBS})
  target_compile_options(dvo_eval_core PRIVATE -Wall -Wextra)
  add_executable(dvo_eval dvo_eval.cc)
  # dvo_kernels for --self-check-oracle: the runtime's self-check kernel on ground truth.
  target_link_libraries(dvo_eval PRIVATE dvo dvo_kernels dvo_eval_core)
  target_compile_options(dvo_eval PRIVATE -Wall -Wextra)
else()
  message(STATUS "Eigen3 or OpenCV's calib3d / video not found: dvo_eval is not built")
endif()
