// Fused CPU kernels of the inference LM (pureacl/model/lm_fast.py): one call runs a whole level.
// (The module also registers the U-Net's inference glue of unet_kernels.cpp, built with it.)
//
// The maths is that of pureacl/model/optimizer.py (make_sat_level, ReducedSystem, lm_solve,
// optimize_level, covariance, grid_costs) with grad_mode='central': the residual of point p is
// r_p = F_sat(u_p, v_p) - f_p (D channels), sampled bilinearly with zero padding as
// grid_sample(align_corners=True); J_r_T = a [G_u, -G_v, -G_u dN - G_v dE] with a = 1/mpp and
// (dE, dN) the point's map offset from the body origin. The satellite maps are read
// channels-last ([h, w, C]: one corner's channels are contiguous), samples are taken in the
// input dtype and the sums over channels and points are accumulated in double; poses are stored
// in the input dtype after every step, as in the PyTorch loop.
#include <torch/extension.h>

#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <type_traits>
#include <vector>

#if defined(__AVX2__) && defined(__FMA__)
#include <immintrin.h>
#endif

namespace {

constexpr double kDiagEps = 1e-9;  // optimizer.DIAG_EPS

struct Robust {
  int kind;  // 0 l2, 1 cauchy, 2 huber
  double scale, c2;
  Robust(int64_t k, double s) : kind(static_cast<int>(k)), scale(s), c2(s * s) {}
  // rho(s) and rho'(s) of a squared residual norm s (optimizer.robust_cost), in s's precision
  template <typename T>
  inline void eval(T s, T& rho, T& drho) const {
    const T c2t = static_cast<T>(c2), st = static_cast<T>(scale);
    if (kind == 0) {
      rho = s;
      drho = T(1);
    } else if (kind == 1) {
      rho = c2t * std::log1p(s / c2t);
      drho = T(1) / (T(1) + s / c2t);
    } else {
      const T rs = std::sqrt(s > T(1e-12) ? s : T(1e-12));
      const bool in = s <= c2t;
      rho = in ? s : T(2) * st * rs - c2t;
      drho = in ? T(1) : st / rs;
    }
  }
};

// x where x is +inf, else out; selected on the bits, since a floating-point compare in the select keeps
// GCC (without -ffast-math) from vectorising the loops that call log1p_pos
template <typename U, typename T>
inline T select_inf(T x, T out, U inf_bits) {
  U xb, ob;
  std::memcpy(&xb, &x, sizeof xb);
  std::memcpy(&ob, &out, sizeof ob);
  const U sel = U(0) - static_cast<U>(xb == inf_bits), r = (xb & sel) | (ob & ~sel);
  T res;
  std::memcpy(&res, &r, sizeof res);
  return res;
}
inline double inf_to_inf(double x, double out) { return select_inf<uint64_t>(x, out, 0x7ff0000000000000ULL); }
inline float inf_to_inf(float x, float out) { return select_inf<uint32_t>(x, out, 0x7f800000U); }

// log1p(x) for x >= 0 in double, branch-free so that loops over points vectorize (std::log1p
// does not): 1 + x = 2^k m with m in [sqrt(1/2), sqrt(2)), log m = 2 atanh((m - 1) / (m + 1))
// by its series (|z| < 0.172, 11 terms: below 1e-17), and the rounding of 1 + x corrected to
// first order. Within a few ulp of std::log1p; inf at inf, NaN at NaN.
#pragma omp declare simd notinbranch
inline double log1p_pos(double x) {
  const double y = 1.0 + x;
  uint64_t bits;
  std::memcpy(&bits, &y, sizeof bits);
  const uint64_t k = (bits - 0x3fe6a09e667f3bcdULL) >> 52;  // 0x3fe6a09e667f3bcd: sqrt(1/2)
  const uint64_t mbits = bits - (k << 52);
  double m;
  std::memcpy(&m, &mbits, sizeof m);
  const double z = (m - 1.0) / (m + 1.0), z2 = z * z;
  double p = 1.0 / 21;
  p = p * z2 + 1.0 / 19;
  p = p * z2 + 1.0 / 17;
  p = p * z2 + 1.0 / 15;
  p = p * z2 + 1.0 / 13;
  p = p * z2 + 1.0 / 11;
  p = p * z2 + 1.0 / 9;
  p = p * z2 + 1.0 / 7;
  p = p * z2 + 1.0 / 5;
  p = p * z2 + 1.0 / 3;
  p = p * z2 + 1.0;
  const uint64_t kbits = k | 0x4330000000000000ULL;  // k + 2^52 as a double (k < 2^11): no int conversion
  double kd;
  std::memcpy(&kd, &kbits, sizeof kd);
  kd -= 4503599627370496.0;
  const double out = kd * 0.6931471805599453094 + 2.0 * z * p + (x - (y - 1.0)) / y;
  return inf_to_inf(x, out);
}

// log1p_pos in float, for the float kernels' robust costs (whose results are float): the same reduction
// with six terms of the series (below 2^-24 at |z| < 0.172); 1 + x = 2^k m with k < 2^8, an int32.
#pragma omp declare simd notinbranch
inline float log1p_pos(float x) {
  const float y = 1.0f + x;
  uint32_t bits;
  std::memcpy(&bits, &y, sizeof bits);
  const uint32_t k = (bits - 0x3f3504f3U) >> 23;  // 0x3f3504f3: sqrt(1/2)
  const uint32_t mbits = bits - (k << 23);
  float m;
  std::memcpy(&m, &mbits, sizeof m);
  const float z = (m - 1.0f) / (m + 1.0f), z2 = z * z;
  float p = 1.0f / 11;
  p = p * z2 + 1.0f / 9;
  p = p * z2 + 1.0f / 7;
  p = p * z2 + 1.0f / 5;
  p = p * z2 + 1.0f / 3;
  p = p * z2 + 1.0f;
  const float out = static_cast<float>(static_cast<int32_t>(k)) * 0.693147180559945f + 2.0f * z * p + (x - (y - 1.0f)) / y;
  return inf_to_inf(x, out);
}

// One sample's satellite level (channels-last) and points (raw pointers into contiguous tensors).
template <typename scalar_t>
struct View {
  const scalar_t* maps;  // [h, w, C]
  int64_t C, h, w, D;
  const scalar_t* p3D;  // [P, 3] body FRD
  const scalar_t* f;    // [P, D]
  const scalar_t* wg;   // [P] ground weight times validity
  int64_t P;
  double cu, cv, e0, n0, a;  // principal point, map origin, 1 / mpp
};

// maps [B, C, h, w] in channels-last memory (a copy where they are not)
torch::Tensor channels_last(const torch::Tensor& maps) {
  return maps.is_contiguous(at::MemoryFormat::ChannelsLast) ? maps
                                                             : maps.contiguous(at::MemoryFormat::ChannelsLast);
}

template <typename scalar_t>
View<scalar_t> view_of(const torch::Tensor& maps_cl, const torch::Tensor& p3D, const torch::Tensor& f,
                       const torch::Tensor& wg, const torch::Tensor& cam, int64_t D, int64_t b) {
  View<scalar_t> v;
  const int64_t C = maps_cl.size(1), h = maps_cl.size(2), w = maps_cl.size(3), P = p3D.size(1);
  v.maps = maps_cl.data_ptr<scalar_t>() + b * C * h * w;
  v.C = C;
  v.h = h;
  v.w = w;
  v.D = D;
  v.p3D = p3D.data_ptr<scalar_t>() + b * P * 3;
  v.f = f.data_ptr<scalar_t>() + b * P * D;
  v.wg = wg.data_ptr<scalar_t>() + b * P;
  v.P = P;
  const scalar_t* c = cam.data_ptr<scalar_t>() + b * 7;  // w, h, mpp, cu, cv, e0, n0
  v.a = 1.0 / static_cast<double>(c[2]);
  v.cu = c[3];
  v.cv = c[4];
  v.e0 = c[5];
  v.n0 = c[6];
  return v;
}

// Bilinear samples (zero padding, align_corners=True) at pixel (u, v) of channels [0, nc) into
// out[0, nc) and of the last channel into out[nc]; false (and nothing written) where no corner
// lies in the map.
template <typename scalar_t>
inline bool sample(const View<scalar_t>& m, double u, double v, const int64_t nc, scalar_t* __restrict out) {
  if (!(u > -1.0 && u < static_cast<double>(m.w) && v > -1.0 && v < static_cast<double>(m.h))) return false;
  const double fu = std::floor(u), fv = std::floor(v);
  const int64_t x0 = static_cast<int64_t>(fu), y0 = static_cast<int64_t>(fv);
  const double ax = u - fu, ay = v - fv;
  const scalar_t* p[4];
  scalar_t wt[4];
  for (int k = 0; k < 4; ++k) {  // nw, ne, sw, se as grid_sample
    const int64_t x = x0 + (k & 1), y = y0 + (k >> 1);
    const bool in = x >= 0 && x < m.w && y >= 0 && y < m.h;
    wt[k] = in ? static_cast<scalar_t>(((k & 1) ? ax : 1.0 - ax) * ((k >> 1) ? ay : 1.0 - ay)) : scalar_t(0);
    p[k] = m.maps + (in ? y * m.w + x : 0) * m.C;
  }
  const scalar_t *p0 = p[0], *p1 = p[1], *p2 = p[2], *p3 = p[3];
#pragma omp simd
  for (int64_t c = 0; c < nc; ++c) out[c] = wt[0] * p0[c] + wt[1] * p1[c] + wt[2] * p2[c] + wt[3] * p3[c];
  const int64_t l = m.C - 1;
  out[nc] = wt[0] * p0[l] + wt[1] * p1[l] + wt[2] * p2[l] + wt[3] * p3[l];
  return true;
}

#if defined(__AVX2__) && defined(__FMA__)
// The six Gram sums over D = 16 float channels of (r = F - f, G_u, G_v), s = [F, G_u, G_v]: two vectors per
// term, then the six horizontal sums by one tree of hadds (instead of six separate reductions).
inline void gram16(const float* __restrict s, const float* __restrict f, float& rr, float& ur, float& vr, float& uu,
                   float& uv, float& vv) {
  const __m256 r0 = _mm256_sub_ps(_mm256_loadu_ps(s), _mm256_loadu_ps(f));
  const __m256 r1 = _mm256_sub_ps(_mm256_loadu_ps(s + 8), _mm256_loadu_ps(f + 8));
  const __m256 a0 = _mm256_loadu_ps(s + 16), a1 = _mm256_loadu_ps(s + 24);
  const __m256 b0 = _mm256_loadu_ps(s + 32), b1 = _mm256_loadu_ps(s + 40);
  const __m256 t_rr = _mm256_fmadd_ps(r1, r1, _mm256_mul_ps(r0, r0));
  const __m256 t_ur = _mm256_fmadd_ps(a1, r1, _mm256_mul_ps(a0, r0));
  const __m256 t_vr = _mm256_fmadd_ps(b1, r1, _mm256_mul_ps(b0, r0));
  const __m256 t_uu = _mm256_fmadd_ps(a1, a1, _mm256_mul_ps(a0, a0));
  const __m256 t_uv = _mm256_fmadd_ps(a1, b1, _mm256_mul_ps(a0, b0));
  const __m256 t_vv = _mm256_fmadd_ps(b1, b1, _mm256_mul_ps(b0, b0));
  const __m256 h0 = _mm256_hadd_ps(t_rr, t_ur), h1 = _mm256_hadd_ps(t_vr, t_uu), h2 = _mm256_hadd_ps(t_uv, t_vv);
  const __m256 q0 = _mm256_hadd_ps(h0, h1);  // per 128-bit half: rr ur vr uu
  const __m256 q1 = _mm256_hadd_ps(h2, h2);  // per half: uv vv uv vv
  const __m128 s0 = _mm_add_ps(_mm256_castps256_ps128(q0), _mm256_extractf128_ps(q0, 1));
  const __m128 s1 = _mm_add_ps(_mm256_castps256_ps128(q1), _mm256_extractf128_ps(q1, 1));
  alignas(16) float o[8];
  _mm_store_ps(o, s0);
  _mm_store_ps(o + 4, s1);
  rr = o[0];
  ur = o[1];
  vr = o[2];
  uu = o[3];
  uv = o[4];
  vv = o[5];
}
#endif

// Sums at pose T of one sample: Hq (H / a^2, 6 upper entries 00 01 02 11 12 22), gq (g / a),
// sum W s, sum w rho and the numbers of points with w != 0 (the LM's count) and w > 0 (covariance's).
struct Sums {
  double H[6] = {0, 0, 0, 0, 0, 0}, g[3] = {0, 0, 0}, Ws = 0, wrho = 0;
  int64_t n = 0, npos = 0;
};

// DT: the channel count D known at compile time (0: m.D), which lets the compiler unroll
template <int DT, bool Cov, typename scalar_t>
Sums sums_at(const View<scalar_t>& m, const Robust& rob, double tx, double ty, double yaw,
             std::vector<scalar_t>& buf) {
  Sums S;
  const int64_t D = DT > 0 ? DT : m.D;
  buf.resize(3 * D + 1);
  scalar_t* s = buf.data();
  const double c = std::cos(yaw), sn = std::sin(yaw);
  for (int64_t p = 0; p < m.P; ++p) {
    const double wg = m.wg[p];
    if (wg == 0.0) continue;
    const double p0 = m.p3D[3 * p], p1 = m.p3D[3 * p + 1];
    const double dE = c * p0 + sn * p1, dN = sn * p0 - c * p1;
    const double u = m.cu + (tx + dE - m.e0) * m.a, v = m.cv - (ty + dN - m.n0) * m.a;
    if (!sample(m, u, v, 3 * D, s)) continue;
    const double w = static_cast<double>(s[3 * D]) * wg;
    if (w == 0.0) continue;
    ++S.n;
    S.npos += w > 0.0;
    const scalar_t* __restrict f = m.f + p * D;
    const scalar_t *gu = s + D, *gv = s + 2 * D;
    // the per-point Gram matrix of (r, G_u, G_v) in the input precision (as the PyTorch path)
    scalar_t rr = 0, ur = 0, vr = 0, uu = 0, uv = 0, vv = 0;
#if defined(__AVX2__) && defined(__FMA__)
    if constexpr (DT == 16 && std::is_same_v<scalar_t, float>) {
      gram16(s, f, rr, ur, vr, uu, uv, vv);
    } else
#endif
    {
#pragma omp simd reduction(+ : rr, ur, vr, uu, uv, vv)
      for (int64_t d = 0; d < D; ++d) {
        const scalar_t r = s[d] - f[d], a = gu[d], b = gv[d];
        rr += r * r;
        ur += a * r;
        vr += b * r;
        uu += a * a;
        uv += a * b;
        vv += b * b;
      }
    }
    scalar_t rho_t, drho_t;
    if (Cov) {
      rob.eval(rr, rho_t, drho_t);
    } else {  // the LM needs only rho'(s)
      drho_t = rob.kind == 0 ? scalar_t(1) : rob.kind == 1 ? scalar_t(1) / (scalar_t(1) + rr / scalar_t(rob.c2))
                                                           : (rob.eval(rr, rho_t, drho_t), drho_t);
    }
    const double W = w * static_cast<double>(drho_t);
    if (Cov) {
      S.Ws += W * static_cast<double>(rr);
      S.wrho += w * static_cast<double>(rho_t);
    }
    // J / a = [gu, -gv, -gu dN - gv dE] per channel
    S.H[0] += W * uu;
    S.H[1] -= W * uv;
    S.H[2] -= W * (uu * dN + uv * dE);
    S.H[3] += W * vv;
    S.H[4] += W * (uv * dN + vv * dE);
    S.H[5] += W * (uu * dN * dN + 2.0 * uv * dE * dN + vv * dE * dE);
    S.g[0] += W * ur;
    S.g[1] -= W * vr;
    S.g[2] -= W * (ur * dN + vr * dE);
  }
  return S;
}

// Solve the SPD 3x3 system A x = b (upper entries 00 01 02 11 12 22) by Cholesky, as
// torch.linalg.cholesky_ex + cholesky_solve; false where a pivot is not positive (or NaN).
inline bool chol_solve3(const double A[6], const double b[3], double x[3]) {
  const double d0 = A[0];
  if (!(d0 > 0.0)) return false;
  const double l00 = std::sqrt(d0), l10 = A[1] / l00, l20 = A[2] / l00;
  const double d1 = A[3] - l10 * l10;
  if (!(d1 > 0.0)) return false;
  const double l11 = std::sqrt(d1), l21 = (A[4] - l20 * l10) / l11;
  const double d2 = A[5] - l20 * l20 - l21 * l21;
  if (!(d2 > 0.0)) return false;
  const double l22 = std::sqrt(d2);
  const double y0 = b[0] / l00, y1 = (b[1] - l10 * y0) / l11, y2 = (b[2] - l20 * y0 - l21 * y1) / l22;
  x[2] = y2 / l22;
  x[1] = (y1 - l21 * x[2]) / l11;
  x[0] = (y0 - l10 * x[1] - l20 * x[2]) / l00;
  return true;
}

void check_inputs(const torch::Tensor& maps, const torch::Tensor& p3D, const torch::Tensor& f, const torch::Tensor& wg,
                  const torch::Tensor& cam, int64_t D) {
  TORCH_CHECK(maps.device().is_cpu(), "lm_kernels: CPU tensors only");
  TORCH_CHECK(maps.dim() == 4 && p3D.dim() == 3 && f.dim() == 3 && wg.dim() == 2 && cam.dim() == 2,
              "lm_kernels: maps [B, C, h, w], p3D [B, P, 3], f [B, P, D], wg [B, P], cam [B, 7]");
  const auto B = maps.size(0), P = p3D.size(1);
  TORCH_CHECK(p3D.size(0) == B && f.size(0) == B && wg.size(0) == B && cam.size(0) == B, "lm_kernels: batch sizes");
  TORCH_CHECK(p3D.size(2) == 3 && f.size(1) == P && f.size(2) == D && wg.size(1) == P && cam.size(1) == 7,
              "lm_kernels: shapes");
  TORCH_CHECK(maps.size(1) > D, "lm_kernels: maps need D feature channels and the weight");
  for (const auto* t : {&p3D, &f, &wg, &cam}) {
    TORCH_CHECK(t->is_contiguous() && t->scalar_type() == maps.scalar_type(), "lm_kernels: contiguous, one dtype");
  }
}

}  // namespace

namespace {

// one output row r = b h + y of sat_level: F [B, h, w, D] -> o [B, h, w, 3 D + 1]
template <typename scalar_t>
void sat_level_row(const scalar_t* F, const scalar_t* Vp, const scalar_t* Op, scalar_t* o, int64_t r, int64_t h,
                   int64_t w, int64_t D) {
  const int64_t C = 3 * D + 1, b = r / h, y = r % h, yu = y > 0 ? y - 1 : 0, yd = y < h - 1 ? y + 1 : h - 1;
  const scalar_t* row = F + r * w * D;
  const scalar_t *up = F + (b * h + yu) * w * D, *dn = F + (b * h + yd) * w * D;
  const scalar_t *vr = Vp + r * w, *orw = Op + r * w;
  for (int64_t x = 0; x < w; ++x) {
    const int64_t xl = x > 0 ? x - 1 : 0, xr = x < w - 1 ? x + 1 : w - 1;
    const scalar_t *f = row + x * D, *fl = row + xl * D, *fr = row + xr * D, *fu = up + x * D, *fd = dn + x * D;
    scalar_t* __restrict px = o + (r * w + x) * C;
#pragma omp simd
    for (int64_t d = 0; d < D; ++d) {
      px[d] = f[d];
      px[D + d] = (fr[d] - fl[d]) / 2;
      px[2 * D + d] = (fd[d] - fu[d]) / 2;
    }
    px[3 * D] = vr[x] * orw[x];
  }
}

}  // namespace

// make_sat_level for grad_mode='central' in one pass: [B, h, w, 3 D + 1] channels-last maps
// stacking F, its central differences along u and v (one-sided at the border) and V * O. F is read
// channels-last (a copy where it is not: the fused U-Net writes it so), so that every output pixel is
// three contiguous runs of D values.
torch::Tensor sat_level(const torch::Tensor& feat_in, const torch::Tensor& V_in, const torch::Tensor& O_in) {
  TORCH_CHECK(feat_in.device().is_cpu() && feat_in.dim() == 4 && V_in.dim() == 3 && O_in.dim() == 3,
              "sat_level: feat [B, D, h, w], V and O [B, h, w] on the CPU");
  const auto feat = feat_in.contiguous(at::MemoryFormat::ChannelsLast);
  const auto V = V_in.to(feat.dtype()).contiguous(), O = O_in.to(feat.dtype()).contiguous();
  const int64_t B = feat.size(0), D = feat.size(1), h = feat.size(2), w = feat.size(3), C = 3 * D + 1;
  TORCH_CHECK(V.size(0) == B && V.size(1) == h && V.size(2) == w && O.sizes() == V.sizes(), "sat_level: shapes");
  auto out = torch::empty({B, h, w, C}, feat.options());
  AT_DISPATCH_FLOATING_TYPES(feat.scalar_type(), "sat_level", [&] {
    const scalar_t *F = feat.data_ptr<scalar_t>(), *Vp = V.data_ptr<scalar_t>(), *Op = O.data_ptr<scalar_t>();
    scalar_t* o = out.data_ptr<scalar_t>();
    at::parallel_for(0, B * h, 8, [&](int64_t r0, int64_t r1) {
      for (int64_t r = r0; r < r1; ++r) sat_level_row(F, Vp, Op, o, r, h, w, D);
    });
  });
  return out;
}

// The LM loop of optimizer.optimize_level on one level -> (T [B, 3], iterations [B], converged [B]).
// reduced_eps: the eps I is added before the 1 / mpp^2 scaling (ReducedSystem, the l2 and Cauchy
// costs) rather than after it (lm_step on the explicit Jacobians, the other costs).
std::vector<torch::Tensor> lm_level(const torch::Tensor& maps, int64_t D, const torch::Tensor& p3D,
                                    const torch::Tensor& f, const torch::Tensor& wg, const torch::Tensor& cam,
                                    const torch::Tensor& T_init, int64_t iterations, double lam, int64_t robust,
                                    double scale, int64_t min_points, bool early_stop, double tol_t, double tol_yaw,
                                    bool reduced_eps) {
  check_inputs(maps, p3D, f, wg, cam, D);
  TORCH_CHECK(maps.size(1) == 3 * D + 1, "lm_level: maps must stack F, dF/du, dF/dv and the weight (3 D + 1)");
  const auto maps_cl = channels_last(maps);
  const int64_t B = maps.size(0);
  auto T = T_init.contiguous().clone();
  TORCH_CHECK(T.scalar_type() == maps.scalar_type() && T.dim() == 2 && T.size(0) == B && T.size(1) == 3,
              "lm_level: T [B, 3]");
  auto its = torch::zeros({B}, torch::kLong);
  auto conv = torch::zeros({B}, torch::kBool);
  const Robust rob(robust, scale);
  AT_DISPATCH_FLOATING_TYPES(maps.scalar_type(), "lm_level", [&] {
    scalar_t* Tp = T.data_ptr<scalar_t>();
    int64_t* itp = its.data_ptr<int64_t>();
    bool* cp = conv.data_ptr<bool>();
    at::parallel_for(0, B, 1, [&](int64_t b0, int64_t b1) {
      std::vector<scalar_t> buf;
      for (int64_t b = b0; b < b1; ++b) {
        const auto m = view_of<scalar_t>(maps_cl, p3D, f, wg, cam, D, b);
        scalar_t* t = Tp + 3 * b;
        const double a2 = m.a * m.a, eps = reduced_eps ? kDiagEps : kDiagEps / a2;
        bool converged = false;
        for (int64_t i = 0; i < iterations; ++i) {
          const Sums S = D == 16 ? sums_at<16, false>(m, rob, t[0], t[1], t[2], buf)
                                 : D == 8 ? sums_at<8, false>(m, rob, t[0], t[1], t[2], buf)
                                          : sums_at<0, false>(m, rob, t[0], t[1], t[2], buf);
          // (H + lam diag(H) + eps I) delta = -g, in the reduced units of ReducedSystem.step_system
          const double Hd[6] = {(S.H[0] * (1 + lam) + eps) * a2, S.H[1] * a2, S.H[2] * a2,
                                (S.H[3] * (1 + lam) + eps) * a2, S.H[4] * a2,
                                (S.H[5] * (1 + lam) + eps) * a2};
          const double mg[3] = {-S.g[0] * m.a, -S.g[1] * m.a, -S.g[2] * m.a};
          double delta[3];
          const bool ok = chol_solve3(Hd, mg, delta);
          const bool step = ok && S.n >= min_points;
          if (step) {
            for (int k = 0; k < 3; ++k) t[k] = static_cast<scalar_t>(static_cast<double>(t[k]) + delta[k]);
            ++itp[b];
          }
          const bool small = step && std::hypot(delta[0], delta[1]) < tol_t && std::abs(delta[2]) < tol_yaw;
          if (early_stop) {
            converged = converged || small;
            if (!step || small) break;  // this sample stops (the batch loop goes on for the others)
          } else if (i == iterations - 1) {
            converged = small;
          }
        }
        cp[b] = converged;
      }
    });
  });
  return {T, its, conv};
}

// Sums at T [B, 3] -> [B, 15]: H (3 x 3, row-major), g (3), sum W |r|^2, sum w rho, n (w > 0).
torch::Tensor lm_sums(const torch::Tensor& maps, int64_t D, const torch::Tensor& p3D, const torch::Tensor& f,
                      const torch::Tensor& wg, const torch::Tensor& cam, const torch::Tensor& T_in, int64_t robust,
                      double scale) {
  check_inputs(maps, p3D, f, wg, cam, D);
  TORCH_CHECK(maps.size(1) == 3 * D + 1, "lm_sums: maps must stack F, dF/du, dF/dv and the weight (3 D + 1)");
  const auto maps_cl = channels_last(maps);
  const int64_t B = maps.size(0);
  const auto T = T_in.contiguous();
  TORCH_CHECK(T.scalar_type() == maps.scalar_type() && T.size(0) == B && T.size(1) == 3, "lm_sums: T [B, 3]");
  auto out = torch::zeros({B, 15}, maps.options());
  const Robust rob(robust, scale);
  AT_DISPATCH_FLOATING_TYPES(maps.scalar_type(), "lm_sums", [&] {
    const scalar_t* t = T.data_ptr<scalar_t>();
    scalar_t* o = out.data_ptr<scalar_t>();
    std::vector<scalar_t> buf;
    for (int64_t b = 0; b < B; ++b) {
      const auto m = view_of<scalar_t>(maps_cl, p3D, f, wg, cam, D, b);
      const Sums S = sums_at<0, true>(m, rob, t[3 * b], t[3 * b + 1], t[3 * b + 2], buf);
      const double a2 = m.a * m.a;
      const int idx[9] = {0, 1, 2, 1, 3, 4, 2, 4, 5};
      scalar_t* ob = o + 15 * b;
      for (int k = 0; k < 9; ++k) ob[k] = static_cast<scalar_t>(S.H[idx[k]] * a2);
      for (int k = 0; k < 3; ++k) ob[9 + k] = static_cast<scalar_t>(S.g[k] * m.a);
      ob[12] = static_cast<scalar_t>(S.Ws);
      ob[13] = static_cast<scalar_t>(S.wrho);
      ob[14] = static_cast<scalar_t>(S.npos);
    }
  });
  return out;
}

namespace {

// Lookup tables of one sample for grid_costs. A point's squared residual at map position (u, v) is
// |F(u, v) - f|^2 = |f|^2 - 2 f.F(u, v) + |F(u, v)|^2, with F(u, v) the bilinear mix of the four corner
// pixels (weights a_k): f.F = sum_k a_k f.F_k and |F|^2 = sum_kl a_k a_l F_k.F_l. So a sample needs four
// entries of the dots f_p.F(pixel) (one matrix product [P, D] x [D, pixels] per call) and one cell's corner
// norms, pairwise dots and weight-channel values, instead of four corners' D + 1 channels: the grid visits
// every point at ~900 poses. Everything is in double, with one pixel of zero padding around the map (the
// sampling's zero padding), so that no corner needs a bounds check.
struct GridTables {
  int64_t W2 = 0, N2 = 0, W1 = 0;  // padded row length, padded pixel count, cells per row
  torch::Tensor dots;              // [P, N2] f_p . F(padded pixel)
  const double* dots_p = nullptr;  // its data
  std::vector<double> cells;       // [(h + 1) W1, 16]: norms nw ne sw se, dots nw.ne nw.sw nw.se ne.sw ne.se sw.se,
                                   // weights nw ne sw se, 2 unused
  std::vector<double> ff;          // [P] |f_p|^2

  // point p sampled in the cell whose north-west corner is padded pixel (col, row), at fractions (ax, ay):
  // its weight (the weight channel times wg) and |F - f|^2
  inline void sample(int64_t p, int64_t col, int64_t row, double ax, double ay, double wg, double& weight,
                     double& rr) const {
    const double a0 = (1.0 - ax) * (1.0 - ay), a1 = ax * (1.0 - ay), a2 = (1.0 - ax) * ay, a3 = ax * ay;
    const double* r = cells.data() + (row * W1 + col) * 16;
    weight = (a0 * r[10] + a1 * r[11] + a2 * r[12] + a3 * r[13]) * wg;
    const double* dp = dots_p + p * N2 + row * W2 + col;
    const double fF = a0 * dp[0] + a1 * dp[1] + a2 * dp[W2] + a3 * dp[W2 + 1];
    const double FF = a0 * a0 * r[0] + a1 * a1 * r[1] + a2 * a2 * r[2] + a3 * a3 * r[3] +
                      2.0 * (a0 * (a1 * r[4] + a2 * r[5] + a3 * r[6]) + a1 * (a2 * r[7] + a3 * r[8]) + a2 * a3 * r[9]);
    const double e = ff[p] - 2.0 * fF + FF;
    rr = e > 0.0 ? e : 0.0;  // the expansion can round below zero
  }
};

// rho[i] = the robust cost of squared residuals s[i] c^2 (s in units of c^2, the input precision), i < n;
// the Cauchy cost's log1p vectorised over them (float for float maps, whose costs are float)
template <typename scalar_t>
void robust_costs(const Robust& rob, scalar_t* __restrict s, int64_t n, double* __restrict rho) {
  if (rob.kind == 1) {  // Cauchy: c^2 log1p(s)
#pragma omp simd
    for (int64_t i = 0; i < n; ++i) s[i] = log1p_pos(s[i]);
    for (int64_t i = 0; i < n; ++i) rho[i] = rob.c2 * static_cast<double>(s[i]);
  } else {
    for (int64_t i = 0; i < n; ++i) {
      double drho;
      rob.eval(static_cast<double>(s[i]) * rob.c2, rho[i], drho);
    }
  }
}

template <typename scalar_t>
GridTables grid_tables(const View<scalar_t>& m) {
  GridTables t;
  const int64_t h = m.h, w = m.w, D = m.D, P = m.P;
  t.W2 = w + 2;
  t.N2 = (h + 2) * t.W2;
  t.W1 = w + 1;
  auto Fp_t = torch::zeros({t.N2, D}, torch::kFloat64);  // padded features, one pixel per row
  double* Fp = Fp_t.data_ptr<double>();
  std::vector<double> Wp(t.N2, 0.0);
  for (int64_t y = 0; y < h; ++y)
    for (int64_t x = 0; x < w; ++x) {
      const scalar_t* px = m.maps + (y * w + x) * m.C;
      const int64_t i = (y + 1) * t.W2 + x + 1;
      for (int64_t d = 0; d < D; ++d) Fp[i * D + d] = px[d];
      Wp[i] = px[m.C - 1];
    }
  auto f_t = torch::empty({P, D}, torch::kFloat64);
  double* fd = f_t.data_ptr<double>();
  t.ff.assign(P, 0.0);
  for (int64_t p = 0; p < P; ++p)
    for (int64_t d = 0; d < D; ++d) {
      fd[p * D + d] = m.f[p * D + d];
      t.ff[p] += fd[p * D + d] * fd[p * D + d];
    }
  t.dots = torch::mm(f_t, Fp_t.t()).contiguous();
  t.dots_p = t.dots.data_ptr<double>();
  auto dot = [&](int64_t i, int64_t j) {
    const double *a = Fp + i * D, *b = Fp + j * D;
    double s = 0;
    for (int64_t d = 0; d < D; ++d) s += a[d] * b[d];
    return s;
  };
  t.cells.assign((h + 1) * t.W1 * 16, 0.0);
  for (int64_t cy = 0; cy <= h; ++cy)
    for (int64_t cx = 0; cx <= w; ++cx) {
      const int64_t nw = cy * t.W2 + cx, ne = nw + 1, sw = nw + t.W2, se = sw + 1;
      double* r = t.cells.data() + (cy * t.W1 + cx) * 16;
      const int64_t k[4] = {nw, ne, sw, se};
      for (int j = 0; j < 4; ++j) {
        r[j] = dot(k[j], k[j]);
        r[10 + j] = Wp[k[j]];
      }
      r[4] = dot(nw, ne);
      r[5] = dot(nw, sw);
      r[6] = dot(nw, se);
      r[7] = dot(ne, sw);
      r[8] = dot(ne, se);
      r[9] = dot(sw, se);
    }
  return t;
}

// optimizer.grid_costs on one sample: mean weighted robust cost and point count (w > 0) at poses [G, 3],
// from channels [0, D) and the last channel (the weight) of the maps; inside: points outside the image
// (OrthoCamera.in_image) count as invalid (grad_mode='bilinear'). Points in blocks whose rows of dots stay
// in the cache, every pose per block.
template <typename scalar_t>
void grid_costs_one(const View<scalar_t>& m, const Robust& rob, const scalar_t* poses, int64_t G, bool inside,
                    scalar_t* cost, int64_t* count) {
  const GridTables t = grid_tables(m);
  const int64_t h = m.h, w = m.w, P = m.P;
  constexpr int64_t PB = 16;
  std::vector<double> cs(2 * G), acc(G, 0.0);
  std::vector<int64_t> cnt(G, 0);
  for (int64_t g = 0; g < G; ++g) {
    cs[2 * g] = std::cos(static_cast<double>(poses[3 * g + 2]));
    cs[2 * g + 1] = std::sin(static_cast<double>(poses[3 * g + 2]));
  }
  const double inv_c2 = 1.0 / rob.c2;
  for (int64_t pb = 0; pb < P; pb += PB) {
    const int64_t pe = std::min(pb + PB, P);
    at::parallel_for(0, G, 64, [&](int64_t g0, int64_t g1) {
      scalar_t rs[PB];
      double ws[PB], rho[PB];
      for (int64_t g = g0; g < g1; ++g) {
        const double c = cs[2 * g], sn = cs[2 * g + 1];
        const double tx = static_cast<double>(poses[3 * g]) - m.e0, ty = static_cast<double>(poses[3 * g + 1]) - m.n0;
        int64_t k = 0;
        for (int64_t p = pb; p < pe; ++p) {
          const double wg_p = m.wg[p];
          if (wg_p == 0.0) continue;
          const double p0 = m.p3D[3 * p], p1 = m.p3D[3 * p + 1];
          const double u = m.cu + (tx + c * p0 + sn * p1) * m.a;
          const double v = m.cv - (ty + sn * p0 - c * p1) * m.a;
          if (inside && !(u >= -0.5 && u <= w - 0.5 && v >= -0.5 && v <= h - 0.5)) continue;
          if (!(u > -1.0 && u < static_cast<double>(w) && v > -1.0 && v < static_cast<double>(h))) continue;
          const double fu = std::floor(u), fv = std::floor(v);
          double wv, rr;
          t.sample(p, static_cast<int64_t>(fu) + 1, static_cast<int64_t>(fv) + 1, u - fu, v - fv, wg_p, wv, rr);
          if (wv == 0.0) continue;
          rs[k] = static_cast<scalar_t>(rr * inv_c2);
          ws[k++] = wv;
        }
        robust_costs(rob, rs, k, rho);
        for (int64_t i = 0; i < k; ++i) {
          acc[g] += ws[i] * rho[i];
          cnt[g] += ws[i] > 0.0;
        }
      }
    });
  }
  for (int64_t g = 0; g < G; ++g) {
    cost[g] = static_cast<scalar_t>(acc[g] / static_cast<double>(cnt[g] > 1 ? cnt[g] : 1));
    count[g] = cnt[g];
  }
}

// grid_costs_one on a product grid (optimizer.pose_grid): pose (i, j, k) at index (i ny + j) nk + k has
// the x of its i, the y of its j and the yaw of its k. Per yaw and point the map offset is rotated once,
// and the pixel columns and rows of the nx and ny positions are found once; each of the nx ny samples is
// then a cell lookup. The samples of one yaw and point go through the robust cost together.
template <typename scalar_t>
void grid_costs_product_one(const View<scalar_t>& m, const Robust& rob, const scalar_t* poses, int64_t nx, int64_t ny,
                            int64_t nk, bool inside, scalar_t* cost, int64_t* count) {
  const int64_t h = m.h, w = m.w, P = m.P, G = nx * ny * nk, S = nx * ny;
  std::vector<double> xs(nx), ys(ny), yaw(nk), acc(G, 0.0);
  std::vector<int64_t> cnt(G, 0);
  for (int64_t i = 0; i < nx; ++i) xs[i] = static_cast<double>(poses[3 * (i * ny * nk)]) - m.e0;
  for (int64_t j = 0; j < ny; ++j) ys[j] = static_cast<double>(poses[3 * (j * nk) + 1]) - m.n0;
  for (int64_t k = 0; k < nk; ++k) yaw[k] = static_cast<double>(poses[3 * k + 2]);
  for (int64_t g = 0; g < G; ++g) {  // the poses must be the product grid the shape says
    const int64_t i = g / (ny * nk), j = (g / nk) % ny, k = g % nk;
    TORCH_CHECK(poses[3 * g] == poses[3 * (i * ny * nk)] && poses[3 * g + 1] == poses[3 * (j * nk) + 1] &&
                    poses[3 * g + 2] == poses[3 * k + 2],
                "grid_costs: the poses are not the product grid of the given shape");
  }
  const GridTables t = grid_tables(m);
  const double inv_c2 = 1.0 / rob.c2;
  at::parallel_for(0, nk, 1, [&](int64_t k0, int64_t k1) {
    std::vector<double> ax(nx), ay(ny), ws(S), rho(S);
    std::vector<scalar_t> rs(S);
    std::vector<int64_t> col(nx), row(ny), gi(S);
    for (int64_t k = k0; k < k1; ++k) {
      const double c = std::cos(yaw[k]), sn = std::sin(yaw[k]);
      for (int64_t p = 0; p < P; ++p) {
        const double wg_p = m.wg[p];
        if (wg_p == 0.0) continue;
        const double p0 = m.p3D[3 * p], p1 = m.p3D[3 * p + 1];
        const double dE = c * p0 + sn * p1, dN = sn * p0 - c * p1;
        for (int64_t i = 0; i < nx; ++i) {  // padded column (-1: no sample) and fraction of each x
          const double u = m.cu + (xs[i] + dE) * m.a;
          const bool ok = (!inside || (u >= -0.5 && u <= w - 0.5)) && u > -1.0 && u < static_cast<double>(w);
          const double fu = ok ? std::floor(u) : 0.0;
          col[i] = ok ? static_cast<int64_t>(fu) + 1 : -1;
          ax[i] = u - fu;
        }
        for (int64_t j = 0; j < ny; ++j) {
          const double v = m.cv - (ys[j] + dN) * m.a;
          const bool ok = (!inside || (v >= -0.5 && v <= h - 0.5)) && v > -1.0 && v < static_cast<double>(h);
          const double fv = ok ? std::floor(v) : 0.0;
          row[j] = ok ? static_cast<int64_t>(fv) + 1 : -1;
          ay[j] = v - fv;
        }
        int64_t q = 0;
        for (int64_t i = 0; i < nx; ++i) {
          if (col[i] < 0) continue;
          for (int64_t j = 0; j < ny; ++j) {
            if (row[j] < 0) continue;
            double wv, rr;
            t.sample(p, col[i], row[j], ax[i], ay[j], wg_p, wv, rr);
            if (wv == 0.0) continue;
            rs[q] = static_cast<scalar_t>(rr * inv_c2);
            ws[q] = wv;
            gi[q++] = (i * ny + j) * nk + k;
          }
        }
        robust_costs(rob, rs.data(), q, rho.data());
        for (int64_t e = 0; e < q; ++e) {
          acc[gi[e]] += ws[e] * rho[e];
          cnt[gi[e]] += ws[e] > 0.0;
        }
      }
    }
  });
  for (int64_t g = 0; g < G; ++g) {
    cost[g] = static_cast<scalar_t>(acc[g] / static_cast<double>(cnt[g] > 1 ? cnt[g] : 1));
    count[g] = cnt[g];
  }
}

}  // namespace

// optimizer.grid_costs: mean weighted robust cost and point count (w > 0) at poses [B, G, 3] (grid_costs_one),
// or on the product grid of shape (nx, ny, nyaw) that the poses are (grid_costs_product_one; checked).
std::vector<torch::Tensor> grid_costs(const torch::Tensor& maps, int64_t D, const torch::Tensor& p3D,
                                      const torch::Tensor& f, const torch::Tensor& wg, const torch::Tensor& cam,
                                      const torch::Tensor& poses_in, int64_t robust, double scale, bool inside,
                                      const std::vector<int64_t>& shape) {
  check_inputs(maps, p3D, f, wg, cam, D);
  const auto maps_cl = channels_last(maps);
  const int64_t B = maps.size(0);
  const auto poses = poses_in.contiguous();
  TORCH_CHECK(poses.scalar_type() == maps.scalar_type() && poses.dim() == 3 && poses.size(0) == B &&
                  poses.size(2) == 3, "grid_costs: poses [B, G, 3]");
  const int64_t G = poses.size(1);
  TORCH_CHECK(shape.empty() || (shape.size() == 3 && shape[0] * shape[1] * shape[2] == G),
              "grid_costs: shape (nx, ny, nyaw) with nx ny nyaw = G");
  auto cost = torch::zeros({B, G}, maps.options());
  auto count = torch::zeros({B, G}, torch::kLong);
  const Robust rob(robust, scale);
  AT_DISPATCH_FLOATING_TYPES(maps.scalar_type(), "grid_costs", [&] {
    for (int64_t b = 0; b < B; ++b) {
      const auto m = view_of<scalar_t>(maps_cl, p3D, f, wg, cam, D, b);
      const scalar_t* pb = poses.data_ptr<scalar_t>() + b * G * 3;
      if (shape.empty()) {
        grid_costs_one(m, rob, pb, G, inside, cost.data_ptr<scalar_t>() + b * G, count.data_ptr<int64_t>() + b * G);
      } else {
        grid_costs_product_one(m, rob, pb, shape[0], shape[1], shape[2], inside, cost.data_ptr<scalar_t>() + b * G,
                               count.data_ptr<int64_t>() + b * G);
      }
    }
  });
  return {cost, count};
}

// unet_kernels.cpp
torch::Tensor group_norm_relu_(torch::Tensor x, int64_t G, const torch::Tensor& weight, const torch::Tensor& bias,
                               double eps);
torch::Tensor upsample_cat(const torch::Tensor& y, const torch::Tensor& skip);
std::vector<torch::Tensor> level_heads(const torch::Tensor& x, const torch::Tensor& Wf, const torch::Tensor& bf,
                                       const torch::Tensor& Wc, const torch::Tensor& bc);
torch::Tensor cat_channels_last(const std::vector<torch::Tensor>& parts);
torch::Tensor satellite_input(const torch::Tensor& image, const torch::Tensor& east, const torch::Tensor& north,
                              const torch::Tensor& cos_sin, double max_distance, double sat_height, double eps);

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("sat_level", &sat_level, "channels-last satellite maps of one level (optimizer.make_sat_level)");
  m.def("lm_level", &lm_level, "LM loop of one level (optimizer.optimize_level)");
  m.def("lm_sums", &lm_sums, "Gauss-Newton sums at a pose (H, g, sum W s, sum w rho, n)");
  m.def("grid_costs", &grid_costs, "mean robust cost over a pose grid (optimizer.grid_costs)");
  m.def("group_norm_relu_", &group_norm_relu_, "in place relu(group_norm(x)) of a channels-last tensor");
  m.def("upsample_cat", &upsample_cat, "channels-last cat([bilinear upsample of y to skip's size, skip], 1)");
  m.def("level_heads", &level_heads, "the feature and confidence heads of one level in one pass");
  m.def("cat_channels_last", &cat_channels_last, "torch.cat(parts, 1) written channels-last");
  m.def("satellite_input", &satellite_input, "the satellite patch and its embedding, channels-last");
}
