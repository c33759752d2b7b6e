# libdvo_pack: the runtime's weight packing for the converter (converter/dvo_packing.py loads it
# with ctypes to write and read pre-packed files). Added by the top-level CMakeLists.txt after
# kernels/ (target dvo_kernels).
add_library(dvo_pack SHARED dvo_pack.cc)
target_link_libraries(dvo_pack PRIVATE dvo_kernels)
target_compile_features(dvo_pack PRIVATE cxx_std_17)
set_target_properties(dvo_pack PROPERTIES CXX_VISIBILITY_PRESET hidden)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(dvo_pack PRIVATE -Wall -Wextra)
endif()
