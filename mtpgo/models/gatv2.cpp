// The GATv2 attention of a GAT+ layer over dense slot pairs, forward and backward
// (mtpgo.models.native; the formulas are those of mtpgo.models.network.GATPlus.forward):
//
//   score[s, i, j, h] = sum_c att[h, c] LeakyReLU(x_l[s, j, h, c] + x_r[s, i, h, c]
//                                                + w[s, i, j] w_edge[h, c])
//   alpha[s, i, j, h] = exp(score - max_j score) / (sum_j exp(score - max_j score) + 1e-16) over the
//                       neighbours j of i (mask[s, i, j]), 0 elsewhere
//   out[s, i, c]      = mean_h sum_j alpha[s, i, j, h] x_l[s, j, h, c]
//
// One scene at a time (scenes in parallel, at::parallel_for): the logits, the softmax and the
// aggregation of a scene stay in cache, and the backward recomputes each pair's pre-activation
// instead of reading an (S, A, A, heads, C) tensor back from memory. The per-scene partial sums of the
// two parameter gradients are added up at the end.
#include <ATen/Parallel.h>
#include <torch/extension.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <tuple>
#include <vector>

namespace {

constexpr double kEps = 1e-16;  // in the softmax's denominator, as PyG's softmax

template <typename T>
struct Dims {
  int64_t S, A, H, C;
  T slope;
  int64_t node(int64_t s, int64_t a, int64_t h) const { return ((s * A + a) * H + h) * C; }
  int64_t pair(int64_t s, int64_t i, int64_t j) const { return (s * A + i) * A + j; }
};

template <typename T>
void forward_kernel(const Dims<T>& d, const T* xl, const T* xr, const T* w, const bool* mask,
                    const T* we, const T* att, T* out, T* alpha) {
  const T inv_heads = T(1) / T(d.H);
  at::parallel_for(0, d.S, 1, [&](int64_t s0, int64_t s1) {
    std::vector<T> score(d.A);
    for (int64_t s = s0; s < s1; ++s) {
      std::fill(out + s * d.A * d.C, out + (s + 1) * d.A * d.C, T(0));
      for (int64_t i = 0; i < d.A; ++i) {
        T* o = out + (s * d.A + i) * d.C;
        for (int64_t h = 0; h < d.H; ++h) {
          const T* r = xr + d.node(s, i, h);
          const T* th = we + h * d.C;
          const T* a = att + h * d.C;
          T top = -std::numeric_limits<T>::infinity();
          for (int64_t j = 0; j < d.A; ++j) {
            if (!mask[d.pair(s, i, j)]) continue;
            const T* l = xl + d.node(s, j, h);
            const T wij = w[d.pair(s, i, j)];
            T acc = 0;
#pragma omp simd reduction(+ : acc)
            for (int64_t c = 0; c < d.C; ++c) {
              const T e = l[c] + r[c] + wij * th[c];
              acc += a[c] * (e > 0 ? e : d.slope * e);
            }
            score[j] = acc;
            top = std::max(top, acc);
          }
          T total = 0;
          for (int64_t j = 0; j < d.A; ++j) {
            score[j] = mask[d.pair(s, i, j)] ? std::exp(score[j] - top) : T(0);
            total += score[j];
          }
          const T inv = T(1) / (total + T(kEps));
          for (int64_t j = 0; j < d.A; ++j) {
            const T al = score[j] * inv;
            alpha[d.pair(s, i, j) * d.H + h] = al;
            if (al == 0) continue;
            const T* l = xl + d.node(s, j, h);
            const T f = al * inv_heads;
#pragma omp simd
            for (int64_t c = 0; c < d.C; ++c) o[c] += f * l[c];
          }
        }
      }
    }
  });
}

template <typename T>
void backward_kernel(const Dims<T>& d, const T* grad, const T* xl, const T* xr, const T* w,
                     const T* we, const T* att, const T* alpha, T* gxl, T* gxr, T* gw, T* pe,
                     T* pa) {
  const T inv_heads = T(1) / T(d.H);
  at::parallel_for(0, d.S, 1, [&](int64_t s0, int64_t s1) {
    std::vector<T> dalpha(d.A);
    for (int64_t s = s0; s < s1; ++s) {
      // this scene's gradient rows start at zero (zeroed here, in cache, not in a pass of their own)
      const int64_t rows = d.A * d.H * d.C;
      std::fill(gxl + s * rows, gxl + (s + 1) * rows, T(0));
      std::fill(gxr + s * rows, gxr + (s + 1) * rows, T(0));
      std::fill(gw + s * d.A * d.A, gw + (s + 1) * d.A * d.A, T(0));
      T* pe_s = pe + s * d.H * d.C;
      T* pa_s = pa + s * d.H * d.C;
      std::fill(pe_s, pe_s + d.H * d.C, T(0));
      std::fill(pa_s, pa_s + d.H * d.C, T(0));
      for (int64_t i = 0; i < d.A; ++i) {
        const T* g = grad + (s * d.A + i) * d.C;
        for (int64_t h = 0; h < d.H; ++h) {
          // the aggregation: d alpha_ij = <g_i, x_l_j> / H, d x_l_j += alpha_ij g_i / H
          T dot_sum = 0;
          for (int64_t j = 0; j < d.A; ++j) {
            const T al = alpha[d.pair(s, i, j) * d.H + h];
            dalpha[j] = 0;
            if (al == 0) continue;  // no edge (or an underflow): nothing flows back
            const T* l = xl + d.node(s, j, h);
            T* gl = gxl + d.node(s, j, h);
            const T f = al * inv_heads;
            T dot = 0;
#pragma omp simd reduction(+ : dot)
            for (int64_t c = 0; c < d.C; ++c) {
              dot += g[c] * l[c];
              gl[c] += f * g[c];
            }
            dalpha[j] = dot * inv_heads;
            dot_sum += al * dalpha[j];
          }
          // the softmax, then the logits: each pair's pre-activation recomputed
          const T* r = xr + d.node(s, i, h);
          T* gr = gxr + d.node(s, i, h);
          const T* th = we + h * d.C;
          const T* a = att + h * d.C;
          T* ph = pe_s + h * d.C;
          T* qh = pa_s + h * d.C;
          for (int64_t j = 0; j < d.A; ++j) {
            const T al = alpha[d.pair(s, i, j) * d.H + h];
            const T gs = al * (dalpha[j] - dot_sum);
            if (gs == 0) continue;
            const T* l = xl + d.node(s, j, h);
            T* gl = gxl + d.node(s, j, h);
            const T wij = w[d.pair(s, i, j)];
            T accw = 0;
#pragma omp simd reduction(+ : accw)
            for (int64_t c = 0; c < d.C; ++c) {
              const T e = l[c] + r[c] + wij * th[c];
              const bool positive = e > 0;
              const T ge = positive ? gs : d.slope * gs;  // d score / d pre-activation, times att
              const T ga = ge * a[c];
              gl[c] += ga;
              gr[c] += ga;
              accw += ga * th[c];
              ph[c] += ge * wij;
              qh[c] += gs * (positive ? e : d.slope * e);
            }
            gw[d.pair(s, i, j)] += accw;
          }
        }
      }
    }
  });
}

template <typename T>
Dims<T> dims(const at::Tensor& xl, double slope) {
  return {xl.size(0), xl.size(1), xl.size(2), xl.size(3), static_cast<T>(slope)};
}

std::tuple<at::Tensor, at::Tensor> attend(const at::Tensor& x_l, const at::Tensor& x_r,
                                          const at::Tensor& weight, const at::Tensor& mask,
                                          const at::Tensor& w_edge, const at::Tensor& att,
                                          double slope) {
  TORCH_CHECK(x_l.dim() == 4 && x_r.sizes() == x_l.sizes(), "x_l, x_r: (S, A, heads, C)");
  TORCH_CHECK(mask.scalar_type() == at::kBool, "mask: bool");
  auto xl = x_l.contiguous(), xr = x_r.contiguous(), w = weight.contiguous();
  auto m = mask.contiguous(), we = w_edge.contiguous(), a = att.contiguous();
  const int64_t S = xl.size(0), A = xl.size(1), H = xl.size(2), C = xl.size(3);
  auto out = at::empty({S, A, C}, xl.options());
  auto alpha = at::empty({S, A, A, H}, xl.options());
  AT_DISPATCH_FLOATING_TYPES(xl.scalar_type(), "mtpgo_gatv2_attend", [&] {
    forward_kernel<scalar_t>(dims<scalar_t>(xl, slope), xl.data_ptr<scalar_t>(),
                             xr.data_ptr<scalar_t>(), w.data_ptr<scalar_t>(), m.data_ptr<bool>(),
                             we.data_ptr<scalar_t>(), a.data_ptr<scalar_t>(),
                             out.data_ptr<scalar_t>(), alpha.data_ptr<scalar_t>());
  });
  return {out, alpha};
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> attend_backward(
    const at::Tensor& grad, const at::Tensor& x_l, const at::Tensor& x_r, const at::Tensor& weight,
    const at::Tensor& w_edge, const at::Tensor& att, const at::Tensor& alpha, double slope) {
  auto g = grad.contiguous(), xl = x_l.contiguous(), xr = x_r.contiguous(), w = weight.contiguous();
  auto we = w_edge.contiguous(), a = att.contiguous(), al = alpha.contiguous();
  const int64_t S = xl.size(0), H = xl.size(2), C = xl.size(3);
  auto gxl = at::empty_like(xl), gxr = at::empty_like(xr), gw = at::empty_like(w);
  auto pe = at::empty({S, H, C}, xl.options()), pa = at::empty({S, H, C}, xl.options());
  AT_DISPATCH_FLOATING_TYPES(xl.scalar_type(), "mtpgo_gatv2_attend_backward", [&] {
    backward_kernel<scalar_t>(dims<scalar_t>(xl, slope), g.data_ptr<scalar_t>(),
                              xl.data_ptr<scalar_t>(), xr.data_ptr<scalar_t>(),
                              w.data_ptr<scalar_t>(), we.data_ptr<scalar_t>(),
                              a.data_ptr<scalar_t>(), al.data_ptr<scalar_t>(),
                              gxl.data_ptr<scalar_t>(), gxr.data_ptr<scalar_t>(),
                              gw.data_ptr<scalar_t>(), pe.data_ptr<scalar_t>(),
                              pa.data_ptr<scalar_t>());
  });
  // the kernel summed g D w and g LeakyReLU(e) per scene: d w_edge = att * sum_s, d att = sum_s
  return {gxl, gxr, gw, a.view(w_edge.sizes()) * pe.sum(0).view(w_edge.sizes()),
          pa.sum(0).view(att.sizes())};
}

}  // namespace

TORCH_LIBRARY(mtpgo, m) {
  m.def(
      "gatv2_attend(Tensor x_l, Tensor x_r, Tensor weight, Tensor mask, Tensor w_edge, Tensor att,"
      " float slope) -> (Tensor, Tensor)");
  m.def(
      "gatv2_attend_backward(Tensor grad, Tensor x_l, Tensor x_r, Tensor weight, Tensor w_edge,"
      " Tensor att, Tensor alpha, float slope) -> (Tensor, Tensor, Tensor, Tensor, Tensor)");
}

TORCH_LIBRARY_IMPL(mtpgo, CPU, m) {
  m.impl("gatv2_attend", &attend);
  m.impl("gatv2_attend_backward", &attend_backward);
}
