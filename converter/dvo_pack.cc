// libdvo_pack: the runtime's own weight packing (kernels/internal/layouts.h) behind a small C ABI,
// so the converter writes pre-packed files with the exact bytes the runtime reads in place, and
// reads them back, without a second copy of the layouts (converter/dvo_packing.py loads it with
// ctypes). Any family's layout packs on any build machine: an x86-64 host pre-packs files for
// arm_dotprod.
//
//   type: 0 fp32, 1 fp16 (half bits), 2 int8 (with per-row scales), as kernels::WeightType.
//   family: kernels::Family (= the schema's Packing enum).
// Linear layers are [n][k] row-major; convolutions are OHWI [out_c][kernel][kernel][in_c].
// Every function returns 0 (or a byte count) on success and -1 / 0 for arguments out of range.
#include <cstddef>
#include <cstdint>

#include "dvo/kernels/linear.h"

namespace {

using dvo::kernels::Family;
using dvo::kernels::WeightType;

bool valid(int family, int type, int n, int k) {
  return family >= 0 && family < dvo::kernels::kNumFamilies && type >= 0 && type < dvo::kernels::kNumWeightTypes &&
         n > 0 && k >= 0;
}

bool valid_conv(int family, int type, int out_c, int kernel, int in_c) {
  return valid(family, type, out_c, 0) && kernel > 0 && kernel <= 64 && in_c > 0 && in_c <= (1 << 20);
}

}  // namespace

extern "C" {

__attribute__((visibility("default"))) int dvo_pack_num_families(void) { return dvo::kernels::kNumFamilies; }

__attribute__((visibility("default"))) const char* dvo_pack_family_name(int family) {
  if (family < 0 || family >= dvo::kernels::kNumFamilies) return nullptr;
  return dvo::kernels::family_name(static_cast<Family>(family));
}

// The family a runtime on this machine chooses by default (the fastest that runs here).
__attribute__((visibility("default"))) int dvo_pack_family_here(void) {
  return static_cast<int>(dvo::kernels::best_family());
}

// Bytes of the layer [n][k] of `type` pre-packed for `family` in a model file; 0 when out of range.
__attribute__((visibility("default"))) size_t dvo_pack_bytes(int family, int type, int n, int k) {
  if (!valid(family, type, n, k)) return 0;
  return dvo::kernels::file_linear_bytes(static_cast<Family>(family), static_cast<WeightType>(type), n, k);
}

// Packs row-major weights [n][k] (and for int8 the scales [n]) into `out` of `out_bytes`.
__attribute__((visibility("default"))) int dvo_pack(int family, int type, const void* weights, const float* scales,
                                                    int n, int k, void* out, size_t out_bytes) {
  if (!valid(family, type, n, k) || !weights || !out || (type == 2 && !scales)) return -1;
  if (out_bytes != dvo_pack_bytes(family, type, n, k)) return -1;
  dvo::kernels::file_pack_linear(static_cast<Family>(family), static_cast<WeightType>(type), weights, scales, n, k,
                                 out);
  return 0;
}

// The inverse: weights [n][k] and, for int8 and non-null `scales`, the scales [n].
__attribute__((visibility("default"))) int dvo_unpack(int family, int type, const void* packed, size_t packed_bytes,
                                                      int n, int k, void* weights, float* scales) {
  if (!valid(family, type, n, k) || !packed || !weights) return -1;
  if (packed_bytes != dvo_pack_bytes(family, type, n, k)) return -1;
  dvo::kernels::unpack_linear(static_cast<Family>(family), static_cast<WeightType>(type), packed, n, k, weights,
                              scales);
  return 0;
}

// Bytes of the convolution pre-packed for `family`; 0 when out of range or when the family reads
// convolutions of `type` in the reference layout (the file then stores them plain).
__attribute__((visibility("default"))) size_t dvo_pack_conv_bytes(int family, int type, int out_c, int kernel,
                                                                  int in_c) {
  if (!valid_conv(family, type, out_c, kernel, in_c)) return 0;
  return dvo::kernels::file_conv_bytes(static_cast<Family>(family), static_cast<WeightType>(type), out_c, kernel, in_c);
}

__attribute__((visibility("default"))) int dvo_pack_conv(int family, int type, const void* weights,
                                                         const float* scales, int out_c, int kernel, int in_c,
                                                         void* out, size_t out_bytes) {
  if (!valid_conv(family, type, out_c, kernel, in_c) || !weights || !out || (type == 2 && !scales)) return -1;
  const size_t want = dvo_pack_conv_bytes(family, type, out_c, kernel, in_c);
  if (want == 0 || out_bytes != want) return -1;
  dvo::kernels::file_pack_conv(static_cast<Family>(family), static_cast<WeightType>(type), weights, scales, out_c,
                               kernel, in_c, out);
  return 0;
}

__attribute__((visibility("default"))) int dvo_unpack_conv(int family, int type, const void* packed,
                                                           size_t packed_bytes, int out_c, int kernel, int in_c,
                                                           void* weights, float* scales) {
  if (!valid_conv(family, type, out_c, kernel, in_c) || !packed || !weights) return -1;
  const size_t want = dvo_pack_conv_bytes(family, type, out_c, kernel, in_c);
  if (want == 0 || packed_bytes != want) return -1;
  dvo::kernels::unpack_conv(static_cast<Family>(family), static_cast<WeightType>(type), packed, out_c, kernel, in_c,
                            weights, scales);
  return 0;
}

}  // extern "C"
