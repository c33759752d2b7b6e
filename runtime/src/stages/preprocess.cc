#include "stages.h"

namespace dvo::stages {

void preprocess(ExecContext& ctx, const Model& m, const ImageInput& image, const ops::Mat& patches) {
  const HParams& hp = m.hparams();
  ctx.op({patches.buf}, [&] {
    kernels::ref::PatchifyArgs a;
    a.image = image.data;
    a.width = image.width;
    a.height = image.height;
    a.stride = image.stride;
    a.bgr = image.bgr;
    a.patch = hp.patch_size;
    a.grid_h = hp.grid_h();
    a.grid_w = hp.grid_w();
    a.mean = hp.mean.data();
    a.std = hp.std.data();
    a.patches = ops::ptr(ctx, patches);
    ctx.pool().parallel_for(patches.rows, 1, [&](int b, int e, int) { kernels::ref::patchify_image(a, b, e); });
  });
}

}  // namespace dvo::stages
