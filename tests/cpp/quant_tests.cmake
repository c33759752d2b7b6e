# int8 / fp16 kernel tests and the int8/fp16 accuracy budgets (docs/QUANTIZATION.md). Included by
# tests/CMakeLists.txt, after tests/dvo_add_test.cmake.

# Every int8 / fp16 Linear family and every int8 convolution that runs here against the reference.
dvo_add_test(test_int8_fp16_kernels KERNEL_INTERNALS TEST_PREFIX quant. SOURCES test_int8_fp16_kernels.cc
             test_int8_conv.cc)
