#include "metrics.h"

#include <algorithm>
#include <cmath>

namespace dvo::tools {

const char* const kDepthMetricNames[kNumDepthMetrics] = {"abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"};

bool parse_crop(const std::string& name, Crop* out) {
  if (name == "none") *out = Crop::None;
  else if (name == "garg") *out = Crop::Garg;
  else if (name == "eigen") *out = Crop::Eigen;
  else if (name == "nyu") *out = Crop::Nyu;
  else return false;
  return true;
}

const char* crop_name(Crop c) {
  switch (c) {
    case Crop::None: return "none";
    case Crop::Garg: return "garg";
    case Crop::Eigen: return "eigen";
    case Crop::Nyu: return "nyu";
  }
  return "none";
}

Box crop_box(Crop c, int w, int h) {
  Box b{0, h, 0, w};
  switch (c) {
    case Crop::None: break;
    case Crop::Garg:
      b = {static_cast<int>(0.40810811 * h), static_cast<int>(0.99189189 * h), static_cast<int>(0.03594771 * w),
           static_cast<int>(0.96405229 * w)};
      break;
    case Crop::Eigen:
      b = {static_cast<int>(0.3324324 * h), static_cast<int>(0.91351351 * h), static_cast<int>(0.0359477 * w),
           static_cast<int>(0.96405229 * w)};
      break;
    case Crop::Nyu: b = {45 * h / 480, 471 * h / 480, 41 * w / 640, 601 * w / 640}; break;
  }
  return b;
}

double depth_metric(const DepthMetrics& m, int k) {
  const double v[kNumDepthMetrics] = {m.abs_rel, m.sq_rel, m.rmse, m.rmse_log, m.a1, m.a2, m.a3};
  return v[k];
}

namespace {

double median(std::vector<double> v) {
  const std::size_t n = v.size(), h = n / 2;
  std::nth_element(v.begin(), v.begin() + h, v.end());
  const double hi = v[h];
  if (n % 2) return hi;
  const double lo = *std::max_element(v.begin(), v.begin() + h);
  return (lo + hi) / 2.0;
}

}  // namespace

void valid_depth_pairs(const float* pred, const float* gt, int w, int h, const DepthParams& p,
                       std::vector<double>* g, std::vector<double>* q) {
  g->clear();
  q->clear();
  const Box b = crop_box(p.crop, w, h);
  for (int y = std::max(0, b.y0); y < std::min(h, b.y1); ++y)
    for (int x = std::max(0, b.x0); x < std::min(w, b.x1); ++x) {
      const double gv = gt[std::size_t(y) * w + x], pv = pred[std::size_t(y) * w + x];
      if (gv > p.min_depth && gv < p.max_depth && std::isfinite(pv) && pv > 0) {
        g->push_back(gv);
        q->push_back(pv);
      }
    }
}

bool depth_metrics(const float* pred, const float* gt, int w, int h, const DepthParams& p, DepthMetrics* out,
                   double* scale, long* valid_pixels) {
  std::vector<double> g, q;
  valid_depth_pairs(pred, gt, w, h, p, &g, &q);
  *valid_pixels = static_cast<long>(g.size());
  if (g.empty()) return false;
  const double s = p.median_scaling ? median(g) / median(q) : 1.0;
  *scale = s;
  double abs_rel = 0, sq_rel = 0, se = 0, sle = 0;
  long a1 = 0, a2 = 0, a3 = 0;
  for (std::size_t i = 0; i < g.size(); ++i) {
    const double pv = std::min(p.max_depth, std::max(p.min_depth, q[i] * s));
    const double gv = g[i], d = gv - pv;
    abs_rel += std::fabs(d) / gv;
    sq_rel += d * d / gv;
    se += d * d;
    const double ld = std::log(gv) - std::log(pv);
    sle += ld * ld;
    const double r = std::max(gv / pv, pv / gv);
    a1 += r < 1.25;
    a2 += r < 1.25 * 1.25;
    a3 += r < 1.25 * 1.25 * 1.25;
  }
  const double n = static_cast<double>(g.size());
  out->abs_rel = abs_rel / n;
  out->sq_rel = sq_rel / n;
  out->rmse = std::sqrt(se / n);
  out->rmse_log = std::sqrt(sle / n);
  out->a1 = a1 / n;
  out->a2 = a2 / n;
  out->a3 = a3 / n;
  return true;
}

DepthMetrics mean_depth_metrics(const std::vector<DepthMetrics>& v) {
  DepthMetrics m;
  if (v.empty()) return m;
  for (const DepthMetrics& x : v) {
    m.abs_rel += x.abs_rel;
    m.sq_rel += x.sq_rel;
    m.rmse += x.rmse;
    m.rmse_log += x.rmse_log;
    m.a1 += x.a1;
    m.a2 += x.a2;
    m.a3 += x.a3;
  }
  const double n = static_cast<double>(v.size());
  m.abs_rel /= n;
  m.sq_rel /= n;
  m.rmse /= n;
  m.rmse_log /= n;
  m.a1 /= n;
  m.a2 /= n;
  m.a3 /= n;
  return m;
}

double rotation_angle(const Mat4& t) {
  const double ax = t[9] - t[6], ay = t[2] - t[8], az = t[4] - t[1];
  const double sin2 = std::sqrt(ax * ax + ay * ay + az * az);  // 2 sin(angle)
  const double cos2 = t[0] + t[5] + t[10] - 1.0;                // 2 cos(angle)
  return std::atan2(sin2, cos2);
}

namespace {

Vec3 position(const Mat4& m) { return {m[3], m[7], m[11]}; }

double yaw(const double R02, const double R22) { return std::atan2(R02, R22); }

double wrap_deg(double d) {
  while (d >= 180.0) d -= 360.0;
  while (d < -180.0) d += 360.0;
  return d;
}

constexpr double kRadToDeg = 57.29577951308232;

// The poses relative to the first one: world = the first camera.
std::vector<Mat4> anchored(const std::vector<Mat4>& poses) {
  const Mat4 first_inverse = inverse_rigid(poses[0]);
  std::vector<Mat4> out(poses.size());
  for (std::size_t i = 0; i < poses.size(); ++i) out[i] = multiply4(first_inverse, poses[i]);
  return out;
}

// ATE: the estimate's positions ps through the Sim(3) alignment a against the ground truth's pg;
// also the aligned poses (the rotation block rotated by a.R) for the plots.
void absolute_trajectory_error(const std::vector<Mat4>& est, const std::vector<Vec3>& ps, const std::vector<Vec3>& pg,
                               const Sim3& a, OdometryMetrics* m) {
  const std::size_t n = est.size();
  std::vector<double> err(n);
  double se = 0, sum = 0;
  m->est_aligned.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    const Vec3 q = a.apply(ps[i]);
    const double dx = q[0] - pg[i][0], dy = q[1] - pg[i][1], dz = q[2] - pg[i][2];
    err[i] = std::sqrt(dx * dx + dy * dy + dz * dz);
    se += err[i] * err[i];
    sum += err[i];
    Mat4 al = identity4();
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 3; ++c) {
        double v = 0;
        for (int l = 0; l < 3; ++l) v += a.R[3 * r + l] * est[i][4 * l + c];
        al[4 * r + c] = v;
      }
      al[4 * r + 3] = q[r];
    }
    m->est_aligned[i] = al;
  }
  m->ate_rmse = std::sqrt(se / n);
  m->ate_mean = sum / n;
  m->ate_median = median(err);
}

// RPE, delta 1, on the estimate with its translation scaled by `scale`.
void relative_pose_error(const std::vector<Mat4>& est, const std::vector<Mat4>& gt, double scale, OdometryMetrics* m) {
  double tse = 0, tsum = 0, rse = 0, rsum = 0;
  for (std::size_t i = 0; i + 1 < est.size(); ++i) {
    Mat4 de = multiply4(inverse_rigid(est[i]), est[i + 1]);
    for (int r = 0; r < 3; ++r) de[4 * r + 3] *= scale;
    const Mat4 dg = multiply4(inverse_rigid(gt[i]), gt[i + 1]);
    const Mat4 e = multiply4(inverse_rigid(dg), de);
    const double t = std::sqrt(e[3] * e[3] + e[7] * e[7] + e[11] * e[11]);
    const double r = rotation_angle(e) * kRadToDeg;
    tse += t * t;
    tsum += t;
    rse += r * r;
    rsum += r;
  }
  m->pairs = static_cast<int>(est.size() - 1);
  m->rpe_trans_rmse = std::sqrt(tse / m->pairs);
  m->rpe_trans_mean = tsum / m->pairs;
  m->rpe_rot_rmse_deg = std::sqrt(rse / m->pairs);
  m->rpe_rot_mean_deg = rsum / m->pairs;
}

// Ground plane (x-z of the first camera): both trajectories start at the identity, so they share
// the first camera's frame; only the estimate's scale is fitted (least squares, no rotation).
void ground_plane_error(const std::vector<Mat4>& est, const std::vector<Mat4>& gt, const std::vector<Vec3>& ps,
                        const std::vector<Vec3>& pg, OdometryMetrics* m) {
  const std::size_t n = est.size();
  double num = 0, den = 0;
  for (std::size_t i = 0; i < n; ++i)
    for (int r = 0; r < 3; ++r) {
      num += pg[i][r] * ps[i][r];
      den += ps[i][r] * ps[i][r];
    }
  m->ground_scale = den > 0 ? num / den : 0.0;
  double gt_sum = 0, gr_sum = 0;
  m->est_ground = est;
  for (std::size_t i = 0; i < n; ++i) {
    Mat4& e = m->est_ground[i];
    for (int r = 0; r < 3; ++r) e[4 * r + 3] *= m->ground_scale;
    const double dx = e[3] - gt[i][3], dz = e[11] - gt[i][11];
    gt_sum += std::sqrt(dx * dx + dz * dz);
    const double d = wrap_deg((yaw(e[2], e[10]) - yaw(gt[i][2], gt[i][10])) * kRadToDeg);
    gr_sum += std::fabs(d);
  }
  m->ground_trans_mean = gt_sum / n;
  m->ground_rot_mean_deg = gr_sum / n;
}

}  // namespace

bool odometry_metrics(const std::vector<Mat4>& est_in, const std::vector<Mat4>& gt_in, OdometryMetrics* out) {
  const std::size_t n = est_in.size();
  if (n < 2 || gt_in.size() != n) return false;
  OdometryMetrics m;
  m.poses = static_cast<int>(n);
  const std::vector<Mat4> est = anchored(est_in), gt = anchored(gt_in);
  std::vector<Vec3> ps(n), pg(n);
  for (std::size_t i = 0; i < n; ++i) {
    ps[i] = position(est[i]);
    pg[i] = position(gt[i]);
  }
  Sim3 a;
  if (!umeyama(ps, pg, true, &a)) return false;
  m.alignment = a;
  m.scale = a.s;
  absolute_trajectory_error(est, ps, pg, a, &m);
  Sim3 rigid;
  umeyama(ps, pg, false, &rigid);
  double se = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const Vec3 q = rigid.apply(ps[i]);
    for (int r = 0; r < 3; ++r) se += (q[r] - pg[i][r]) * (q[r] - pg[i][r]);
  }
  m.ate_se3_rmse = std::sqrt(se / n);
  relative_pose_error(est, gt, a.s, &m);
  ground_plane_error(est, gt, ps, pg, &m);
  m.gt_anchored = gt;
  *out = m;
  return true;
}

// ---- rank correlation, depth baselines, motion ---------------------------------------------------

namespace {

// Average ranks (1-based) of v: ties share the mean of the ranks they span.
std::vector<double> average_ranks(const std::vector<double>& v) {
  const std::size_t n = v.size();
  std::vector<std::size_t> order(n);
  for (std::size_t i = 0; i < n; ++i) order[i] = i;
  std::sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) { return v[a] < v[b]; });
  std::vector<double> rank(n);
  for (std::size_t i = 0; i < n;) {
    std::size_t j = i + 1;
    while (j < n && v[order[j]] == v[order[i]]) ++j;
    const double r = 0.5 * double(i + 1 + j);  // the mean of ranks i + 1 .. j
    for (std::size_t k = i; k < j; ++k) rank[order[k]] = r;
    i = j;
  }
  return rank;
}

}  // namespace

double spearman(const std::vector<double>& a, const std::vector<double>& b) {
  const std::size_t n = a.size();
  if (n < 2 || b.size() != n) return NAN;
  const std::vector<double> ra = average_ranks(a), rb = average_ranks(b);
  const double mean = 0.5 * double(n + 1);  // the mean of any average ranks
  double sab = 0, saa = 0, sbb = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const double x = ra[i] - mean, y = rb[i] - mean;
    sab += x * y;
    saa += x * x;
    sbb += y * y;
  }
  if (!(saa > 0) || !(sbb > 0)) return NAN;
  return sab / std::sqrt(saa * sbb);
}

double depth_spearman(const float* pred, const float* gt, int w, int h, const DepthParams& p) {
  std::vector<double> g, q;
  valid_depth_pairs(pred, gt, w, h, p, &g, &q);
  return spearman(q, g);
}

double best_constant_depth(std::vector<double> g) {
  if (g.empty()) return NAN;
  std::sort(g.begin(), g.end());
  double total = 0;
  for (double v : g) total += 1.0 / v;
  double cum = 0;
  for (double v : g) {
    cum += 1.0 / v;
    if (cum >= 0.5 * total) return v;
  }
  return g.back();
}

std::vector<float> row_prior_depth(int w, int h) {
  std::vector<float> d(std::size_t(w) * h);
  for (int y = 0; y < h; ++y) {
    const float v = static_cast<float>(1.0 / (1.0 + (y + 0.5) / h));
    std::fill(d.begin() + std::size_t(y) * w, d.begin() + std::size_t(y + 1) * w, v);
  }
  return d;
}

double median_value(std::vector<double> v) { return v.empty() ? NAN : median(std::move(v)); }

MotionStats motion_stats(const std::vector<Mat4>& steps, const std::vector<double>& depth,
                         const std::vector<Mat4>* gt_steps) {
  MotionStats m;
  m.steps = static_cast<int>(steps.size());
  if (steps.empty()) return m;
  const bool scaled = depth.size() == steps.size();
  std::vector<double> rot, trans;
  Mat4 chain = identity4();
  double err_sum = 0;
  for (std::size_t i = 0; i < steps.size(); ++i) {
    const Mat4& s = steps[i];
    rot.push_back(rotation_angle(s) * kRadToDeg);
    if (scaled) trans.push_back(std::sqrt(s[3] * s[3] + s[7] * s[7] + s[11] * s[11]) / depth[i]);
    chain = multiply4(chain, s);
    if (gt_steps) err_sum += rotation_angle(multiply4(inverse_rigid((*gt_steps)[i]), s)) * kRadToDeg;
  }
  double rs = 0;
  for (double r : rot) rs += r;
  m.rot_mean_deg = rs / rot.size();
  m.rot_median_deg = median_value(rot);
  m.rot_max_deg = *std::max_element(rot.begin(), rot.end());
  m.acc_rot_deg = rotation_angle(chain) * kRadToDeg;
  if (scaled) {
    double ts = 0;
    for (double t : trans) ts += t;
    m.trans_rel_mean = ts / trans.size();
    m.trans_rel_max = *std::max_element(trans.begin(), trans.end());
    m.acc_trans_rel = std::sqrt(chain[3] * chain[3] + chain[7] * chain[7] + chain[11] * chain[11]) / median_value(depth);
  }
  if (gt_steps) m.rot_err_mean_deg = err_sum / steps.size();
  return m;
}

}  // namespace dvo::tools
