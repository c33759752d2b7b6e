// The frame's two inputs: the normalised patch matrix the encoder reads, and (for the pose
// refinement and the self-check) its grey copy at the model's resolution.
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

void grey_frame(ExecContext& ctx, const Model& m, const ImageInput& image, Buffer grey) {
  const HParams& hp = m.hparams();
  ctx.op({grey}, [&] {
    float* g = ctx.f32(grey);
    ctx.pool().parallel_for(hp.img_height, 8, [&](int b, int e, int) {
      kernels::ref::image_to_grey(image.data, image.width, image.height, image.stride, image.bgr, g, hp.img_width,
                                  hp.img_height, b, e);
    });
  });
}

}  // namespace dvo::stages
