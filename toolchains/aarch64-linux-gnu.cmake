# Cross build for 64-bit Arm Linux (robots: Jetson, Raspberry Pi 4/5, i.MX 8, RK3588, Graviton).
# docs/DEPLOYMENT.md explains every knob; in short:
#
#   Debian 12 multiarch (the default, what CI runs: scripts/ci_arm.sh):
#     apt-get install g++-aarch64-linux-gnu qemu-user \
#                     libflatbuffers-dev:arm64 libcpuinfo0:arm64 libgtest-dev:arm64
#     cmake -S . -B build/aarch64 -G Ninja -DCMAKE_TOOLCHAIN_FILE=toolchains/aarch64-linux-gnu.cmake \
#           -DDVO_BUILD_TOOLS=OFF
#   A vendor sysroot (Jetson L4T rootfs, Yocto/Poky SDK target sysroot, a copied robot rootfs):
#     ... -DDVO_SYSROOT=/opt/l4t/rootfs              (or the environment variable DVO_SYSROOT,
#                                                     or CMAKE_SYSROOT directly)
#     ... -DDVO_CROSS_PREFIX=aarch64-poky-linux-      (compiler prefix; default aarch64-linux-gnu-)
#   Debian's aarch64-linux-gnu-g++ searches its own glibc 2.36 / GCC 12 libstdc++ before any
#   sysroot's, so its output asks for their symbol versions (libdvo.so: up to GLIBC_2.33 and
#   GLIBCXX_3.4.30); an older root wants the vendor's compiler (DVO_CROSS_PREFIX or
#   CMAKE_CXX_COMPILER).
#
# The host's flatc generates the schema header (programs are always searched on the host). Test
# binaries run under qemu-aarch64 (CMAKE_CROSSCOMPILING_EMULATOR), so ctest and
# gtest_discover_tests work unchanged; pick the emulated CPU with the environment variable
# QEMU_CPU at ctest time (QEMU_CPU=neoverse-n1 ctest ...) or bake one in with -DDVO_QEMU_CPU=...
# -DDVO_QEMU=OFF builds without an emulator (ctest then has one entry per test binary and cannot
# run them here).

set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)

# try_compile projects re-read this file without the command line's cache: forward our knobs.
list(APPEND CMAKE_TRY_COMPILE_PLATFORM_VARIABLES DVO_SYSROOT DVO_CROSS_PREFIX DVO_QEMU DVO_QEMU_CPU)

if(NOT DEFINED DVO_SYSROOT AND DEFINED ENV{DVO_SYSROOT})
  set(DVO_SYSROOT "$ENV{DVO_SYSROOT}")
endif()
if(NOT DVO_SYSROOT AND CMAKE_SYSROOT)
  set(DVO_SYSROOT "${CMAKE_SYSROOT}")
endif()
if(NOT DEFINED DVO_CROSS_PREFIX)
  set(DVO_CROSS_PREFIX aarch64-linux-gnu-)
endif()

# Compilers: the prefix's gcc/g++ unless the command line chose (-DCMAKE_CXX_COMPILER=...). CC and
# CXX from the environment are ignored on purpose: on a workstation they name the host compiler.
if(NOT CMAKE_C_COMPILER)
  set(CMAKE_C_COMPILER ${DVO_CROSS_PREFIX}gcc)
endif()
if(NOT CMAKE_CXX_COMPILER)
  set(CMAKE_CXX_COMPILER ${DVO_CROSS_PREFIX}g++)
endif()
# Host tools never come from the target's root.
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)

if(DVO_SYSROOT)
  # ---- vendor sysroot: the compiler, headers and libraries all come from it ------------------
  set(CMAKE_SYSROOT "${DVO_SYSROOT}")
  list(APPEND CMAKE_FIND_ROOT_PATH "${DVO_SYSROOT}")
  set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
  set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
  set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE ONLY)
  # Debian/Ubuntu-based roots (Jetson L4T) keep libraries in lib/aarch64-linux-gnu.
  if(EXISTS "${DVO_SYSROOT}/usr/lib/aarch64-linux-gnu")
    set(CMAKE_LIBRARY_ARCHITECTURE aarch64-linux-gnu)
  endif()
  set(_dvo_qemu_prefix "${DVO_SYSROOT}")
  set(_dvo_qemu_libs "")
else()
  # ---- Debian multiarch: the target's libraries live beside the host's -----------------------
  # /usr/lib/aarch64-linux-gnu (the :arm64 packages), headers in /usr/include (arch-independent
  # for flatbuffers and cpuinfo), the cross compiler's own libc/libstdc++ in /usr/aarch64-linux-gnu.
  # CMAKE_LIBRARY_ARCHITECTURE makes find_library / find_package look in lib/aarch64-linux-gnu
  # and never in the host's lib/x86_64-linux-gnu.
  set(CMAKE_LIBRARY_ARCHITECTURE aarch64-linux-gnu)
  # libcpuinfo-dev:arm64 cannot be installed next to libcpuinfo-dev:amd64 on Debian 12 (both ship
  # /usr/lib/cmake/cpuinfo/cpuinfo-targets-none.cmake with different contents, a packaging bug).
  # The runtime package libcpuinfo0:arm64 co-installs; the header is the same file for every
  # architecture, so link the versioned object directly when the dev symlink is missing.
  if(NOT DVO_CPUINFO AND NOT EXISTS /usr/lib/aarch64-linux-gnu/libcpuinfo.so
     AND EXISTS /usr/lib/aarch64-linux-gnu/libcpuinfo.so.0)
    set(DVO_CPUINFO /usr/lib/aarch64-linux-gnu/libcpuinfo.so.0 CACHE FILEPATH
        "libcpuinfo for the target (toolchains/aarch64-linux-gnu.cmake: Debian multiarch)")
  endif()
  set(_dvo_qemu_prefix /usr/aarch64-linux-gnu)
  # ld.so comes from the prefix: take libc from the same place (the cross compiler's libc6-arm64-cross)
  # so the loader and libc are one glibc build; other :arm64 libraries come from the multiarch dirs.
  set(_dvo_qemu_libs "-E;LD_LIBRARY_PATH=/usr/aarch64-linux-gnu/lib")
endif()

# ---- run the target's binaries under qemu-user -------------------------------------------------
if(NOT DEFINED DVO_QEMU)
  set(DVO_QEMU qemu-aarch64)
endif()
if(DVO_QEMU AND NOT DVO_QEMU STREQUAL "OFF")
  set(CMAKE_CROSSCOMPILING_EMULATOR "${DVO_QEMU};-L;${_dvo_qemu_prefix}")
  if(_dvo_qemu_libs)
    list(APPEND CMAKE_CROSSCOMPILING_EMULATOR ${_dvo_qemu_libs})
  endif()
  if(DVO_QEMU_CPU)
    list(APPEND CMAKE_CROSSCOMPILING_EMULATOR "-cpu;${DVO_QEMU_CPU}")
  endif()
endif()
