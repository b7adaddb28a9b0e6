// Glue kernels of the U-Net's inference pass (pureacl/model/backbone.py, UNet.forward without
// gradients on a CPU), on channels-last tensors ([B, H, W, C] in memory), so that everything between
// two convolutions is one pass over the activations:
//   group_norm_relu_   GroupNorm and the ReLU after it, in place (statistics summed in double);
//   upsample_cat       bilinear upsampling (align_corners=False, to the skip's size) written straight
//                      into the concatenation [up(y), skip] that the decoder convolution reads;
//   unit_channels_nchw the feature head's output scaled to unit norm over channels, written
//                      channels-first (the layout the rest of the model reads).
// Each equals its PyTorch composition to float rounding (tests/model/test_unet_fast.py).
#include <torch/extension.h>

#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <vector>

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

torch::Tensor unit_channels_nchw(const torch::Tensor& f) {
  check_cl(f, "unit_channels_nchw");
  const int64_t B = f.size(0), D = f.size(1), h = f.size(2), w = f.size(3);
  auto out = torch::empty({B, D, h, w}, f.options());
  AT_DISPATCH_FLOATING_TYPES(f.scalar_type(), "unit_channels_nchw", [&] {
    const scalar_t* fp = f.data_ptr<scalar_t>();
    scalar_t* o = out.data_ptr<scalar_t>();
    at::parallel_for(0, B * h, 4, [&](int64_t r0, int64_t r1) {
      std::vector<scalar_t> inv(w);
      for (int64_t r = r0; r < r1; ++r) {
        const int64_t b = r / h, y = r % h;
        const scalar_t* row = fp + r * w * D;
        for (int64_t x = 0; x < w; ++x) {  // x * rsqrt(max(|x|^2, 1e-24)): backbone.unit_channels
          const scalar_t* px = row + x * D;
          scalar_t s = 0;
          for (int64_t d = 0; d < D; ++d) s += px[d] * px[d];
          inv[x] = scalar_t(1) / std::sqrt(std::max(s, static_cast<scalar_t>(1e-24)));
        }
        for (int64_t d = 0; d < D; ++d) {
          scalar_t* orow = o + ((b * D + d) * h + y) * w;
          for (int64_t x = 0; x < w; ++x) orow[x] = row[x * D + d] * inv[x];
        }
      }
    });
  });
  return out;
}
