# Deployment tests (docs/DEPLOYMENT.md). Included at the end of tests/CMakeLists.txt (DVO_ROOT = the
# repository root; targets dvo_kernels, dvo_static from runtime/CMakeLists.txt). In a cross build
# every binary runs through CMAKE_CROSSCOMPILING_EMULATOR (qemu-aarch64: scripts/ci_arm.sh).
#
#   deploy.platform_probe  the CPU features the kernel dispatcher sees and the family it picks
#   deploy.dump_outputs    tools/dvo_dump_outputs and tools/dvo_outputs.py compare (native only)
#   firmware.demo          examples/firmware: model linked into the binary, static arena sized from
#                          the API, one thread, no heap after start-up (counted), golden outputs
#   deploy.consumer        cmake --install, then an outside C99 project built against the installed
#                          tree with find_package(dvo) and with pkg-config, and run

# ---- deploy.platform_probe ---------------------------------------------------------------------
add_executable(dvo_platform_probe ${DVO_ROOT}/tests/consumer/platform_probe.cc)
target_link_libraries(dvo_platform_probe PRIVATE dvo_kernels)
target_include_directories(dvo_platform_probe PRIVATE ${DVO_ROOT}/kernels/include)
add_test(NAME deploy.platform_probe COMMAND dvo_platform_probe)
set_tests_properties(deploy.platform_probe PROPERTIES PASS_REGULAR_EXPRESSION "platform: best_family=" LABELS deploy)

# ---- deploy.dump_outputs -----------------------------------------------------------------------
# tools/dvo_dump_outputs + tools/dvo_outputs.py compare, the pair scripts/ci_arm.sh uses to compare
# the aarch64 build with the x86-64 one; here natively, AUTO against the reference family (fp32
# budget). Not in cross builds: the check script runs the host's Python and the binary directly.
if(NOT CMAKE_CROSSCOMPILING AND TARGET dvo_dump_outputs)
  add_test(NAME deploy.dump_outputs
           COMMAND bash ${DVO_ROOT}/tests/tools/check_dump_outputs.sh $<TARGET_FILE:dvo_dump_outputs> ${DVO_ROOT}
                   ${CMAKE_CURRENT_BINARY_DIR}/dump_outputs)
  set_tests_properties(deploy.dump_outputs PROPERTIES PASS_REGULAR_EXPRESSION "deploy.dump_outputs: PASS"
                       LABELS deploy TIMEOUT 300)
endif()

if(NOT TARGET dvo_static)
  message(STATUS "DVO_INSTALL=OFF: firmware.demo and deploy.consumer are not built")
  return()
endif()

# ---- firmware.demo -----------------------------------------------------------------------------
# Sanitizer builds (DVO_ALLOC_COUNTER=OFF) must not interpose malloc: the demo then runs uncounted.
set(FIRMWARE_COUNT_ALLOCATIONS ${DVO_ALLOC_COUNTER})
add_subdirectory(${DVO_ROOT}/examples/firmware ${CMAKE_CURRENT_BINARY_DIR}/firmware)
add_test(NAME firmware.demo COMMAND firmware_demo)
set_tests_properties(firmware.demo PROPERTIES PASS_REGULAR_EXPRESSION "firmware_demo: PASS"
                     FAIL_REGULAR_EXPRESSION "FAIL" LABELS "deploy;firmware" TIMEOUT 300)

# ---- deploy.consumer ---------------------------------------------------------------------------
# Instrumented builds (sanitizers, fuzzing) install instrumented libraries that a plain consumer
# cannot link: skip there.
if(DVO_SANITIZE OR DVO_FUZZ)
  return()
endif()
find_program(DVO_PKG_CONFIG pkg-config)
if(NOT DVO_PKG_CONFIG)
  message(STATUS "pkg-config not found: deploy.consumer is not run")
  return()
endif()
set(_consumer_args --build ${CMAKE_BINARY_DIR} --work ${CMAKE_CURRENT_BINARY_DIR}/consumer
    --root ${DVO_ROOT} --cc ${CMAKE_C_COMPILER} --nm ${CMAKE_NM} --generator ${CMAKE_GENERATOR})
if(CMAKE_CROSSCOMPILING)
  if(NOT CMAKE_CROSSCOMPILING_EMULATOR)
    message(STATUS "cross build without an emulator: deploy.consumer is not run")
    return()
  endif()
  list(JOIN CMAKE_CROSSCOMPILING_EMULATOR " " _consumer_emulator)
  list(APPEND _consumer_args --toolchain ${CMAKE_TOOLCHAIN_FILE} --emulator "${_consumer_emulator}")
  # A vendor sysroot (toolchains/aarch64-linux-gnu.cmake: DVO_SYSROOT): the consumers need it too,
  # or their toolchain falls back to the multiarch mode and finds another root's libraries.
  if(CMAKE_SYSROOT)
    list(APPEND _consumer_args --sysroot ${CMAKE_SYSROOT})
  endif()
endif()
add_test(NAME deploy.consumer COMMAND bash ${DVO_ROOT}/tests/consumer/run_consumer_test.sh ${_consumer_args})
set_tests_properties(deploy.consumer PROPERTIES PASS_REGULAR_EXPRESSION "deploy.consumer: PASS"
                     LABELS deploy TIMEOUT 600)
