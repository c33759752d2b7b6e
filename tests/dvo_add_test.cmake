# dvo_add_test(): the one way a C++ (GoogleTest) test binary is built and registered with ctest.
# Included once, first, by tests/CMakeLists.txt (DVO_ROOT, DVO_GEN_DIR, DVO_FLATBUFFERS_INCLUDE,
# DVO_ALLOC_COUNTER, DVO_SANITIZE from the top level; targets dvo and dvo_kernels).
#
#   dvo_add_test(<binary>
#     SOURCES <file>...          under tests/cpp/ (relative names) or absolute paths
#     [ALLOC_COUNTER]            count heap allocations (tests/cpp/alloc_counter.h): see below
#     [ALLOC_FAULTS]             ALLOC_COUNTER, and make allocations fail on request: see below
#     [KERNEL_INTERNALS]         the kernels' private headers too (kernels/: internal/impl.h, ...)
#     [COMPILE_OPTIONS <opt>...] after -Wall -Wextra
#     [TEST_PREFIX <prefix>]     before every ctest name (kernels., families., quant.)
#     [LABELS <label>] [ENVIRONMENT <VAR=value>] [TIMEOUT <seconds>])  ctest properties
#
# Every binary: C++17; -Wall -Wextra with GCC / Clang; include dirs runtime/src, the generated
# schema reader (DVO_GEN_DIR), the flatbuffers headers and tests/cpp; linked with dvo, dvo_kernels,
# Threads and GTest::gtest_main; DVO_GOLDEN_DIR (tests/golden) and DVO_FUZZ_MODELS_DIR
# (tests/fuzz/models) defined. Its tests are listed when ctest runs (gtest_discover_tests,
# PRE_TEST), through CMAKE_CROSSCOMPILING_EMULATOR in a cross build; a cross build without an
# emulator cannot run the binary to list them, so there it is one ctest entry named <binary>.
#
# ALLOC_COUNTER: by default the binary interposes malloc to count allocations
# (tests/cpp/alloc_counter.cc). Sanitizer builds (DVO_ALLOC_COUNTER=OFF, scripts/ci_sanitizers.sh)
# must not fight the sanitizer's allocator: they count through its allocator hooks instead
# (tests/cpp/alloc_counter_sanitizer.cc).
#
# ALLOC_FAULTS: injected allocation failures and live-block counts (alloc_counter.h). Plain builds
# have them in alloc_counter.cc; sanitizer builds add tests/cpp/alloc_faults_sanitizer.cc, which
# under ASan replaces malloc and operator new over ASan's own (so only binaries that ask for it
# give up ASan's new/malloc mismatch check) and under TSan reports them unavailable.
find_package(GTest REQUIRED)
include(GoogleTest)
find_package(Threads REQUIRED)

if(NOT DVO_ALLOC_COUNTER AND NOT DVO_SANITIZE)
  message(FATAL_ERROR "DVO_ALLOC_COUNTER=OFF counts allocations through a sanitizer's hooks: set DVO_SANITIZE")
endif()

function(dvo_add_test name)
  cmake_parse_arguments(PARSE_ARGV 1 ARG "ALLOC_COUNTER;ALLOC_FAULTS;KERNEL_INTERNALS" "TEST_PREFIX;LABELS;ENVIRONMENT;TIMEOUT"
                        "SOURCES;COMPILE_OPTIONS")
  if(ARG_UNPARSED_ARGUMENTS OR NOT ARG_SOURCES)
    message(FATAL_ERROR "dvo_add_test(${name}): SOURCES needed; unknown arguments: ${ARG_UNPARSED_ARGUMENTS}")
  endif()
  if(ARG_ALLOC_COUNTER OR ARG_ALLOC_FAULTS)
    if(DVO_ALLOC_COUNTER)
      list(APPEND ARG_SOURCES alloc_counter.cc)
    else()
      list(APPEND ARG_SOURCES alloc_counter_sanitizer.cc)
      if(ARG_ALLOC_FAULTS)
        list(APPEND ARG_SOURCES alloc_faults_sanitizer.cc)
      endif()
    endif()
  endif()
  list(TRANSFORM ARG_SOURCES PREPEND ${DVO_ROOT}/tests/cpp/ REGEX "^[^/]")

  add_executable(${name} ${ARG_SOURCES})
  target_include_directories(${name} PRIVATE ${DVO_ROOT}/runtime/src ${DVO_GEN_DIR} ${DVO_FLATBUFFERS_INCLUDE}
                                             ${DVO_ROOT}/tests/cpp)
  if(ARG_KERNEL_INTERNALS)
    target_include_directories(${name} PRIVATE ${DVO_ROOT}/kernels)
  endif()
  target_link_libraries(${name} PRIVATE dvo dvo_kernels Threads::Threads GTest::gtest_main)
  target_compile_features(${name} PRIVATE cxx_std_17)
  target_compile_definitions(${name} PRIVATE DVO_GOLDEN_DIR="${DVO_ROOT}/tests/golden"
                                             DVO_FUZZ_MODELS_DIR="${DVO_ROOT}/tests/fuzz/models")
  if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
    target_compile_options(${name} PRIVATE -Wall -Wextra ${ARG_COMPILE_OPTIONS})
  elseif(ARG_COMPILE_OPTIONS)
    target_compile_options(${name} PRIVATE ${ARG_COMPILE_OPTIONS})
  endif()

  set(properties)
  foreach(property LABELS ENVIRONMENT TIMEOUT)
    if(DEFINED ARG_${property})
      list(APPEND properties ${property} ${ARG_${property}})
    endif()
  endforeach()
  if(CMAKE_CROSSCOMPILING AND NOT CMAKE_CROSSCOMPILING_EMULATOR)
    add_test(NAME ${name} COMMAND ${name})
    if(properties)
      set_tests_properties(${name} PROPERTIES ${properties})
    endif()
  else()
    set(discover DISCOVERY_TIMEOUT 60 DISCOVERY_MODE PRE_TEST)
    if(DEFINED ARG_TEST_PREFIX)
      list(APPEND discover TEST_PREFIX ${ARG_TEST_PREFIX})
    endif()
    if(properties)
      list(APPEND discover PROPERTIES ${properties})
    endif()
    gtest_discover_tests(${name} ${discover})
  endif()
endfunction()
