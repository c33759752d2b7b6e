// The shared int8 activation quantisation and the half-precision conversions (internal/impl.h).
#include <cmath>
#include <cstring>

#include "internal/impl.h"

namespace dvo::kernels::detail {

float quantize_row_s8(const float* a, int k, float static_scale, int8_t* q) {
  float scale, inv;
  if (static_scale > 0.0f) {
    scale = static_scale;
    inv = 1.0f / static_scale;
  } else {
    float amax = 0.0f;
    for (int i = 0; i < k; ++i) amax = std::fmax(amax, std::fabs(a[i]));
    scale = amax > 0.0f ? amax / 127.0f : 1.0f;
    inv = amax > 0.0f ? 127.0f / amax : 1.0f;
  }
  for (int i = 0; i < k; ++i) {
    float v = std::nearbyint(a[i] * inv);
    v = std::fmin(127.0f, std::fmax(-127.0f, v));
    q[i] = static_cast<int8_t>(v);
  }
  return scale;
}

}  // namespace dvo::kernels::detail

namespace dvo::kernels {

float conv_input_absmax(const float* in, std::size_t begin, std::size_t end, bool relu) {
  float amax = 0.0f;
  for (std::size_t i = begin; i < end; ++i) amax = std::fmax(amax, relu ? std::fmax(in[i], 0.0f) : std::fabs(in[i]));
  return amax;
}

InputScale dynamic_input_scale(float amax) {
  InputScale s;
  if (amax > 0.0f) {
    s.scale = amax / 127.0f;
    s.inv = 127.0f / amax;
  }
  return s;
}

void quantize_conv_input(const float* in, std::size_t begin, std::size_t end, int in_c, int in_c_pad, float inv,
                         bool relu, int8_t* q) {
  for (std::size_t p = begin; p < end; ++p) {
    const float* x = in + p * std::size_t(in_c);
    int8_t* o = q + p * std::size_t(in_c_pad);
    for (int c = 0; c < in_c; ++c) {
      const float v = relu ? std::fmax(x[c], 0.0f) : x[c];
      o[c] = static_cast<int8_t>(std::fmin(127.0f, std::fmax(-127.0f, std::nearbyint(v * inv))));
    }
    for (int c = in_c; c < in_c_pad; ++c) o[c] = 0;
  }
}

}  // namespace dvo::kernels

namespace dvo::kernels::detail {

float half_to_float(uint16_t h) {
  const uint32_t sign = uint32_t(h & 0x8000u) << 16;
  const uint32_t exp = (h >> 10) & 0x1Fu;
  uint32_t mant = h & 0x3FFu;
  uint32_t bits;
  if (exp == 0) {
    if (mant == 0) {
      bits = sign;
    } else {  // subnormal half: normalise
      int e = -1;
      do {
        ++e;
        mant <<= 1;
      } while ((mant & 0x400u) == 0);
      bits = sign | uint32_t(127 - 15 - e) << 23 | (mant & 0x3FFu) << 13;
    }
  } else if (exp == 0x1F) {
    bits = sign | 0x7F800000u | mant << 13;
  } else {
    bits = sign | (exp + 127 - 15) << 23 | mant << 13;
  }
  float f;
  std::memcpy(&f, &bits, sizeof(f));
  return f;
}

uint16_t float_to_half(float f) {
  uint32_t x;
  std::memcpy(&x, &f, sizeof(x));
  const uint32_t sign = (x >> 16) & 0x8000u;
  const uint32_t abs = x & 0x7FFFFFFFu;
  if (abs >= 0x7F800000u) return uint16_t(sign | 0x7C00u | (abs > 0x7F800000u ? 0x200u : 0));  // inf / nan
  if (abs >= 0x477FF000u) return uint16_t(sign | 0x7C00u);  // rounds past the largest half
  if (abs < 0x38800000u) {                                   // subnormal or zero in half
    const float scaled = std::fabs(f) * 16777216.0f;         // 2^24: one half subnormal ulp = 1
    return uint16_t(sign | uint32_t(std::nearbyint(scaled)));
  }
  // Normal: drop 13 mantissa bits with round-to-nearest-even.
  const uint32_t rounded = abs + 0xFFFu + ((abs >> 13) & 1u);
  return uint16_t(sign | ((rounded - 0x38000000u) >> 13));
}

}  // namespace dvo::kernels::detail
