# Kernels: the portable reference of every op (kernels/reference/), the kernel families of
# linear.h (kernels/x86/, kernels/arm/), the family table and run-time dispatch (dispatch.cc) and
# the packed layouts (layout.cc). Added by the top-level CMakeLists.txt. docs/KERNELS.md.
cmake_minimum_required(VERSION 3.16)

find_library(DVO_CPUINFO cpuinfo REQUIRED)
find_path(DVO_CPUINFO_INCLUDE cpuinfo.h REQUIRED)

add_library(dvo_kernels STATIC
  dispatch.cc
  layout.cc
  reference/attention.cc
  reference/conv.cc
  reference/depth.cc
  reference/gemm.cc
  reference/linear_ref.cc
  reference/norm_elementwise.cc
  reference/patchify.cc
  reference/pos_embed.cc
  reference/quant.cc
  reference/resize.cc
  reference/rope.cc
  reference/pose_refine.cc
  reference/selfcheck.cc
)

set(DVO_ARCH_X86 OFF)
set(DVO_ARCH_ARM64 OFF)
if(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64|amd64")
  set(DVO_ARCH_X86 ON)
elseif(CMAKE_SYSTEM_PROCESSOR MATCHES "aarch64|arm64|ARM64")
  set(DVO_ARCH_ARM64 ON)
endif()

# Each family's files are compiled for its ISA only; the dispatcher picks them at run time from
# the CPU's features, so the library still runs on a CPU without them.
if(DVO_ARCH_X86)
  set(DVO_X86_AVX2_SOURCES x86/avx2_float_ops.cc x86/avx2_pose_refine.cc x86/avx2_f32.cc x86/avx2_f16.cc x86/avx2_s8.cc x86/avx2_conv.cc)
  set(DVO_X86_VNNI_SOURCES x86/vnni_float_ops.cc x86/vnni_f32.cc x86/vnni_f16.cc x86/vnni_s8.cc x86/vnni_conv.cc)
  target_sources(dvo_kernels PRIVATE ${DVO_X86_AVX2_SOURCES} ${DVO_X86_VNNI_SOURCES})
  set_source_files_properties(${DVO_X86_AVX2_SOURCES} PROPERTIES COMPILE_OPTIONS "-mavx2;-mfma;-mf16c")
  set_source_files_properties(${DVO_X86_VNNI_SOURCES} PROPERTIES COMPILE_OPTIONS
    "-mavx2;-mfma;-mf16c;-mavx512f;-mavx512bw;-mavx512vl;-mavx512dq;-mavx512vnni;-mavxvnni")
endif()
if(DVO_ARCH_ARM64)
  set(DVO_ARM_NEON_SOURCES arm/neon_float_ops.cc arm/neon_pose_refine.cc arm/neon_f32.cc arm/neon_f16.cc arm/neon_s8.cc arm/neon_conv.cc)
  set(DVO_ARM_DOT_SOURCES arm/dotprod_f16.cc arm/dotprod_s8.cc arm/dotprod_conv.cc)
  set(DVO_ARM_I8MM_SOURCES arm/i8mm_s8.cc)
  target_sources(dvo_kernels PRIVATE ${DVO_ARM_NEON_SOURCES} ${DVO_ARM_DOT_SOURCES} ${DVO_ARM_I8MM_SOURCES})
  set_source_files_properties(${DVO_ARM_DOT_SOURCES} PROPERTIES COMPILE_OPTIONS "-march=armv8.2-a+dotprod+fp16")
  set_source_files_properties(${DVO_ARM_I8MM_SOURCES} PROPERTIES COMPILE_OPTIONS "-march=armv8.2-a+dotprod+fp16+i8mm")
  # The int8 GEMM tiles without GCC's pre-allocation scheduling: hoisting every weight load of a
  # turn above the multiplies needs more than 32 vector registers (dot_tile spills). Per 1024
  # multiply-adds (bench/arm/mca_loop.py): sdot 176 -> 135 cycles on the A55 model, 40 -> 37 on
  # the A57 model; smmla 60 -> 28 on the A55, 18 -> 16 on the N2. The fp16 and conv tiles are
  # faster with it, so they keep it.
  set_property(SOURCE arm/dotprod_s8.cc arm/i8mm_s8.cc APPEND PROPERTY COMPILE_OPTIONS -fno-schedule-insns)
endif()

target_include_directories(dvo_kernels PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                                       PRIVATE ${CMAKE_CURRENT_SOURCE_DIR} ${DVO_CPUINFO_INCLUDE})
target_link_libraries(dvo_kernels PRIVATE ${DVO_CPUINFO})
target_compile_features(dvo_kernels PUBLIC cxx_std_17)
set_target_properties(dvo_kernels PROPERTIES POSITION_INDEPENDENT_CODE ON)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  # -O2 even in Debug builds: the reference kernels run whole test models in CI.
  # -ffp-contract=off: no compiler-chosen FMA contraction, so one output element is computed by the
  # same float operations in every code path (threading invariance, reproducible ground truth).
  target_compile_options(dvo_kernels PRIVATE -O2 -Wall -Wextra -ffp-contract=off)
endif()
