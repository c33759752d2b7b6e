// dvo_pack: raw Linear weights -> the bytes pack_linear writes for a kernel family, so the
// converter's Python mirror of the packed layouts (converter/dvo_packing.py) can be checked
// against the C++ kernels byte for byte (tests/python/test_quantize.py).
//
//   dvo_pack FAMILY TYPE N K WEIGHTS OUT [SCALES]
//     FAMILY   reference | x86_avx2 | x86_vnni | arm_neon | arm_dotprod
//     TYPE     f32 | f16 | s8       (WEIGHTS: row-major [N][K] float32 / half bits / int8, little endian)
//     SCALES   s8 only: N float32
//   Prints "FAMILY TYPE N K BYTES" on success. Exit status 2 on bad arguments, 3 when this build /
//   CPU does not have the family's kernels for TYPE (pack_linear would fall back to the reference
//   layout, which is not what was asked for).
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <string>
#include <vector>

#include "dvo/kernels/linear.h"

namespace {

bool read_all(const char* path, std::vector<unsigned char>* out) {
  FILE* f = std::fopen(path, "rb");
  if (!f) return false;
  unsigned char buf[1 << 16];
  std::size_t got;
  while ((got = std::fread(buf, 1, sizeof(buf), f)) > 0) out->insert(out->end(), buf, buf + got);
  std::fclose(f);
  return true;
}

int usage(const char* msg) {
  std::fprintf(stderr, "dvo_pack: %s\nusage: dvo_pack FAMILY f32|f16|s8 N K WEIGHTS OUT [SCALES]\n", msg);
  return 2;
}

}  // namespace

int main(int argc, char** argv) {
  using dvo::kernels::Family;
  using dvo::kernels::WeightType;
  if (argc < 7) return usage("missing arguments");
  Family fam;
  if (!dvo::kernels::parse_family(argv[1], &fam)) return usage("unknown family");
  const std::string type = argv[2];
  WeightType t;
  std::size_t esize;
  if (type == "f32") t = WeightType::kF32, esize = 4;
  else if (type == "f16") t = WeightType::kF16, esize = 2;
  else if (type == "s8") t = WeightType::kS8, esize = 1;
  else return usage("unknown type");
  const int n = std::atoi(argv[3]), k = std::atoi(argv[4]);
  if (n <= 0 || k <= 0) return usage("N and K must be positive");
  std::vector<unsigned char> w, s;
  if (!read_all(argv[5], &w) || w.size() != std::size_t(n) * k * esize) return usage("cannot read WEIGHTS of N*K elements");
  if (t == WeightType::kS8) {
    if (argc < 8 || !read_all(argv[7], &s) || s.size() != std::size_t(n) * 4) return usage("s8 needs SCALES of N floats");
  }
  const std::size_t bytes = dvo::kernels::packed_linear_bytes(fam, t, n, k);
  void* out = std::aligned_alloc(64, (bytes + 63) / 64 * 64);
  std::memset(out, 0, (bytes + 63) / 64 * 64);
  std::vector<float> scales(n);
  if (!s.empty()) std::memcpy(scales.data(), s.data(), s.size());
  dvo::kernels::PackedLinear p;
  dvo::kernels::pack_linear(fam, t, w.data(), scales.data(), nullptr, n, k, out, &p);
  if (p.family != fam) {
    std::fprintf(stderr, "dvo_pack: %s has no %s kernels in this build\n", argv[1], argv[2]);
    std::free(out);
    return 3;
  }
  FILE* f = std::fopen(argv[6], "wb");
  if (!f || std::fwrite(out, 1, bytes, f) != bytes) {
    std::fprintf(stderr, "dvo_pack: cannot write %s\n", argv[6]);
    std::free(out);
    return 2;
  }
  std::fclose(f);
  std::free(out);
  std::printf("%s %s %d %d %zu\n", argv[1], argv[2], n, k, bytes);
  return 0;
}
