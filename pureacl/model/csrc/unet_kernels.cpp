// Glue kernels of the U-Net's inference pass (pureacl/model/backbone.py, UNet.forward without
// gradients on a CPU), on channels-last tensors ([B, H, W, C] in memory), so that everything between
// two convolutions is one pass over the activations:
//   group_norm_relu_   GroupNorm and the ReLU after it, in place (statistics summed in double);
//   upsample_cat       bilinear upsampling (align_corners=False, to the skip's size) written straight
//                      into the concatenation [up(y), skip] that the decoder convolution reads;
//   level_heads        both heads of an output level (the 1x1 features, made unit, and the 3x3
//                      confidences with their sigmoid) as one matrix product per pixel;
//   cat_channels_last  the input's concatenation [image, embedding] written channels-last;
//   satellite_input    the satellite patch and its embedding computed into that input in one pass.
// Each equals its PyTorch composition to float rounding (tests/model/test_unet_fast.py).
#include <torch/extension.h>

#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <vector>

#if defined(__AVX2__) && defined(__FMA__)
#include <immintrin.h>
#endif

namespace {

void check_cl(const torch::Tensor& x, const char* name) {
  TORCH_CHECK(x.device().is_cpu() && x.dim() == 4 && x.is_contiguous(at::MemoryFormat::ChannelsLast), name,
              ": a 4-D channels-last CPU tensor is required");
}

// Chunks of [0, n) for the per-thread partial sums (a fixed split: the result does not depend on timing).
inline int64_t num_chunks(int64_t n) { return std::max<int64_t>(1, std::min<int64_t>(at::get_num_threads(), n / 1024)); }

}  // namespace

template <typename scalar_t>
void group_norm_relu_impl(scalar_t* base, int64_t B, int64_t C, int64_t HW, int64_t G, const double* wp,
                          const double* bp, double eps) {
  const int64_t Cg = C / G, nk = num_chunks(HW);
  for (int64_t b = 0; b < B; ++b) {
    scalar_t* xb = base + b * HW * C;
    std::vector<double> part(nk * 2 * C, 0.0);  // per chunk: sums, then sums of squares, per channel
    at::parallel_for(0, nk, 1, [&](int64_t k0, int64_t k1) {
      for (int64_t k = k0; k < k1; ++k) {
        double* s = part.data() + k * 2 * C;
        double* q = s + C;
        for (int64_t i = HW * k / nk; i < HW * (k + 1) / nk; ++i) {
          const scalar_t* px = xb + i * C;
#pragma omp simd
          for (int64_t c = 0; c < C; ++c) {
            const double v = px[c];
            s[c] += v;
            q[c] += v * v;
          }
        }
      }
    });
    std::vector<scalar_t> a(C), off(C);
    for (int64_t g = 0; g < G; ++g) {
      double s = 0, q = 0;
      for (int64_t k = 0; k < nk; ++k)
        for (int64_t c = g * Cg; c < (g + 1) * Cg; ++c) {
          s += part[k * 2 * C + c];
          q += part[k * 2 * C + C + c];
        }
      const double n = static_cast<double>(HW * Cg), mean = s / n, var = std::max(q / n - mean * mean, 0.0);
      const double rstd = 1.0 / std::sqrt(var + eps);
      for (int64_t c = g * Cg; c < (g + 1) * Cg; ++c) {
        a[c] = static_cast<scalar_t>(rstd * wp[c]);
        off[c] = static_cast<scalar_t>(bp[c] - mean * rstd * wp[c]);
      }
    }
    const scalar_t* ap = a.data();
    const scalar_t* op = off.data();
    at::parallel_for(0, HW, 256, [&](int64_t i0, int64_t i1) {
      for (int64_t i = i0; i < i1; ++i) {
        scalar_t* px = xb + i * C;
#pragma omp simd
        for (int64_t c = 0; c < C; ++c) {
          const scalar_t v = px[c] * ap[c] + op[c];
          px[c] = v > scalar_t(0) ? v : scalar_t(0);
        }
      }
    });
  }
}

torch::Tensor group_norm_relu_(torch::Tensor x, int64_t G, const torch::Tensor& weight, const torch::Tensor& bias,
                               double eps) {
  check_cl(x, "group_norm_relu_");
  const int64_t B = x.size(0), C = x.size(1), HW = x.size(2) * x.size(3);
  TORCH_CHECK(G > 0 && C % G == 0 && weight.numel() == C && bias.numel() == C, "group_norm_relu_: groups/affine");
  const auto w = weight.to(torch::kDouble).contiguous(), bv = bias.to(torch::kDouble).contiguous();
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "group_norm_relu_", [&] {
    group_norm_relu_impl<scalar_t>(x.data_ptr<scalar_t>(), B, C, HW, G, w.data_ptr<double>(), bv.data_ptr<double>(),
                                   eps);
  });
  return x;
}

// source index and weights of output index dst, as torch computes them (area_pixel_compute_source_index)
template <typename opmath_t>
inline void source_index(int64_t dst, int64_t in, int64_t outn, int64_t& i0, int64_t& step, opmath_t& l1) {
  const opmath_t scale = static_cast<opmath_t>(in) / static_cast<opmath_t>(outn);
  opmath_t s = scale * (static_cast<opmath_t>(dst) + opmath_t(0.5)) - opmath_t(0.5);
  s = s < opmath_t(0) ? opmath_t(0) : s;
  i0 = std::min(static_cast<int64_t>(s), in - 1);
  step = i0 < in - 1 ? 1 : 0;
  l1 = s - static_cast<opmath_t>(i0);
}

template <typename scalar_t>
void upsample_cat_impl(const scalar_t* yp, const scalar_t* sp, scalar_t* o, int64_t B, int64_t C1, int64_t h,
                       int64_t w, int64_t C2, int64_t H, int64_t W) {
  using opmath_t = at::opmath_type<scalar_t>;
  const int64_t C = C1 + C2;
  std::vector<int64_t> x0(W), xs(W);
  std::vector<opmath_t> lx1(W);
  for (int64_t X = 0; X < W; ++X) source_index<opmath_t>(X, w, W, x0[X], xs[X], lx1[X]);
  at::parallel_for(0, B * H, 4, [&](int64_t r0, int64_t r1) {
    for (int64_t r = r0; r < r1; ++r) {
      const int64_t b = r / H, Y = r % H;
      int64_t y0, ys;
      opmath_t ly1;
      source_index<opmath_t>(Y, h, H, y0, ys, ly1);
      const opmath_t ly0 = opmath_t(1) - ly1;
      const scalar_t* row0 = yp + ((b * h + y0) * w) * C1;
      const scalar_t* row1 = row0 + ys * w * C1;
      const scalar_t* srow = sp + ((b * H + Y) * W) * C2;
      scalar_t* orow = o + ((b * H + Y) * W) * C;
      for (int64_t X = 0; X < W; ++X) {
        const opmath_t l1 = lx1[X], l0 = opmath_t(1) - l1;
        const opmath_t w00 = ly0 * l0, w01 = ly0 * l1, w10 = ly1 * l0, w11 = ly1 * l1;
        const scalar_t *p00 = row0 + x0[X] * C1, *p01 = p00 + xs[X] * C1;
        const scalar_t *p10 = row1 + x0[X] * C1, *p11 = p10 + xs[X] * C1;
        scalar_t* px = orow + X * C;
#pragma omp simd
        for (int64_t c = 0; c < C1; ++c)
          px[c] = static_cast<scalar_t>(w00 * p00[c] + w01 * p01[c] + w10 * p10[c] + w11 * p11[c]);
        const scalar_t* sx = srow + X * C2;
#pragma omp simd
        for (int64_t c = 0; c < C2; ++c) px[C1 + c] = sx[c];
      }
    }
  });
}

torch::Tensor upsample_cat(const torch::Tensor& y, const torch::Tensor& skip) {
  check_cl(y, "upsample_cat (y)");
  check_cl(skip, "upsample_cat (skip)");
  TORCH_CHECK(y.size(0) == skip.size(0) && y.scalar_type() == skip.scalar_type(), "upsample_cat: batch/dtype");
  const int64_t B = y.size(0), C1 = y.size(1), C2 = skip.size(1), H = skip.size(2), W = skip.size(3);
  auto out = torch::empty({B, C1 + C2, H, W}, y.options().memory_format(at::MemoryFormat::ChannelsLast));
  AT_DISPATCH_FLOATING_TYPES(y.scalar_type(), "upsample_cat", [&] {
    upsample_cat_impl<scalar_t>(y.data_ptr<scalar_t>(), skip.data_ptr<scalar_t>(), out.data_ptr<scalar_t>(), B, C1,
                                y.size(2), y.size(3), C2, H, W);
  });
  return out;
}

// The two heads of one output level in one pass over their channels-last input x [B, C, H, W]:
//   feat = unit_channels(conv1x1(x; Wf [D, C, 1, 1], bf)), [B, D, H, W] written channels-last (the layout
//          sat_level reads);
//   conf = sigmoid(-conv3x3(x; Wc [K, C, 3, 3], bc, padding 1)), channels-first [B, K, H, W].
// Both are one matrix product per pixel, x[p] (C) times [C, D + 9 K]: the feature head's D outputs and,
// for each confidence k and tap t = 3 dy + dx, the tap's contribution Z[9 k + t][p] = Wc[k, :, dy, dx] . x[p]
// (kept channels-first); a confidence is then the sum of its nine taps' Z at the shifted pixels (zero
// outside the image). Equal to the two convolutions to float rounding.
namespace {

// acc[0, NO) = x[0, C) times Wt [C, NO] for two pixels at once (x0, x1); NOT: NO at compile time (0: NO_rt)
template <int NOT, typename scalar_t>
inline void pixel_pair_product(const scalar_t* __restrict x0, const scalar_t* __restrict x1,
                               const scalar_t* __restrict Wt, int64_t C, int64_t NO_rt, scalar_t* __restrict a0,
                               scalar_t* __restrict a1) {
  const int64_t NO = NOT > 0 ? NOT : NO_rt;
  constexpr int64_t kLocal = NOT > 0 ? NOT : 1;
  scalar_t s0[kLocal], s1[kLocal];
  scalar_t* __restrict q0 = NOT > 0 ? s0 : a0;
  scalar_t* __restrict q1 = NOT > 0 ? s1 : a1;
#pragma omp simd
  for (int64_t o = 0; o < NO; ++o) q0[o] = q1[o] = scalar_t(0);
  for (int64_t c = 0; c < C; ++c) {
    const scalar_t u = x0[c], v = x1[c];
    const scalar_t* __restrict wr = Wt + c * NO;
#pragma omp simd
    for (int64_t o = 0; o < NO; ++o) {
      q0[o] += u * wr[o];
      q1[o] += v * wr[o];
    }
  }
  if (NOT > 0) {
    for (int64_t o = 0; o < NO; ++o) {
      a0[o] = q0[o];
      a1[o] = q1[o];
    }
  }
}

#if defined(__AVX2__) && defined(__FMA__)
// pixel_pair_product for float and NO = 40 (the shipped heads: D = 16, K = 2) with the ten accumulators in
// registers (GCC spills the generic loop's)
template <>
inline void pixel_pair_product<40, float>(const float* __restrict x0, const float* __restrict x1,
                                          const float* __restrict Wt, int64_t C, int64_t, float* __restrict a0,
                                          float* __restrict a1) {
  __m256 p[5], q[5];
  for (int o = 0; o < 5; ++o) p[o] = q[o] = _mm256_setzero_ps();
  for (int64_t c = 0; c < C; ++c) {
    const __m256 u = _mm256_broadcast_ss(x0 + c), v = _mm256_broadcast_ss(x1 + c);
    const float* w = Wt + c * 40;
    for (int o = 0; o < 5; ++o) {  // unrolled: the ten accumulators stay in registers
      const __m256 wo = _mm256_loadu_ps(w + 8 * o);
      p[o] = _mm256_fmadd_ps(u, wo, p[o]);
      q[o] = _mm256_fmadd_ps(v, wo, q[o]);
    }
  }
  for (int o = 0; o < 5; ++o) {
    _mm256_storeu_ps(a0 + 8 * o, p[o]);
    _mm256_storeu_ps(a1 + 8 * o, q[o]);
  }
}
#endif

// rows [r0, r1) of B H: the unit features into feat ([B, H, W, D]) and the taps into Z [B, 9 K, H, W]
template <int NOT, typename scalar_t>
void level_heads_rows(const scalar_t* xp, const scalar_t* Wt, const scalar_t* bf, int64_t C, int64_t D, int64_t NZ,
                      int64_t NO, int64_t H, int64_t W, int64_t r0, int64_t r1, scalar_t* feat, scalar_t* Z) {
  const int64_t W2 = W + (W & 1);
  std::vector<scalar_t> prod(W2 * NO);  // [W, NO]: the products of one image row
  for (int64_t r = r0; r < r1; ++r) {  // r = b H + y
    const int64_t b = r / H, y = r % H;
    const scalar_t* xr = xp + r * W * C;
    for (int64_t x = 0; x < W; x += 2) {
      const int64_t x1 = x + 1 < W ? x + 1 : x;
      pixel_pair_product<NOT>(xr + x * C, xr + x1 * C, Wt, C, NO, prod.data() + x * NO, prod.data() + (x + 1) * NO);
    }
    scalar_t* __restrict frow = feat + r * W * D;  // channels-last [B, H, W, D]
    for (int64_t x = 0; x < W; ++x) {  // bias, then unit_channels: x * rsqrt(max(|x|^2, 1e-24))
      const scalar_t* __restrict q = prod.data() + x * NO;
      scalar_t* __restrict o = frow + x * D;
      scalar_t s = 0;
#pragma omp simd reduction(+ : s)
      for (int64_t d = 0; d < D; ++d) {
        o[d] = q[d] + bf[d];
        s += o[d] * o[d];
      }
      const scalar_t inv = scalar_t(1) / std::sqrt(std::max(s, static_cast<scalar_t>(1e-24)));
#pragma omp simd
      for (int64_t d = 0; d < D; ++d) o[d] *= inv;
    }
    for (int64_t i = 0; i < NZ; ++i) {
      scalar_t* __restrict o = Z + ((b * NZ + i) * H + y) * W;
      const scalar_t* __restrict q = prod.data() + D + i;
      for (int64_t x = 0; x < W; ++x) o[x] = q[x * NO];
    }
  }
}

// pre-activation of confidence k on one output row: bias plus the nine shifted taps of Z
template <typename scalar_t>
void conf_row(const scalar_t* Zb, int64_t k, int64_t y, int64_t H, int64_t W, scalar_t bias, scalar_t* __restrict o) {
  for (int64_t x = 0; x < W; ++x) o[x] = bias;
  for (int64_t dy = 0; dy < 3; ++dy) {
    const int64_t yy = y + dy - 1;
    if (yy < 0 || yy >= H) continue;
    for (int64_t dx = 0; dx < 3; ++dx) {
      const scalar_t* __restrict z = Zb + ((9 * k + 3 * dy + dx) * H + yy) * W;
      // output x reads input x + dx - 1
      const int64_t lo = dx == 0 ? 1 : 0, hi = dx == 2 ? W - 1 : W;
#pragma omp simd
      for (int64_t x = lo; x < hi; ++x) o[x] += z[x + dx - 1];
    }
  }
}

}  // namespace

std::vector<torch::Tensor> level_heads(const torch::Tensor& x, const torch::Tensor& Wf, const torch::Tensor& bf_in,
                                       const torch::Tensor& Wc, const torch::Tensor& bc_in) {
  check_cl(x, "level_heads");
  const int64_t B = x.size(0), C = x.size(1), H = x.size(2), W = x.size(3), D = Wf.size(0), K = Wc.size(0);
  TORCH_CHECK(Wf.dim() == 4 && Wf.size(1) == C && Wf.size(2) == 1 && Wf.size(3) == 1 && bf_in.numel() == D,
              "level_heads: Wf [D, C, 1, 1], bf [D]");
  TORCH_CHECK(Wc.dim() == 4 && Wc.size(1) == C && Wc.size(2) == 3 && Wc.size(3) == 3 && bc_in.numel() == K,
              "level_heads: Wc [K, C, 3, 3], bc [K]");
  const int64_t NZ = 9 * K, vec = x.scalar_type() == torch::kDouble ? 4 : 8, NO = (D + NZ + vec - 1) / vec * vec;
  // Wt [C, NO]: column d < D the feature head, column D + 9 k + t the confidence head's tap t, then zeros
  auto Wt = torch::zeros({C, NO}, x.options().memory_format(at::MemoryFormat::Contiguous));
  Wt.narrow(1, 0, D).copy_(Wf.reshape({D, C}).t());
  Wt.narrow(1, D, NZ).copy_(Wc.reshape({K, C, 9}).permute({1, 0, 2}).reshape({C, NZ}));
  const auto bf = bf_in.to(x.scalar_type()).contiguous(), bc = bc_in.to(x.scalar_type()).contiguous();
  auto feat = torch::empty({B, D, H, W}, x.options().memory_format(at::MemoryFormat::ChannelsLast));
  auto conf = torch::empty({B, K, H, W}, x.options().memory_format(at::MemoryFormat::Contiguous));
  auto Z = torch::empty({B, NZ, H, W}, conf.options());
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "level_heads", [&] {
    const scalar_t *xp = x.data_ptr<scalar_t>(), *wt = Wt.data_ptr<scalar_t>(), *bfp = bf.data_ptr<scalar_t>();
    scalar_t *fp = feat.data_ptr<scalar_t>(), *zp = Z.data_ptr<scalar_t>(), *cp = conf.data_ptr<scalar_t>();
    at::parallel_for(0, B * H, 4, [&](int64_t r0, int64_t r1) {
      if (NO == 40 && vec == 8) {  // D = 16, K = 2: the shipped heads
        level_heads_rows<40>(xp, wt, bfp, C, D, NZ, NO, H, W, r0, r1, fp, zp);
      } else if (NO == 36 && vec == 4) {
        level_heads_rows<36>(xp, wt, bfp, C, D, NZ, NO, H, W, r0, r1, fp, zp);
      } else {
        level_heads_rows<0>(xp, wt, bfp, C, D, NZ, NO, H, W, r0, r1, fp, zp);
      }
    });
    const scalar_t* bcp = bc.data_ptr<scalar_t>();
    at::parallel_for(0, B * H, 4, [&](int64_t r0, int64_t r1) {
      for (int64_t r = r0; r < r1; ++r) {
        const int64_t b = r / H, y = r % H;
        for (int64_t k = 0; k < K; ++k)
          conf_row(zp + b * NZ * H * W, k, y, H, W, static_cast<scalar_t>(-bcp[k]) * scalar_t(-1),
                   cp + ((b * K + k) * H + y) * W);
      }
    });
  });
  conf.neg_().sigmoid_();  // sigmoid(-a), vectorised
  return {feat, conf};
}

// torch.cat(parts, 1) of channels-first parts [B, C_i, H, W], written channels-last (the layout the first
// convolution reads) in one pass: the input's concatenation and its layout change were two (~0.7 ms per
// front frame).
torch::Tensor cat_channels_last(const std::vector<torch::Tensor>& parts_in) {
  TORCH_CHECK(!parts_in.empty(), "cat_channels_last: no tensors");
  std::vector<torch::Tensor> parts;
  const auto& p0 = parts_in[0];
  int64_t C = 0;
  for (const auto& p : parts_in) {
    TORCH_CHECK(p.device().is_cpu() && p.dim() == 4 && p.size(0) == p0.size(0) && p.size(2) == p0.size(2) &&
                    p.size(3) == p0.size(3) && p.scalar_type() == p0.scalar_type(),
                "cat_channels_last: 4-D CPU tensors of one batch, size and dtype");
    parts.push_back(p.contiguous());
    C += p.size(1);
  }
  const int64_t B = p0.size(0), H = p0.size(2), W = p0.size(3);
  auto out = torch::empty({B, C, H, W}, p0.options().memory_format(at::MemoryFormat::ChannelsLast));
  AT_DISPATCH_FLOATING_TYPES(p0.scalar_type(), "cat_channels_last", [&] {
    scalar_t* o = out.data_ptr<scalar_t>();
    at::parallel_for(0, B * H, 8, [&](int64_t r0, int64_t r1) {
      for (int64_t r = r0; r < r1; ++r) {
        const int64_t b = r / H, y = r % H;
        scalar_t* orow = o + r * W * C;
        int64_t c0 = 0;
        for (const auto& p : parts) {
          const int64_t Ci = p.size(1);
          const scalar_t* src = p.data_ptr<scalar_t>() + (b * Ci * H + y) * W;
          for (int64_t c = 0; c < Ci; ++c) {
            const scalar_t* s = src + c * H * W;
            scalar_t* d = orow + c0 + c;
            for (int64_t x = 0; x < W; ++x) d[x * C] = s[x];
          }
          c0 += Ci;
        }
      }
    });
  });
  return out;
}

namespace {

// heading and scaled distance of one row of the satellite embedding (vectorised; written out interleaved)
template <typename scalar_t>
void satellite_row(const scalar_t* __restrict e, scalar_t n, scalar_t c, scalar_t s, scalar_t max_distance, scalar_t eps,
                   int64_t W, scalar_t* __restrict heading, scalar_t* __restrict dist) {
  const scalar_t ms = -s, sn = s * n, cn = c * n;
#pragma omp simd
  for (int64_t x = 0; x < W; ++x) {
    const scalar_t dx = c * e[x] + sn, dy = ms * e[x] + cn;  // the outer sums of the embedding
    const scalar_t d = std::sqrt(dx * dx + dy * dy);
    heading[x] = dx / (d > eps ? d : eps);
    dist[x] = d / max_distance;
  }
}

}  // namespace

// The satellite U-Net's input in one pass, channels-last [B, 6, H, W]: the patch's RGB and its embedding
// relative to the prior (embedding.satellite_embedding: the body-frame offset of pixel (y, x) is
// (c e_x + s n_y, -s e_x + c n_y) from the column term e [B, W] and the row term n [B, H]; heading
// dx / max(dist, eps), dist / max_distance and the constant height), each as that function computes it.
torch::Tensor satellite_input(const torch::Tensor& image_in, const torch::Tensor& east_in, const torch::Tensor& north_in,
                              const torch::Tensor& cos_sin_in, double max_distance, double sat_height, double eps) {
  TORCH_CHECK(image_in.device().is_cpu() && image_in.dim() == 4 && image_in.size(1) == 3,
              "satellite_input: image [B, 3, H, W] on the CPU");
  const auto image = image_in.contiguous();
  const int64_t B = image.size(0), H = image.size(2), W = image.size(3);
  const auto east = east_in.to(image.scalar_type()).contiguous(), north = north_in.to(image.scalar_type()).contiguous();
  const auto cs = cos_sin_in.to(image.scalar_type()).contiguous();
  TORCH_CHECK(east.numel() == B * W && north.numel() == B * H && cs.numel() == 2 * B, "satellite_input: shapes");
  auto out = torch::empty({B, 6, H, W}, image.options().memory_format(at::MemoryFormat::ChannelsLast));
  AT_DISPATCH_FLOATING_TYPES(image.scalar_type(), "satellite_input", [&] {
    const scalar_t *img = image.data_ptr<scalar_t>(), *ep = east.data_ptr<scalar_t>(), *np = north.data_ptr<scalar_t>();
    const scalar_t* csp = cs.data_ptr<scalar_t>();
    scalar_t* o = out.data_ptr<scalar_t>();
    const scalar_t md = static_cast<scalar_t>(max_distance), sh = static_cast<scalar_t>(sat_height),
                   ev = static_cast<scalar_t>(eps);
    at::parallel_for(0, B * H, 8, [&](int64_t r0, int64_t r1) {
      std::vector<scalar_t> hd(W), ds(W);
      for (int64_t r = r0; r < r1; ++r) {
        const int64_t b = r / H, y = r % H;
        satellite_row(ep + b * W, np[b * H + y], csp[2 * b], csp[2 * b + 1], md, ev, W, hd.data(), ds.data());
        const scalar_t *R = img + (b * 3 * H + y) * W, *G = R + H * W, *Bl = G + H * W;
        scalar_t* px = o + r * W * 6;
        for (int64_t x = 0; x < W; ++x, px += 6) {
          px[0] = R[x];
          px[1] = G[x];
          px[2] = Bl[x];
          px[3] = hd[x];
          px[4] = ds[x];
          px[5] = sh;
        }
      }
    });
  });
  return out;
}
