# Tests of the kernel families (fp32 Linear, fp32 / fp16 convolutions; float ops) against naive double
# implementations and the reference family: tests/cpp/test_kernel_families.cc, test_float_ops.cc. Included by
# tests/CMakeLists.txt, after tests/dvo_add_test.cmake. The tests read the kernels' private headers
# (internal/impl.h: half conversion, the x86 AVX2 fallback driver) and are built with -O2 in every
# build type, as the kernels are.
dvo_add_test(test_kernel_families KERNEL_INTERNALS COMPILE_OPTIONS -O2 TEST_PREFIX families.
  SOURCES test_kernel_families.cc)
# The families' float ops (attention, LayerNorm, GELU) against the reference: test_float_ops.cc.
dvo_add_test(test_float_ops KERNEL_INTERNALS COMPILE_OPTIONS -O2 TEST_PREFIX families. SOURCES test_float_ops.cc)
