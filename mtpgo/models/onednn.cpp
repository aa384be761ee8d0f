// The oneDNN product of mtpgo.models.onednn in C++, so that a call costs no Python: a @ b.T of a (M, K)
// and b (N, K) by mkldnn::_linear_pointwise, with its first operand made row-major first. oneDNN
// copies that operand to row-major itself, and the weight gradients pass a transposed one: torch's
// strided copy of a (1200, 192) one took about 190 us; `transposed` tiles it in 16 x 16 blocks
// through SIMD registers (at::vec::transpose_mxn, inductor's own transpose), about 4x faster.
#include <ATen/cpu/vec/vec.h>
#include <ATen/core/dispatch/Dispatcher.h>
#include <torch/extension.h>

#include <string>

namespace {

at::Tensor transposed(const at::Tensor& x) {
  TORCH_CHECK(x.dim() == 2, "transposed: a matrix, got ", x.dim(), " dimensions");
  TORCH_CHECK(x.scalar_type() == at::kFloat && x.device().is_cpu(), "transposed: float32 on CPU");
  const at::Tensor src = x.stride(1) == 1 ? x : x.contiguous();
  const int64_t rows = src.size(0), cols = src.size(1);
  at::Tensor out = at::empty({cols, rows}, src.options());
  if (rows == 0 || cols == 0) {
    return out;
  }
  const float* in = src.data_ptr<float>();
  float* dst = out.data_ptr<float>();
  constexpr int64_t kRows = 256;  // source rows per pass: a (256, cols) panel stays in cache
  for (int64_t r = 0; r < rows; r += kRows) {
    const int m = static_cast<int>(std::min(kRows, rows - r));
    at::vec::transpose_mxn<float>(in + r * src.stride(0), src.stride(0), dst + r, rows, m,
                                  static_cast<int>(cols));
  }
  return out;
}

bool row_major(const at::Tensor& t) { return t.stride(0) == t.size(1) && t.stride(1) == 1; }
bool column_major(const at::Tensor& t) { return t.stride(0) == 1 && t.stride(1) == t.size(0); }

at::Tensor mm_nt(const at::Tensor& a, const at::Tensor& b) {
  TORCH_CHECK(a.dim() == 2 && b.dim() == 2 && a.size(1) == b.size(1), "mm_nt: (M, K) and (N, K) operands");
  static const c10::OperatorHandle linear =
      c10::Dispatcher::singleton().findSchemaOrThrow("mkldnn::_linear_pointwise", "");
  const at::Tensor first = row_major(a) ? a : (column_major(a) ? transposed(a.t()) : a.contiguous());
  const at::Tensor second = row_major(b) || column_major(b) ? b : b.contiguous();
  torch::jit::Stack stack;
  stack.emplace_back(first);
  stack.emplace_back(second);
  stack.emplace_back(c10::IValue());  // no bias
  stack.emplace_back(std::string("none"));
  stack.emplace_back(c10::List<std::optional<at::Scalar>>());
  stack.emplace_back(std::string(""));
  linear.callBoxed(&stack);
  return stack[0].toTensor();
}

}  // namespace

TORCH_LIBRARY_FRAGMENT(mtpgo, m) {
  m.def("transposed(Tensor x) -> Tensor");
  m.def("mm_nt_onednn(Tensor a, Tensor b) -> Tensor");
}

TORCH_LIBRARY_IMPL(mtpgo, CPU, m) {
  m.impl("transposed", &transposed);
  m.impl("mm_nt_onednn", &mm_nt);
}
