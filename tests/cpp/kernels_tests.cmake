# Tests of the reference kernels (kernels/reference/): one source per op family, each against naive
# double-precision implementations (shared helpers: ref_kernels_util.h). Included by
# tests/CMakeLists.txt, after tests/dvo_add_test.cmake.
dvo_add_test(test_reference_kernels TEST_PREFIX kernels.
  SOURCES test_ref_attention.cc test_ref_conv.cc test_ref_depth.cc test_ref_gemm.cc test_ref_norm_elementwise.cc
          test_ref_patchify.cc test_ref_pos_embed.cc test_ref_resize.cc test_ref_rope.cc)
