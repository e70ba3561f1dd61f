#include "learner/dense.h"

#include <algorithm>
#include <cmath>

#if defined(__AVX512F__)
#include <immintrin.h>

#include <Eigen/Core>
#endif

namespace zerog::learner::dense {

#if defined(__AVX512F__)
namespace {

// 2 x 8 accumulators: 16 FMAs per 2 weight loads and 8 broadcasts, enough independent chains to hide the FMA latency
// on both pipes, and 16 registers left for the operands.
constexpr int kTileVectors = 2;
constexpr int kTileCols = 8;

__mmask16 RowMask(int rows) { return rows >= 16 ? __mmask16(0xffff) : __mmask16((1u << rows) - 1); }

// acc[v][j] = sum over p < k of a(16 v + r, p) b(p, j), with a(r, p) = a[p lda + r] and b(p, j) = b[p bp + j bj];
// the last vector's rows beyond `last` read as 0.
template <int MV, int NT>
inline void Accumulate(int k, const float* a, int lda, __mmask16 last, const float* b, int bp, int bj,
                       __m512 (&acc)[MV][NT]) {
#pragma GCC unroll 8
  for (int v = 0; v < MV; ++v)
#pragma GCC unroll 8
    for (int j = 0; j < NT; ++j) acc[v][j] = _mm512_setzero_ps();
  for (int p = 0; p < k; ++p) {
    __m512 av[MV];
#pragma GCC unroll 8
    for (int v = 0; v < MV; ++v)
      av[v] = v + 1 < MV ? _mm512_loadu_ps(a + p * lda + 16 * v) : _mm512_maskz_loadu_ps(last, a + p * lda + 16 * v);
    const float* bp_row = b + p * bp;
#pragma GCC unroll 8
    for (int j = 0; j < NT; ++j) {
      const __m512 bv = _mm512_set1_ps(bp_row[j * bj]);
#pragma GCC unroll 8
      for (int v = 0; v < MV; ++v) acc[v][j] = _mm512_fmadd_ps(av[v], bv, acc[v][j]);
    }
  }
}

// Calls tile.template operator()<MV, NT>(m0, j0, rows) over every tile of a rows x cols output.
template <typename Tile>
void ForEachTile(int rows, int cols, Tile&& tile) {
  for (int j0 = 0; j0 < cols; j0 += kTileCols) {
    const int nt = std::min(kTileCols, cols - j0);
    for (int m0 = 0; m0 < rows; m0 += 16 * kTileVectors) {
      const int r = std::min(16 * kTileVectors, rows - m0);
      const bool two = r > 16;
      auto run = [&]<int NT>() {
        if (two) tile.template operator()<2, NT>(m0, j0, r);
        else tile.template operator()<1, NT>(m0, j0, r);
      };
      switch (nt) {
        case 1: run.template operator()<1>(); break;
        case 2: run.template operator()<2>(); break;
        case 3: run.template operator()<3>(); break;
        case 4: run.template operator()<4>(); break;
        case 5: run.template operator()<5>(); break;
        case 6: run.template operator()<6>(); break;
        case 7: run.template operator()<7>(); break;
        default: run.template operator()<8>(); break;
      }
    }
  }
}

}  // namespace

void Forward(const float* w, int ldw, const float* bias, int out, int in, const float* x, int ldx, int n, float* z,
             int ldz, bool tanh) {
  ForEachTile(out, n, [&]<int MV, int NT>(int m0, int j0, int rows) {
    const __mmask16 last = RowMask(rows - 16 * (MV - 1));
    __m512 acc[MV][NT];
    Accumulate<MV, NT>(in, w + m0, ldw, last, x + j0 * ldx, 1, ldx, acc);
    __m512 b[MV];
    for (int v = 0; v < MV; ++v) b[v] = _mm512_maskz_loadu_ps(v + 1 < MV ? __mmask16(0xffff) : last, bias + m0 + 16 * v);
#pragma GCC unroll 8
    for (int j = 0; j < NT; ++j)
#pragma GCC unroll 8
      for (int v = 0; v < MV; ++v) {
        __m512 r = _mm512_add_ps(acc[v][j], b[v]);
        if (tanh) r = Eigen::internal::ptanh(r);
        _mm512_mask_storeu_ps(z + (j0 + j) * ldz + m0 + 16 * v, v + 1 < MV ? __mmask16(0xffff) : last, r);
      }
  });
}

void InputGradient(const float* wt, int ldwt, int in, int out, const float* dz, int lddz, const float* h, int ldh,
                   int n, float* dx, int lddx) {
  ForEachTile(in, n, [&]<int MV, int NT>(int m0, int j0, int rows) {
    const __mmask16 last = RowMask(rows - 16 * (MV - 1));
    __m512 acc[MV][NT];
    Accumulate<MV, NT>(out, wt + m0, ldwt, last, dz + j0 * lddz, 1, lddz, acc);
    const __m512 one = _mm512_set1_ps(1.0f);
#pragma GCC unroll 8
    for (int j = 0; j < NT; ++j)
#pragma GCC unroll 8
      for (int v = 0; v < MV; ++v) {
        const __mmask16 mask = v + 1 < MV ? __mmask16(0xffff) : last;
        const __m512 hv = _mm512_maskz_loadu_ps(mask, h + (j0 + j) * ldh + m0 + 16 * v);
        const __m512 r = _mm512_mul_ps(acc[v][j], _mm512_fnmadd_ps(hv, hv, one));
        _mm512_mask_storeu_ps(dx + (j0 + j) * lddx + m0 + 16 * v, mask, r);
      }
  });
}

void WeightGradient(const float* dz, int lddz, int out, const float* x, int ldx, int in, int n, float* dw, int lddw,
                    float* db) {
  ForEachTile(out, in, [&]<int MV, int NT>(int m0, int j0, int rows) {
    const __mmask16 last = RowMask(rows - 16 * (MV - 1));
    __m512 acc[MV][NT];
    Accumulate<MV, NT>(n, dz + m0, lddz, last, x + j0, ldx, 1, acc);
#pragma GCC unroll 8
    for (int j = 0; j < NT; ++j)
#pragma GCC unroll 8
      for (int v = 0; v < MV; ++v)
        _mm512_mask_storeu_ps(dw + (j0 + j) * lddw + m0 + 16 * v, v + 1 < MV ? __mmask16(0xffff) : last, acc[v][j]);
  });
  for (int m0 = 0; m0 < out; m0 += 16) {
    const __mmask16 mask = RowMask(out - m0);
    __m512 sum = _mm512_setzero_ps();
    for (int j = 0; j < n; ++j) sum = _mm512_add_ps(sum, _mm512_maskz_loadu_ps(mask, dz + j * lddz + m0));
    _mm512_mask_storeu_ps(db + m0, mask, sum);
  }
}

#else  // a plain loop: the same sums in the same order, for machines without AVX-512

void Forward(const float* w, int ldw, const float* bias, int out, int in, const float* x, int ldx, int n, float* z,
             int ldz, bool tanh) {
  for (int j = 0; j < n; ++j)
    for (int r = 0; r < out; ++r) {
      float sum = 0;
      for (int p = 0; p < in; ++p) sum += w[p * ldw + r] * x[j * ldx + p];
      sum += bias[r];
      z[j * ldz + r] = tanh ? std::tanh(sum) : sum;
    }
}

void InputGradient(const float* wt, int ldwt, int in, int out, const float* dz, int lddz, const float* h, int ldh,
                   int n, float* dx, int lddx) {
  for (int j = 0; j < n; ++j)
    for (int r = 0; r < in; ++r) {
      float sum = 0;
      for (int p = 0; p < out; ++p) sum += wt[p * ldwt + r] * dz[j * lddz + p];
      const float hv = h[j * ldh + r];
      dx[j * lddx + r] = sum * (1.0f - hv * hv);
    }
}

void WeightGradient(const float* dz, int lddz, int out, const float* x, int ldx, int in, int n, float* dw, int lddw,
                    float* db) {
  for (int c = 0; c < in; ++c)
    for (int r = 0; r < out; ++r) {
      float sum = 0;
      for (int j = 0; j < n; ++j) sum += dz[j * lddz + r] * x[j * ldx + c];
      dw[c * lddw + r] = sum;
    }
  for (int r = 0; r < out; ++r) {
    float sum = 0;
    for (int j = 0; j < n; ++j) sum += dz[j * lddz + r];
    db[r] = sum;
  }
}

#endif

}  // namespace zerog::learner::dense
