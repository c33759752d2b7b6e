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
  src/trace_markers.cc
  src/weights.cc
  src/stages/decoder.cc
  src/stages/dpt_head.cc
  src/stages/encoder.cc
  src/stages/linear_head.cc
  src/stages/pose_head.cc
  src/stages/pose_refine.cc
  src/stages/preprocess.cc
  src/stages/self_check.cc)
add_dependencies(dvo dvo_schema)
target_include_directories(dvo
  PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src ${DVO_GEN_DIR} ${DVO_FLATBUFFERS_INCLUDE})
target_link_libraries(dvo PUBLIC Threads::Threads PRIVATE dvo_kernels)
target_compile_options(dvo PRIVATE -Wall -Wextra)

# ---- deployment: the libraries we ship, install rules, CMake package, pkg-config ----------------
# docs/DEPLOYMENT.md. In the build tree the tests link `dvo` (static, runtime only) and
# `dvo_kernels`; what is installed is built from the same objects:
#   dvo_static -> libdvo.a   runtime + kernels in one archive (link with cpuinfo, pthread, libstdc++)
#   dvo_shared -> libdvo.so  runtime + kernels, exporting the C API (dvo_*) and nothing else
option(DVO_CORE_NO_EXCEPTIONS "Build the runtime core and kernels with -fno-exceptions -fno-rtti (allocation failure at open/create aborts)" OFF)
option(DVO_INSTALL "Build libdvo.a / libdvo.so and install them with the header, CMake package and pkg-config files" ON)

# Only DVO_API (the C API) is visible from a shared library; everything else is internal.
set_target_properties(dvo PROPERTIES CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
if(DVO_CORE_NO_EXCEPTIONS)
  target_compile_options(dvo PRIVATE -fno-exceptions -fno-rtti)
  target_compile_options(dvo_kernels PRIVATE -fno-exceptions -fno-rtti)
endif()

if(DVO_INSTALL)
  include(GNUInstallDirs)
  include(CMakePackageConfigHelpers)
  set(DVO_SOVERSION ${PROJECT_VERSION_MAJOR}.${PROJECT_VERSION_MINOR})  # 0.x: every minor may change the ABI
  set(_dvo_dist ${CMAKE_CURRENT_BINARY_DIR}/dist)

  add_library(dvo_static STATIC $<TARGET_OBJECTS:dvo> $<TARGET_OBJECTS:dvo_kernels>)
  add_library(dvo_shared SHARED $<TARGET_OBJECTS:dvo> $<TARGET_OBJECTS:dvo_kernels>)
  foreach(_t dvo_static dvo_shared)
    target_include_directories(${_t} PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
    target_link_libraries(${_t} PUBLIC Threads::Threads)
    set_target_properties(${_t} PROPERTIES OUTPUT_NAME dvo LINKER_LANGUAGE CXX
                          ARCHIVE_OUTPUT_DIRECTORY ${_dvo_dist} LIBRARY_OUTPUT_DIRECTORY ${_dvo_dist})
  endforeach()
  target_link_libraries(dvo_static INTERFACE ${DVO_CPUINFO})
  target_link_libraries(dvo_shared PRIVATE ${DVO_CPUINFO})
  # The kernels' objects are compiled with default visibility: the version script keeps their
  # symbols (and libstdc++'s inline instantiations) local as well.
  set(_dvo_map ${CMAKE_CURRENT_BINARY_DIR}/dvo.map)
  file(WRITE ${_dvo_map} "{\n  global: dvo_*;\n  local: *;\n};\n")
  target_link_options(dvo_shared PRIVATE -Wl,--version-script=${_dvo_map})
  # --no-undefined catches a missing dependency at link time. Not in instrumented builds: clang
  # links the sanitizer and libFuzzer runtimes into executables only, and a shared library's
  # __asan_* / __tsan_* / __sanitizer_cov_* references resolve against the executable at load.
  if(NOT DVO_SANITIZE AND NOT DVO_FUZZ)
    target_link_options(dvo_shared PRIVATE -Wl,--no-undefined)
  endif()
  set_target_properties(dvo_shared PROPERTIES VERSION ${PROJECT_VERSION} SOVERSION ${DVO_SOVERSION}
                        LINK_DEPENDS ${_dvo_map})

  install(TARGETS dvo_shared dvo_static
          LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR} COMPONENT dvo NAMELINK_COMPONENT dvo
          ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR} COMPONENT dvo)
  install(FILES ${CMAKE_CURRENT_SOURCE_DIR}/include/dvo/dvo.h
          DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/dvo COMPONENT dvo)

  # CMake package: find_package(dvo) gives dvo::dvo (libdvo.so) and dvo::dvo_static (libdvo.a).
  # Relocatable: every path is relative to the installed config file.
  get_filename_component(DVO_CPUINFO_NAME "${DVO_CPUINFO}" NAME)
  configure_package_config_file(${DVO_ROOT}/cmake/dvoConfig.cmake.in
    ${CMAKE_CURRENT_BINARY_DIR}/dvoConfig.cmake
    INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/dvo
    PATH_VARS CMAKE_INSTALL_INCLUDEDIR CMAKE_INSTALL_LIBDIR)
  write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/dvoConfigVersion.cmake
    VERSION ${PROJECT_VERSION} COMPATIBILITY SameMinorVersion)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/dvoConfig.cmake ${CMAKE_CURRENT_BINARY_DIR}/dvoConfigVersion.cmake
          DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/dvo COMPONENT dvo)

  # pkg-config: dvo.pc (libdvo.so; --static adds what libdvo.a needs) and dvo-static.pc (libdvo.a
  # by path, so it wins over libdvo.so in the same directory). prefix is found from the .pc file's
  # own location, so the installed tree can be moved or copied onto a target's root.
  if(DVO_CPUINFO_NAME MATCHES "^lib(.+)\\.(so|a)$")
    set(DVO_PC_CPUINFO "-l${CMAKE_MATCH_1}")
  else()
    set(DVO_PC_CPUINFO "-l:${DVO_CPUINFO_NAME}")  # e.g. libcpuinfo.so.0 without its dev symlink
  endif()
  file(RELATIVE_PATH DVO_PC_PREFIX_FROM_PCDIR "/dvo-prefix/${CMAKE_INSTALL_LIBDIR}/pkgconfig" "/dvo-prefix")
  string(REGEX REPLACE "/$" "" DVO_PC_PREFIX_FROM_PCDIR "${DVO_PC_PREFIX_FROM_PCDIR}")
  foreach(_pc dvo dvo-static)
    configure_file(${DVO_ROOT}/cmake/${_pc}.pc.in ${CMAKE_CURRENT_BINARY_DIR}/${_pc}.pc @ONLY)
    install(FILES ${CMAKE_CURRENT_BINARY_DIR}/${_pc}.pc DESTINATION ${CMAKE_INSTALL_LIBDIR}/pkgconfig COMPONENT dvo)
  endforeach()

  # The dvo Python package (python/dvo, docs/API.md "Python"): Debian's dist-packages layout under
  # the prefix. _install.py names the installed library relative to the package, so the tree stays
  # relocatable like the .pc files.
  set(DVO_PYTHON_INSTALL_DIR "lib/python3/dist-packages" CACHE STRING "where the dvo Python package installs, under the prefix")
  file(RELATIVE_PATH _dvo_py_to_lib "/dvo-prefix/${DVO_PYTHON_INSTALL_DIR}/dvo" "/dvo-prefix/${CMAKE_INSTALL_LIBDIR}")
  file(WRITE ${CMAKE_CURRENT_BINARY_DIR}/dvo_python_install.py
       "# Written by the CMake install: the library this installed package loads.\n"
       "import os\n\n"
       "LIBRARY = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), \"${_dvo_py_to_lib}\",\n"
       "                                        \"libdvo.so.${DVO_SOVERSION}\"))\n")
  install(DIRECTORY ${DVO_ROOT}/python/dvo DESTINATION ${DVO_PYTHON_INSTALL_DIR} COMPONENT dvo
          PATTERN "__pycache__" EXCLUDE)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/dvo_python_install.py DESTINATION ${DVO_PYTHON_INSTALL_DIR}/dvo
          RENAME _install.py COMPONENT dvo)
endif()
