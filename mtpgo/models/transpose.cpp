// A row-major copy of a float32 matrix's transpose (mtpgo.models.onednn): oneDNN copies the first
// operand of a product to row-major, and the weight gradients' first operand is a transposed
// activation or gradient; torch's strided copy of a (1200, 192) one took about 190 us, this one tiles
// it in 16 x 16 blocks through SIMD registers (at::vec::transpose_mxn, inductor's own transpose).
#include <ATen/cpu/vec/vec.h>
#include <torch/extension.h>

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

}  // namespace

TORCH_LIBRARY_FRAGMENT(mtpgo, m) { m.def("transposed(Tensor x) -> Tensor"); }

TORCH_LIBRARY_IMPL(mtpgo, CPU, m) { m.impl("transposed", &transposed); }
