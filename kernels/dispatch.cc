// Family names, CPU detection and the per-(family, type) dispatch of linear.h.
#include <cpuinfo.h>

#include <cstring>
#include <initializer_list>

#include "dvo/kernels/cpu.h"
#include "dvo/kernels/float_ops.h"
#include "dvo/kernels/linear.h"
#include "internal/impl.h"

#if defined(__x86_64__) || defined(__i386__)
#include <cpuid.h>
#endif

namespace dvo::kernels {
namespace {

constexpr const char* kNames[kNumFamilies] = {"reference", "x86_avx2", "x86_vnni", "arm_neon", "arm_dotprod"};

CpuFeatures detect() {
  CpuFeatures f;
  if (!cpuinfo_initialize()) return f;
#if defined(__x86_64__) || defined(__i386__)
  f.avx2 = cpuinfo_has_x86_avx2();
  f.fma = cpuinfo_has_x86_fma3();
  f.f16c = cpuinfo_has_x86_f16c();
  f.avx512f = cpuinfo_has_x86_avx512f();
  f.avx512bw = cpuinfo_has_x86_avx512bw();
  f.avx512vl = cpuinfo_has_x86_avx512vl();
  f.avx512vnni = cpuinfo_has_x86_avx512vnni();
  unsigned eax = 0, ebx = 0, ecx = 0, edx = 0;
  // CPUID.(EAX=7, ECX=1):EAX bit 4 = AVX-VNNI (VEX-encoded vpdpbusd on 256-bit registers);
  // usable only when the OS saves AVX state, which avx2 being reported already implies.
  if (__get_cpuid_count(7, 1, &eax, &ebx, &ecx, &edx)) f.avxvnni = f.avx2 && (eax & (1u << 4));
#endif
#if defined(__aarch64__) || defined(__arm__)
  f.neon = cpuinfo_has_arm_neon();
  f.dotprod = cpuinfo_has_arm_neon_dot();
  f.fp16_arith = cpuinfo_has_arm_neon_fp16_arith();
#endif
  return f;
}

bool cpu_can_run(Family fam) {
  const CpuFeatures& c = cpu_features();
  switch (fam) {
    case Family::kReference: return true;
    case Family::kX86Avx2: return c.avx2 && c.fma && c.f16c;
    case Family::kX86Vnni:
      return c.f16c && ((c.avx512f && c.avx512bw && c.avx512vl && c.avx512vnni) || (c.avxvnni && c.fma));
    case Family::kArmNeon: return c.neon;
    case Family::kArmDotprod: return c.neon && c.dotprod;
  }
  return false;
}

const detail::LinearImpl* linear_impl(Family f, WeightType t) {
  switch (f) {
    case Family::kReference: return detail::reference_linear(t);
    case Family::kX86Avx2: return detail::x86_avx2_linear(t);
    case Family::kX86Vnni: return detail::x86_vnni_linear(t);
    case Family::kArmNeon: return detail::arm_neon_linear(t);
    case Family::kArmDotprod: return detail::arm_dotprod_linear(t);
  }
  return nullptr;
}

const detail::ConvImpl* conv_impl(Family f, WeightType t) {
  switch (f) {
    case Family::kReference: return detail::reference_conv(t);
    case Family::kX86Avx2: return detail::x86_avx2_conv(t);
    case Family::kX86Vnni: return detail::x86_vnni_conv(t);
    case Family::kArmNeon: return detail::arm_neon_conv(t);
    case Family::kArmDotprod: return detail::arm_dotprod_conv(t);
  }
  return nullptr;
}

// A family a layer asks for but whose table is missing falls back to the reference table of the
// same type: every family must give reference-equivalent results, so this is correct, only slower.
const detail::LinearImpl* linear_or_reference(Family f, WeightType t) {
  const detail::LinearImpl* impl = linear_impl(f, t);
  return impl ? impl : detail::reference_linear(t);
}

const detail::ConvImpl* conv_or_reference(Family f, WeightType t) {
  const detail::ConvImpl* impl = conv_impl(f, t);
  return impl ? impl : detail::reference_conv(t);
}

// The reference needs one row of scores per call.
std::size_t reference_attention_scratch_floats(int n_keys, int) { return std::size_t(n_keys > 0 ? n_keys : 0); }

const FloatOps kReferenceFloatOps = {"reference", ref::attention_f32, reference_attention_scratch_floats,
                                     ref::layer_norm_f32, ref::gelu_f32, ref::pose_refine_rows};

}  // namespace

const FloatOps& float_ops(Family f) {
  const FloatOps* table = nullptr;
  switch (f) {
    case Family::kReference: break;
    case Family::kX86Avx2: table = cpu_can_run(f) ? detail::x86_avx2_float_ops() : nullptr; break;
    case Family::kX86Vnni:  // AVX-512 attention where there is AVX-512F, else (AVX-VNNI only) AVX2's
      if (cpu_can_run(f)) table = cpu_features().avx512f ? detail::x86_vnni_float_ops() : detail::x86_avx2_float_ops();
      break;
    case Family::kArmNeon:
    case Family::kArmDotprod: table = cpu_can_run(Family::kArmNeon) ? detail::arm_neon_float_ops() : nullptr; break;
  }
  return table ? *table : kReferenceFloatOps;
}

const CpuFeatures& cpu_features() {
  static const CpuFeatures f = detect();
  return f;
}

const char* family_name(Family f) {
  const int i = static_cast<int>(f);
  return i >= 0 && i < kNumFamilies ? kNames[i] : "unknown";
}

bool parse_family(const char* name, Family* out) {
  if (!name) return false;
  for (int i = 0; i < kNumFamilies; ++i) {
    if (std::strcmp(name, kNames[i]) == 0) {
      *out = static_cast<Family>(i);
      return true;
    }
  }
  return false;
}

bool family_runs_here(Family f) {
  // A family counts as present when at least its fp32 Linear kernels are in this build.
  return cpu_can_run(f) && linear_impl(f, WeightType::kF32) != nullptr;
}

Family best_family() {
  for (Family f : {Family::kX86Vnni, Family::kX86Avx2, Family::kArmDotprod, Family::kArmNeon})
    if (family_runs_here(f)) return f;
  return Family::kReference;
}

std::size_t packed_linear_bytes(Family f, WeightType t, int n, int k) {
  return linear_or_reference(f, t)->packed_bytes(n, k);
}

void pack_linear(Family f, WeightType t, const void* weights, const float* scales, const float* bias, int n, int k,
                 void* out, PackedLinear* result) {
  const detail::LinearImpl* impl = linear_impl(f, t);
  if (!impl) f = Family::kReference;
  linear_or_reference(f, t)->pack(weights, scales, bias, n, k, out, result);
  result->family = f;
  result->type = t;
  result->n = n;
  result->k = k;
}

bool view_packed_linear(Family f, WeightType t, const void* packed, const float* bias, int n, int k,
                        PackedLinear* result) {
  const detail::LinearImpl* impl = linear_impl(f, t);
  if (!impl || !impl->view) return false;
  impl->view(packed, bias, n, k, result);
  result->family = f;
  result->type = t;
  result->n = n;
  result->k = k;
  return true;
}

std::size_t linear_scratch_bytes(const PackedLinear& w, int rows) {
  return linear_or_reference(w.family, w.type)->scratch_bytes(w, rows);
}

void linear_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
                int m_begin, int m_end, void* scratch) {
  linear_or_reference(w.family, w.type)->run(w, a, lda, c, ldc, alpha, accumulate, m_begin, m_end, scratch);
}

std::size_t packed_conv_bytes(Family f, WeightType t, int out_c, int kernel, int in_c) {
  return conv_or_reference(f, t)->packed_bytes(out_c, kernel, in_c);
}

void pack_conv(Family f, WeightType t, const void* weights_ohwi, const float* bias, int out_c, int kernel, int in_c,
               void* out, PackedConv* result) {
  if (!conv_impl(f, t)) f = Family::kReference;
  conv_or_reference(f, t)->pack(weights_ohwi, bias, out_c, kernel, in_c, out, result);
  result->family = f;
  result->type = t;
  result->out_c = out_c;
  result->kernel = kernel;
  result->in_c = in_c;
}

std::size_t conv_scratch_bytes(const PackedConv& w, int in_w) {
  return conv_or_reference(w.family, w.type)->scratch_bytes(w, in_w);
}

void conv2d_run(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void* scratch) {
  conv_or_reference(w.family, w.type)->run(w, io, oy_begin, oy_end, scratch);
}

}  // namespace dvo::kernels
