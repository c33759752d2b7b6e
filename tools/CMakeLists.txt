# User tools on top of the runtime; OpenCV lives here, never in the runtime core.
add_executable(dvo_run dvo_run.cc trajectory.cc)
target_include_directories(dvo_run PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(dvo_run PRIVATE dvo ${OpenCV_LIBS})
target_compile_options(dvo_run PRIVATE -Wall -Wextra)
