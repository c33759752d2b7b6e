// The kernel families: one table (kFamilies below) says, per family, its name, which CPUs can run
// it, its kernels per weight type and its float ops. Everything else here reads that table:
// the family names, CPU detection, the choice of the best family, and packing (the kernel a
// layer runs is resolved once, when it is packed or viewed, and stored in the packed layer).
// Adding a family means one row here, its tables in its own files (internal/impl.h), and its
// enumerator in linear.h, dvo.h and the schema (static_asserts in runtime/src/family_enums.h).
#include <cpuinfo.h>

#include <cstring>

#include "dvo/kernels/cpu.h"
#include "dvo/kernels/float_ops.h"
#include "dvo/kernels/linear.h"
#include "internal/impl.h"

#if defined(__x86_64__) || defined(__i386__)
#include <cpuid.h>
#endif
#if defined(__aarch64__) && defined(__linux__)
#include <sys/auxv.h>
#endif

// A table that exists only in builds for one architecture (kernels/CMakeLists.txt compiles the
// family files of the target's architecture only).
#if defined(__x86_64__)
#define DVO_X86_ONLY(table) &(table)
#else
#define DVO_X86_ONLY(table) nullptr
#endif
#if defined(__aarch64__)
#define DVO_ARM64_ONLY(table) &(table)
#else
#define DVO_ARM64_ONLY(table) nullptr
#endif

namespace dvo::kernels {
namespace {

using detail::ConvImpl;
using detail::LinearImpl;
using detail::PanelLayout;
using namespace detail;  // the layouts and tables of internal/impl.h

// One weight type of a family: the layout its kernels read (an architecture-independent fact, so
// the converter can pack for any family anywhere) and the kernels, when this build has them.
struct LinearEntry {
  PanelLayout layout;
  const LinearImpl* impl;
};
struct ConvEntry {
  PanelLayout layout;  // over [out_c][kernel * kernel * in_c_pad]; kNoLayout: the reference's
  const ConvImpl* impl;
  int channel_multiple = 1;  // in_c_pad = in_c rounded up to it (int8: the kernel's k group)
  bool quantizes_input = false;  // int8: the kernel quantises its float input itself (PackedConv)
};

struct FamilyEntry {
  Family family;
  const char* name;
  int preference;  // best_family() takes the lowest that runs here
  bool (*cpu_can_run)(const CpuFeatures&);
  LinearEntry linear[kNumWeightTypes];  // by WeightType; impl null: the reference's kernels
  ConvEntry conv[kNumWeightTypes];
  const FloatOps* (*float_ops)(const CpuFeatures&);
};

bool any_cpu(const CpuFeatures&) { return true; }
bool avx2_cpu(const CpuFeatures& c) { return c.avx2 && c.fma && c.f16c; }
bool vnni_cpu(const CpuFeatures& c) {
  return c.f16c && ((c.avx512f && c.avx512bw && c.avx512vl && c.avx512vnni) || (c.avxvnni && c.fma));
}
bool neon_cpu(const CpuFeatures& c) { return c.neon; }
bool dotprod_cpu(const CpuFeatures& c) { return c.neon && c.dotprod; }
bool i8mm_cpu(const CpuFeatures& c) { return c.neon && c.dotprod && c.i8mm; }

const FloatOps* reference_float_ops(const CpuFeatures&) { return &detail::kReferenceFloatOps; }
const FloatOps* avx2_float_ops(const CpuFeatures&) { return DVO_X86_ONLY(detail::kX86Avx2FloatOps); }
// AVX-512 attention where there is AVX-512F, else (AVX-VNNI only) AVX2's.
const FloatOps* vnni_float_ops(const CpuFeatures& c) {
  return c.avx512f ? DVO_X86_ONLY(detail::kX86VnniFloatOps) : DVO_X86_ONLY(detail::kX86Avx2FloatOps);
}
const FloatOps* neon_float_ops(const CpuFeatures&) { return DVO_ARM64_ONLY(detail::kArmNeonFloatOps); }

const FamilyEntry kFamilies[kNumFamilies] = {
    {Family::kReference, "reference", 5, any_cpu,
     {{kReferenceF32Layout, &kReferenceLinear[0]},
      {kReferenceF16Layout, &kReferenceLinear[1]},
      {kReferenceS8Layout, &kReferenceLinear[2]}},
     {{kReferenceF32Layout, &kReferenceConvF32}, {kReferenceF16Layout, &kReferenceConvF16},
      {kReferenceS8Layout, &kReferenceConvS8}},
     reference_float_ops},
    {Family::kX86Avx2, "x86_avx2", 1, avx2_cpu,
     {{kX86Avx2F32Layout, DVO_X86_ONLY(kX86Avx2LinearF32)},
      {kX86Avx2F16Layout, DVO_X86_ONLY(kX86Avx2LinearF16)},
      {kX86Avx2S8Layout, DVO_X86_ONLY(kX86Avx2LinearS8)}},
     {{kX86Avx2F32Layout, DVO_X86_ONLY(kX86Avx2ConvF32)},
      {kX86Avx2F16Layout, DVO_X86_ONLY(kX86Avx2ConvF16)},
      {kX86Avx2S8Layout, DVO_X86_ONLY(kX86Avx2ConvS8), 4}},
     avx2_float_ops},
    {Family::kX86Vnni, "x86_vnni", 0, vnni_cpu,
     {{kX86VnniF32Layout, DVO_X86_ONLY(kX86VnniLinearF32)},
      {kX86VnniF16Layout, DVO_X86_ONLY(kX86VnniLinearF16)},
      {kX86VnniS8Layout, DVO_X86_ONLY(kX86VnniLinearS8)}},
     {{kX86VnniConvF32Layout, DVO_X86_ONLY(kX86VnniConvF32)},
      {kX86VnniConvF16Layout, DVO_X86_ONLY(kX86VnniConvF16)},
      {kX86VnniConvS8Layout, DVO_X86_ONLY(kX86VnniConvS8), 4, true}},
     vnni_float_ops},
    {Family::kArmNeon, "arm_neon", 4, neon_cpu,
     {{kArmNeonF32Layout, DVO_ARM64_ONLY(kArmNeonLinearF32)},
      {kArmNeonF16Layout, DVO_ARM64_ONLY(kArmNeonLinearF16)},
      {kArmNeonS8Layout, DVO_ARM64_ONLY(kArmNeonLinearS8)}},
     {{kArmNeonF32Layout, DVO_ARM64_ONLY(kArmNeonConvF32)},
      {kArmNeonF16Layout, DVO_ARM64_ONLY(kArmNeonConvF16)},
      {kArmConvS8Layout, DVO_ARM64_ONLY(kArmNeonConvS8), 4}},
     neon_float_ops},
    // arm_dotprod shares arm_neon's fp32 kernels and float convolutions: its int8 and fp16 differ.
    {Family::kArmDotprod, "arm_dotprod", 3, dotprod_cpu,
     {{kArmNeonF32Layout, DVO_ARM64_ONLY(kArmNeonLinearF32)},
      {kArmDotprodF16Layout, DVO_ARM64_ONLY(kArmDotprodLinearF16)},
      {kArmDotprodS8Layout, DVO_ARM64_ONLY(kArmDotprodLinearS8)}},
     {{kArmNeonF32Layout, DVO_ARM64_ONLY(kArmNeonConvF32)},
      {kArmNeonF16Layout, DVO_ARM64_ONLY(kArmNeonConvF16)},
      {kArmConvS8Layout, DVO_ARM64_ONLY(kArmDotprodConvS8), 4}},
     neon_float_ops},
    // arm_i8mm is arm_dotprod with smmla for int8 Linear layers (its int8 convolutions: sdot).
    {Family::kArmI8mm, "arm_i8mm", 2, i8mm_cpu,
     {{kArmNeonF32Layout, DVO_ARM64_ONLY(kArmNeonLinearF32)},
      {kArmDotprodF16Layout, DVO_ARM64_ONLY(kArmDotprodLinearF16)},
      {kArmI8mmS8Layout, DVO_ARM64_ONLY(kArmI8mmLinearS8)}},
     {{kArmNeonF32Layout, DVO_ARM64_ONLY(kArmNeonConvF32)},
      {kArmNeonF16Layout, DVO_ARM64_ONLY(kArmNeonConvF16)},
      {kArmConvS8Layout, DVO_ARM64_ONLY(kArmDotprodConvS8), 4}},
     neon_float_ops},
};

constexpr bool rows_in_enum_order() {
  for (int i = 0; i < kNumFamilies; ++i)
    if (static_cast<int>(kAllFamilies[i]) != i) return false;
  return true;
}
static_assert(rows_in_enum_order(), "kAllFamilies lists the families in enum order");
static_assert(static_cast<int>(WeightType::kS8) == kNumWeightTypes - 1, "weight types index the kernel columns");

const FamilyEntry& entry(Family f) {
  const int i = static_cast<int>(f);
  return kFamilies[i >= 0 && i < kNumFamilies ? i : 0];
}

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
#if defined(__aarch64__) && defined(__linux__)
  // Debian's cpuinfo predates I8MM: the kernel's HWCAP2_I8MM bit (uapi asm/hwcap.h).
  f.i8mm = f.neon && (getauxval(AT_HWCAP2) & (1UL << 13)) != 0;
#endif
  return f;
}

const LinearEntry& linear_entry(Family f, WeightType t) { return entry(f).linear[static_cast<int>(t)]; }
const ConvEntry& conv_entry(Family f, WeightType t) { return entry(f).conv[static_cast<int>(t)]; }
// The family's own kernels for t, or null (not in this build, or no kernel of that type).
const LinearImpl* own_linear(Family f, WeightType t) { return linear_entry(f, t).impl; }
const ConvImpl* own_conv(Family f, WeightType t) { return conv_entry(f, t).impl; }

// A family without a table of its own for some type falls back to the reference table: every
// family gives reference-equivalent results, so this is correct, only slower.
Family linear_family(Family f, WeightType t) { return own_linear(f, t) ? f : Family::kReference; }
Family conv_family(Family f, WeightType t) { return own_conv(f, t) ? f : Family::kReference; }

void resolve(const LinearImpl& impl, Family f, WeightType t, int n, int k, PackedLinear* r) {
  r->family = f;
  r->type = t;
  r->n = n;
  r->k = k;
  r->run = impl.run;
  r->scratch_bytes = impl.scratch_bytes;
}

void resolve(const ConvEntry& e, Family f, WeightType t, int out_c, int kernel, int in_c, PackedConv* r) {
  r->family = f;
  r->type = t;
  r->out_c = out_c;
  r->kernel = kernel;
  r->in_c = in_c;
  r->in_c_pad = ceil_div(in_c, e.channel_multiple) * e.channel_multiple;
  r->quantizes_input = e.quantizes_input;
  r->run = e.impl->run;
  r->scratch_bytes = e.impl->scratch_bytes;
}

int padded_channels(const ConvEntry& e, int in_c) { return ceil_div(in_c, e.channel_multiple) * e.channel_multiple; }

// The family's own convolution layout for t, whether or not this build has its kernels (what a
// file pre-packed for it holds), or null when the family reads t convolutions in the reference
// layout (a file keeps those plain, and the runtime reads them in place).
const ConvEntry* declared_conv(Family f, WeightType t) {
  if (f == Family::kReference) return nullptr;
  const ConvEntry& e = conv_entry(f, t);
  return e.layout.elem_bytes == 0 ? nullptr : &e;
}

// Points `result` at a convolution laid out by entry e (its weights and side tables) and resolves
// its kernel.
void view_conv(const ConvEntry& e, Family f, WeightType t, const void* packed, const float* bias, int out_c,
               int kernel, int in_c, PackedConv* result) {
  PackedLinear view;
  layout_view(e.layout, packed, out_c, kernel * kernel * padded_channels(e, in_c), &view);
  result->weights = packed;
  result->scales = view.scales;
  result->col_sums = view.col_sums;
  result->bias = bias;
  resolve(e, f, t, out_c, kernel, in_c, result);
}

// The reference needs one row of scores per call.
std::size_t reference_attention_scratch_floats(int n_keys, int) { return std::size_t(n_keys > 0 ? n_keys : 0); }

}  // namespace

namespace detail {
const FloatOps kReferenceFloatOps = {"reference",          ref::attention_f32,       reference_attention_scratch_floats,
                                     ref::layer_norm_f32,  ref::gelu_f32,            ref::pose_refine_rows,
                                     conv_input_absmax,    quantize_conv_input,
                                     ref::conv_transpose2d_nhwc_f32, ref::resize_bilinear_nhwc_f32};
std::size_t no_linear_scratch(const PackedLinear&, int) { return 0; }
std::size_t no_conv_scratch(const PackedConv&, int) { return 0; }
}  // namespace detail

const CpuFeatures& cpu_features() {
  static const CpuFeatures f = detect();
  return f;
}

const char* family_name(Family f) {
  const int i = static_cast<int>(f);
  return i >= 0 && i < kNumFamilies ? kFamilies[i].name : "unknown";
}

bool parse_family(const char* name, Family* out) {
  if (!name) return false;
  for (const FamilyEntry& e : kFamilies) {
    if (std::strcmp(name, e.name) == 0) {
      *out = e.family;
      return true;
    }
  }
  return false;
}

bool family_runs_here(Family f) {
  // A family counts as present when at least its fp32 Linear kernels are in this build.
  return entry(f).cpu_can_run(cpu_features()) && own_linear(f, WeightType::kF32) != nullptr;
}

Family best_family() {
  const FamilyEntry* best = &entry(Family::kReference);
  for (const FamilyEntry& e : kFamilies)
    if (e.preference < best->preference && family_runs_here(e.family)) best = &e;
  return best->family;
}

bool family_cpu_check(Family f, const CpuFeatures& cpu) { return entry(f).cpu_can_run(cpu); }

bool family_has_linear(Family f, WeightType t) { return own_linear(f, t) != nullptr; }
bool family_has_conv(Family f, WeightType t) { return own_conv(f, t) != nullptr; }

const FloatOps& float_ops(Family f) {
  const FloatOps* table = family_runs_here(f) ? entry(f).float_ops(cpu_features()) : nullptr;
  return table ? *table : detail::kReferenceFloatOps;
}

std::size_t packed_linear_bytes(Family f, WeightType t, int n, int k) {
  return layout_bytes(linear_entry(linear_family(f, t), t).layout, n, k);
}

void pack_linear(Family f, WeightType t, const void* weights, const float* scales, const float* bias, int n, int k,
                 void* out, PackedLinear* result) {
  f = linear_family(f, t);
  const LinearEntry& e = linear_entry(f, t);
  layout_pack(e.layout, weights, scales, n, k, out);
  layout_view(e.layout, out, n, k, result);
  result->bias = bias;
  resolve(*e.impl, f, t, n, k, result);
}

bool view_packed_linear(Family f, WeightType t, const void* packed, const float* bias, int n, int k,
                        PackedLinear* result) {
  const LinearEntry& e = linear_entry(f, t);
  if (!e.impl) return false;
  layout_view(e.layout, packed, n, k, result);
  result->bias = bias;
  resolve(*e.impl, f, t, n, k, result);
  return true;
}

void view_reference_linear(WeightType t, const void* weights, const float* scales, const float* bias, int n, int k,
                           PackedLinear* result) {
  result->weights = weights;
  result->scales = t == WeightType::kS8 ? scales : nullptr;
  result->col_sums = nullptr;
  result->weight_max_half = nullptr;
  result->bias = bias;
  resolve(*own_linear(Family::kReference, t), Family::kReference, t, n, k, result);
}

std::size_t file_linear_bytes(Family f, WeightType t, int n, int k) {
  return layout_bytes(linear_entry(f, t).layout, n, k);
}

void file_pack_linear(Family f, WeightType t, const void* weights, const float* scales, int n, int k, void* out) {
  layout_pack(linear_entry(f, t).layout, weights, scales, n, k, out);
}

void unpack_linear(Family f, WeightType t, const void* packed, int n, int k, void* weights, float* scales) {
  layout_unpack(linear_entry(f, t).layout, packed, n, k, weights, scales);
}

std::size_t packed_conv_bytes(Family f, WeightType t, int out_c, int kernel, int in_c) {
  const ConvEntry& e = conv_entry(conv_family(f, t), t);
  return layout_bytes(e.layout, out_c, kernel * kernel * padded_channels(e, in_c));
}

void pack_conv(Family f, WeightType t, const void* weights_ohwi, const float* scales, const float* bias, int out_c,
               int kernel, int in_c, void* out, PackedConv* result) {
  f = conv_family(f, t);
  const ConvEntry& e = conv_entry(f, t);
  layout_pack_padded(e.layout, weights_ohwi, scales, out_c, kernel * kernel, in_c, padded_channels(e, in_c), out);
  view_conv(e, f, t, out, bias, out_c, kernel, in_c, result);
}

bool conv_reads_reference_layout(Family f, WeightType t) { return conv_family(f, t) == Family::kReference; }

std::size_t file_conv_bytes(Family f, WeightType t, int out_c, int kernel, int in_c) {
  const ConvEntry* e = declared_conv(f, t);
  return e ? layout_bytes(e->layout, out_c, kernel * kernel * padded_channels(*e, in_c)) : 0;
}

void file_pack_conv(Family f, WeightType t, const void* weights_ohwi, const float* scales, int out_c, int kernel,
                    int in_c, void* out) {
  const ConvEntry* e = declared_conv(f, t);
  if (e) layout_pack_padded(e->layout, weights_ohwi, scales, out_c, kernel * kernel, in_c, padded_channels(*e, in_c), out);
}

void unpack_conv(Family f, WeightType t, const void* packed, int out_c, int kernel, int in_c, void* weights_ohwi,
                 float* scales) {
  const ConvEntry* e = declared_conv(f, t);
  if (e)
    layout_unpack_padded(e->layout, packed, out_c, kernel * kernel, in_c, padded_channels(*e, in_c), weights_ohwi,
                         scales);
}

bool view_packed_conv(Family f, WeightType t, const void* packed, const float* bias, int out_c, int kernel, int in_c,
                      PackedConv* result) {
  const ConvEntry* e = declared_conv(f, t);
  if (!e || !e->impl) return false;
  view_conv(*e, f, t, packed, bias, out_c, kernel, in_c, result);
  return true;
}

void view_reference_conv(WeightType t, const void* weights_ohwi, const float* scales, const float* bias, int out_c,
                         int kernel, int in_c, PackedConv* result) {
  result->weights = weights_ohwi;
  result->scales = t == WeightType::kS8 ? scales : nullptr;
  result->col_sums = nullptr;
  result->bias = bias;
  resolve(conv_entry(Family::kReference, t), Family::kReference, t, out_c, kernel, in_c, result);
}

}  // namespace dvo::kernels
