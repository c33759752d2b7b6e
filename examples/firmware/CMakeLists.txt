# The firmware-style demo (firmware_demo.c; docs/DEPLOYMENT.md). Two ways in:
#   - from the runtime's own build: tests/firmware_tests.cmake adds this directory and links the
#     in-tree dvo_static (test firmware.demo);
#   - standalone, against an installed runtime (what a product's firmware build looks like):
#       cmake -S examples/firmware -B build/fw -DCMAKE_PREFIX_PATH=<install prefix>
#             [-DCMAKE_TOOLCHAIN_FILE=toolchains/aarch64-linux-gnu.cmake]
# Inputs (defaults: the repository's tests/golden): FIRMWARE_MODEL, FIRMWARE_FRAMES (three RGB8
# frames at the model's resolution), FIRMWARE_EXPECTED (their outputs). FIRMWARE_ARENA_BYTES
# sizes the static arena; FIRMWARE_COUNT_ALLOCATIONS (glibc only) counts heap allocations.
cmake_minimum_required(VERSION 3.16)
project(dvo_firmware_demo C)

if(TARGET dvo_static)
  set(_fw_dvo dvo_static)          # inside the runtime's build
else()
  find_package(dvo 0.3 REQUIRED)
  set(_fw_dvo dvo::dvo_static)     # installed: libdvo.a
endif()

get_filename_component(_fw_golden ${CMAKE_CURRENT_SOURCE_DIR}/../../tests/golden ABSOLUTE)
set(FIRMWARE_MODEL ${_fw_golden}/dvo_dpt_ad-rope/model.dvo CACHE FILEPATH "the .dvo model linked into the image")
set(FIRMWARE_EXPECTED ${_fw_golden}/dvo_dpt_ad-rope/expected.bin CACHE FILEPATH "expected outputs of the frames")
set(FIRMWARE_FRAMES ${_fw_golden}/frames/frame_000.rgb ${_fw_golden}/frames/frame_001.rgb
    ${_fw_golden}/frames/frame_002.rgb CACHE STRING "three RGB8 frames replayed as the camera")
# The golden models need about 0.4 MiB (dvo_session_arena_size, printed at start-up); the demo
# refuses to start when the buffer is smaller than what the model needs.
set(FIRMWARE_ARENA_BYTES 1048576 CACHE STRING "bytes of the static arena")
option(FIRMWARE_COUNT_ALLOCATIONS "Count heap allocations (interposes malloc; glibc, not with sanitizers)" ON)

list(GET FIRMWARE_FRAMES 0 _fw_f0)
list(GET FIRMWARE_FRAMES 1 _fw_f1)
list(GET FIRMWARE_FRAMES 2 _fw_f2)

add_executable(firmware_demo firmware_demo.c firmware_blobs.c)
target_include_directories(firmware_demo PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(firmware_demo PRIVATE ${_fw_dvo} m)
set_target_properties(firmware_demo PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
target_compile_options(firmware_demo PRIVATE -Wall -Wextra)
target_compile_definitions(firmware_demo PRIVATE FIRMWARE_ARENA_BYTES=${FIRMWARE_ARENA_BYTES}u)
if(FIRMWARE_COUNT_ALLOCATIONS)
  target_sources(firmware_demo PRIVATE alloc_count.c)
  target_compile_definitions(firmware_demo PRIVATE FIRMWARE_COUNT_ALLOCATIONS)
endif()
set_source_files_properties(firmware_blobs.c PROPERTIES
  COMPILE_DEFINITIONS "FIRMWARE_MODEL_FILE=\"${FIRMWARE_MODEL}\";FIRMWARE_FRAME0_FILE=\"${_fw_f0}\";FIRMWARE_FRAME1_FILE=\"${_fw_f1}\";FIRMWARE_FRAME2_FILE=\"${_fw_f2}\";FIRMWARE_EXPECTED_FILE=\"${FIRMWARE_EXPECTED}\""
  OBJECT_DEPENDS "${FIRMWARE_MODEL};${_fw_f0};${_fw_f1};${_fw_f2};${FIRMWARE_EXPECTED}")
