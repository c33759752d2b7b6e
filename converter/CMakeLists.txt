# dvo_pack: raw weights -> pack_linear's bytes for a kernel family; checks the converter's Python
# mirror of the packed int8/fp16 layouts (converter/dvo_packing.py, tests/python/test_quantize.py).
# Added by the top-level CMakeLists.txt after kernels/ (target dvo_kernels).
add_executable(dvo_pack dvo_pack.cc)
target_link_libraries(dvo_pack PRIVATE dvo_kernels)
target_compile_features(dvo_pack PRIVATE cxx_std_17)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(dvo_pack PRIVATE -Wall -Wextra)
endif()
