// A tiny ray-caster for the geometry tests (self-check, pose refinement): a textured box room
// seen by a pinhole camera moving along a smooth path, with exact depth and poses.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <vector>

#include "dvo/kernels/reference.h"

namespace dvo_test::room {

inline constexpr int kW = 160, kH = 128;
inline constexpr float kFx = 114.25f, kFy = 114.25f, kCx = 79.5f, kCy = 63.5f;

struct Pose {  // camera-to-world: X_world = R X_cam + c
  double R[3][3];
  double c[3];
};

inline Pose camera_at(int t) {
  const double yaw = 0.011 * t + 0.2 * std::sin(0.05 * t);
  const double pitch = 0.03 * std::sin(0.13 * t);
  Pose p{};
  const double cy = std::cos(yaw), sy = std::sin(yaw), cp = std::cos(pitch), sp = std::sin(pitch);
  // R = R_y(yaw) R_x(pitch)
  const double Ry[3][3] = {{cy, 0, sy}, {0, 1, 0}, {-sy, 0, cy}};
  const double Rx[3][3] = {{1, 0, 0}, {0, cp, -sp}, {0, sp, cp}};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      p.R[i][j] = 0;
      for (int l = 0; l < 3; ++l) p.R[i][j] += Ry[i][l] * Rx[l][j];
    }
  p.c[0] = -0.6 + 0.024 * t;
  p.c[1] = 0.15 + 0.01 * std::sin(0.4 * t);
  p.c[2] = -0.8 + 0.006 * t;
  return p;
}

// T_a_b (X_a = R X_b + t) from two camera-to-world poses, as [R | t] floats.
inline std::array<float, 12> relative(const Pose& a, const Pose& b) {
  std::array<float, 12> out{};
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      double v = 0;
      for (int l = 0; l < 3; ++l) v += a.R[l][i] * b.R[l][j];  // R_a^T R_b
      out[4 * i + j] = static_cast<float>(v);
    }
    double v = 0;
    for (int l = 0; l < 3; ++l) v += a.R[l][i] * (b.c[l] - a.c[l]);
    out[4 * i + 3] = static_cast<float>(v);
  }
  return out;
}

inline double texture(double u, double v, int face) {
  const double tau = 6.283185307179586;
  const double f = 0.5 + 0.25 * std::sin(tau * u / 0.41 + face) * std::sin(tau * v / 0.33) +
                   0.15 * std::sin(tau * (u + 0.7 * v) / 0.21 + 0.5 * face);
  return std::min(1.0, std::max(0.0, f));
}

struct View {
  std::vector<uint8_t> rgb;   // RGB8
  std::vector<float> grey;    // image_to_grey of rgb
  std::vector<float> depth;   // metres
};

// The room surface a ray from the camera hits: distance along the ray and the texture there.
inline double cast(const Pose& p, double px, double py, double* tex) {
  const double lo[3] = {-2.0, -1.2, -2.5}, hi[3] = {2.0, 1.2, 3.5};
  const double rc[3] = {(px - kCx) / kFx, (py - kCy) / kFy, 1.0};
  double rw[3];
  for (int i = 0; i < 3; ++i) rw[i] = p.R[i][0] * rc[0] + p.R[i][1] * rc[1] + p.R[i][2] * rc[2];
  double tmin = 1e30;
  int axis = 0;
  for (int a = 0; a < 3; ++a) {
    if (std::fabs(rw[a]) < 1e-12) continue;
    const double t = ((rw[a] > 0 ? hi[a] : lo[a]) - p.c[a]) / rw[a];
    if (t > 0 && t < tmin) {
      tmin = t;
      axis = a;
    }
  }
  double P[3];
  for (int i = 0; i < 3; ++i) P[i] = p.c[i] + tmin * rw[i];
  const int face = 2 * axis + (rw[axis] > 0 ? 1 : 0);
  *tex = texture(P[(axis + 1) % 3], P[(axis + 2) % 3], face) * (0.75 + 0.25 * std::cos(0.7 * face));
  return tmin;  // rc.z = 1: the ray parameter is the camera z
}

inline View render(const Pose& p) {
  View v;
  v.rgb.resize(std::size_t(kW) * kH * 3);
  v.depth.resize(std::size_t(kW) * kH);
  constexpr int kSuper = 3;  // 3 x 3 colour rays a pixel (anti-aliasing), depth at the centre
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x) {
      double tex = 0, t = 0;
      for (int sy = 0; sy < kSuper; ++sy)
        for (int sx = 0; sx < kSuper; ++sx) {
          cast(p, x + (sx + 0.5) / kSuper - 0.5, y + (sy + 0.5) / kSuper - 0.5, &t);
          tex += t / (kSuper * kSuper);
        }
      v.depth[std::size_t(y) * kW + x] = static_cast<float>(cast(p, x, y, &t));
      const double rgbf[3] = {tex, 0.9 * tex + 0.05, 0.8 * tex + 0.1};
      for (int c = 0; c < 3; ++c)
        v.rgb[(std::size_t(y) * kW + x) * 3 + c] =
            static_cast<uint8_t>(std::lround(255.0 * std::min(1.0, std::max(0.0, rgbf[c]))));
    }
  v.grey.resize(std::size_t(kW) * kH);
  dvo::kernels::ref::image_to_grey(v.rgb.data(), kW, kH, 3 * kW, false, v.grey.data(), kW, kH, 0, kH);
  return v;
}

inline const std::vector<View>& sequence() {
  static const std::vector<View> views = [] {
    std::vector<View> out;
    for (int t = 0; t < 12; ++t) out.push_back(render(camera_at(t)));
    return out;
  }();
  return views;
}

}  // namespace dvo_test::room
