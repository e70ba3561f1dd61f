#include "learner/dense.h"

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <stdexcept>

#include <Eigen/Core>

#if defined(__AVX512F__)
#include <immintrin.h>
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

#if defined(__AVX512BF16__)
// As Accumulate, with a as bf16 pairs (PackBf16Pairs: rows 16 v + r of pair p at a[(p lda + 16 v + r) 2 + 0..1],
// a already offset to the tile's first row) and b's pair (p, j) as the two bf16 at b + p bp + j bj, K in pairs;
// each step is one VDPBF16PS: two products per lane into the float accumulator.
template <int MV, int NT>
inline void AccumulateBf16(int pairs, const Bf16* a, int lda, const Bf16* b, int bp, int bj, __m512 (&acc)[MV][NT]) {
#pragma GCC unroll 8
  for (int v = 0; v < MV; ++v)
#pragma GCC unroll 8
    for (int j = 0; j < NT; ++j) acc[v][j] = _mm512_setzero_ps();
  for (int p = 0; p < pairs; ++p) {
    __m512i av[MV];
#pragma GCC unroll 8
    for (int v = 0; v < MV; ++v) av[v] = _mm512_loadu_si512(a + (p * lda + 16 * v) * 2);
#pragma GCC unroll 8
    for (int j = 0; j < NT; ++j) {
      std::int32_t word;
      std::memcpy(&word, b + p * bp + j * bj, sizeof word);
      const __m512bh bv = (__m512bh)_mm512_set1_epi32(word);
#pragma GCC unroll 8
      for (int v = 0; v < MV; ++v) acc[v][j] = _mm512_dpbf16_ps(acc[v][j], (__m512bh)av[v], bv);
    }
  }
}
#endif

// Stores a tile of sums as they are (rows m0.., columns j0.. of a matrix with `ld` floats per column).
template <int MV, int NT>
[[gnu::always_inline]] inline void StoreSums(const __m512 (&acc)[MV][NT], int m0, int j0, __mmask16 last, float* out,
                                             int ld) {
#pragma GCC unroll 8
  for (int j = 0; j < NT; ++j)
#pragma GCC unroll 8
    for (int v = 0; v < MV; ++v)
      _mm512_mask_storeu_ps(out + (j0 + j) * ld + m0 + 16 * v, v + 1 < MV ? __mmask16(0xffff) : last, acc[v][j]);
}

// Stores a tile of results (rows m0.., columns j0..; the last vector's rows beyond `last` left alone) and, where
// asked, their bf16 roundings (to nearest even) in either layout.
template <int MV, int NT>
[[gnu::always_inline]] inline void StoreTile(const __m512 (&r)[MV][NT], int m0, int j0, __mmask16 last, float* z, int ldz, const Bf16Out& bf) {
#pragma GCC unroll 8
  for (int j = 0; j < NT; ++j)
#pragma GCC unroll 8
    for (int v = 0; v < MV; ++v) {
      const __mmask16 mask = v + 1 < MV ? __mmask16(0xffff) : last;
      _mm512_mask_storeu_ps(z + (j0 + j) * ldz + m0 + 16 * v, mask, r[v][j]);
#if defined(__AVX512BF16__)
      if (bf.columns)
        _mm256_mask_storeu_epi16(bf.columns + (j0 + j) * bf.ld_columns + m0 + 16 * v, mask,
                                 (__m256i)_mm512_cvtneps_pbh(r[v][j]));
#endif
    }
#if defined(__AVX512BF16__)
  if (bf.sample_pairs) {
    // Samples j and j + 1 interleaved row by row; an odd last sample is paired with zeros.
    const __m512i interleave = _mm512_set_epi16(31, 15, 30, 14, 29, 13, 28, 12, 27, 11, 26, 10, 25, 9, 24, 8, 23, 7,
                                                22, 6, 21, 5, 20, 4, 19, 3, 18, 2, 17, 1, 16, 0);
#pragma GCC unroll 4
    for (int j = 0; j < NT; j += 2)
#pragma GCC unroll 8
      for (int v = 0; v < MV; ++v) {
        const __m512 second = j + 1 < NT ? r[v][j + 1] : _mm512_setzero_ps();
        const __m512i both = _mm512_permutexvar_epi16(interleave, (__m512i)_mm512_cvtne2ps_pbh(second, r[v][j]));
        _mm512_mask_storeu_epi32(bf.sample_pairs + (((j0 + j) / 2) * bf.ld_pairs + m0 + 16 * v) * 2,
                                 v + 1 < MV ? __mmask16(0xffff) : last, both);
      }
  }
#endif
}

// Calls tile.template operator()<MV, NT>(m0, j0, rows) over every tile of a rows x cols output.
template <typename Tile>
void ForEachTile(int rows, int cols, Tile&& tile) {
  // Columns 8 at a time, a remainder as 4 + 2 + 1: every output's sum is the same whatever the tile's width, and
  // four widths keep the instantiations few (a sanitizer build compiles each unrolled one).
  for (int j0 = 0; j0 < cols;) {
    const int left = cols - j0;
    const int nt = left >= kTileCols ? kTileCols : left >= 4 ? 4 : left >= 2 ? 2 : 1;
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
        case 4: run.template operator()<4>(); break;
        default: run.template operator()<kTileCols>(); break;
      }
    }
    j0 += nt;
  }
}

// Sums each of 16 vectors across its lanes: out[s] = sum over l of a[s][l], in a fixed order (a tree of
// 128-bit-lane and in-lane shuffles, 15 adds for the 16 sums).
inline __m512 SumEachOf16(const __m512 (&a)[16]) {
  __m512 b[8], c[4], d[2];
  for (int k = 0; k < 8; ++k)  // lanes 0-1 hold half-sums of a[2k], lanes 2-3 of a[2k + 1]
    b[k] = _mm512_add_ps(_mm512_shuffle_f32x4(a[2 * k], a[2 * k + 1], 0x44),
                         _mm512_shuffle_f32x4(a[2 * k], a[2 * k + 1], 0xEE));
  for (int k = 0; k < 4; ++k)  // lane q holds 4 partial sums of a[4k + q]
    c[k] = _mm512_add_ps(_mm512_shuffle_f32x4(b[2 * k], b[2 * k + 1], 0x88),
                         _mm512_shuffle_f32x4(b[2 * k], b[2 * k + 1], 0xDD));
  for (int k = 0; k < 2; ++k)  // lane q: 2 partial sums of a[8k + q], then 2 of a[8k + 4 + q]
    d[k] = _mm512_add_ps(_mm512_shuffle_ps(c[2 * k], c[2 * k + 1], 0x44), _mm512_shuffle_ps(c[2 * k], c[2 * k + 1], 0xEE));
  // Element 4q + r holds the sum of a[4r + q]; put each sum at its own index.
  const __m512 e = _mm512_add_ps(_mm512_shuffle_ps(d[0], d[1], 0x88), _mm512_shuffle_ps(d[0], d[1], 0xDD));
  const __m512i order = _mm512_set_epi32(15, 11, 7, 3, 14, 10, 6, 2, 13, 9, 5, 1, 12, 8, 4, 0);
  return _mm512_permutexvar_ps(order, e);
}

// A layer of fewer than 8 outputs (the networks' last layers): one output for 16 samples at a time, each a dot
// product over the inputs read from w's rows (the columns of wt), so that no vector lane idles.
template <bool kFull>
inline void ForwardNarrowBlock(const float* wt, int ldwt, const float* bias, int out, int in, const float* x, int ldx,
                               int count, float* z, int ldz, bool tanh) {
  const int chunks = (in + 15) / 16;
  const __mmask16 last = RowMask(in - 16 * (chunks - 1));
  for (int o = 0; o < out; ++o) {
    __m512 acc[16];
#pragma GCC unroll 16
    for (int s = 0; s < 16; ++s) acc[s] = _mm512_setzero_ps();
    for (int c = 0; c < chunks; ++c) {
      const __mmask16 mask = c + 1 < chunks ? __mmask16(0xffff) : last;
      const __m512 wv = _mm512_maskz_loadu_ps(mask, wt + o * ldwt + 16 * c);
#pragma GCC unroll 16
      for (int s = 0; s < 16; ++s)
        if (kFull || s < count) acc[s] = _mm512_fmadd_ps(wv, _mm512_maskz_loadu_ps(mask, x + s * ldx + 16 * c), acc[s]);
    }
    __m512 r = _mm512_add_ps(SumEachOf16(acc), _mm512_set1_ps(bias[o]));
    if (tanh) r = Eigen::internal::ptanh(r);
    alignas(64) float sums[16];
    _mm512_store_ps(sums, r);
    for (int s = 0; s < (kFull ? 16 : count); ++s) z[s * ldz + o] = sums[s];
  }
}

// A layer of fewer than 8 outputs (the networks' last layers): one output for 16 samples at a time, each a dot
// product over the inputs read from w's rows (the columns of wt), so that no vector lane idles.
void ForwardNarrow(const float* wt, int ldwt, const float* bias, int out, int in, const float* x, int ldx, int n,
                   float* z, int ldz, bool tanh) {
  for (int j0 = 0; j0 < n; j0 += 16) {
    if (n - j0 >= 16)
      ForwardNarrowBlock<true>(wt, ldwt, bias, out, in, x + j0 * ldx, ldx, 16, z + j0 * ldz, ldz, tanh);
    else
      ForwardNarrowBlock<false>(wt, ldwt, bias, out, in, x + j0 * ldx, ldx, n - j0, z + j0 * ldz, ldz, tanh);
  }
}

}  // namespace

namespace {

// The epilogues: bias and tanh for a forward tile, the tanh derivative for an input-gradient tile.
template <int MV, int NT>
[[gnu::always_inline]] inline void StoreForwardTile(__m512 (&acc)[MV][NT], const float* bias, int m0, int j0, __mmask16 last, bool tanh, float* z,
                      int ldz, const Bf16Out& bf) {
  __m512 b[MV];
  for (int v = 0; v < MV; ++v) b[v] = _mm512_maskz_loadu_ps(v + 1 < MV ? __mmask16(0xffff) : last, bias + m0 + 16 * v);
#pragma GCC unroll 8
  for (int j = 0; j < NT; ++j)
#pragma GCC unroll 8
    for (int v = 0; v < MV; ++v) {
      acc[v][j] = _mm512_add_ps(acc[v][j], b[v]);
      if (tanh) acc[v][j] = Eigen::internal::ptanh(acc[v][j]);
    }
  StoreTile<MV, NT>(acc, m0, j0, last, z, ldz, bf);
}

template <int MV, int NT>
[[gnu::always_inline]] inline void StoreInputGradientTile(__m512 (&acc)[MV][NT], const float* h, int ldh, int m0, int j0, __mmask16 last, float* dx,
                            int lddx, const Bf16Out& bf) {
  const __m512 one = _mm512_set1_ps(1.0f);
#pragma GCC unroll 8
  for (int j = 0; j < NT; ++j)
#pragma GCC unroll 8
    for (int v = 0; v < MV; ++v) {
      const __mmask16 mask = v + 1 < MV ? __mmask16(0xffff) : last;
      const __m512 hv = _mm512_maskz_loadu_ps(mask, h + (j0 + j) * ldh + m0 + 16 * v);
      acc[v][j] = _mm512_mul_ps(acc[v][j], _mm512_fnmadd_ps(hv, hv, one));
    }
  StoreTile<MV, NT>(acc, m0, j0, last, dx, lddx, bf);
}

}  // namespace

void Forward(const float* w, int ldw, const float* wt, int ldwt, const float* bias, int out, int in, const float* x,
             int ldx, int n, float* z, int ldz, bool tanh, const Bf16Out& bf) {
  if (out < 8 && !bf.columns && !bf.sample_pairs) return ForwardNarrow(wt, ldwt, bias, out, in, x, ldx, n, z, ldz, tanh);
  ForEachTile(out, n, [&]<int MV, int NT>(int m0, int j0, int rows) {
    const __mmask16 last = RowMask(rows - 16 * (MV - 1));
    __m512 acc[MV][NT];
    Accumulate<MV, NT>(in, w + m0, ldw, last, x + j0 * ldx, 1, ldx, acc);
    StoreForwardTile<MV, NT>(acc, bias, m0, j0, last, tanh, z, ldz, bf);
  });
}

void InputGradient(const float* wt, int ldwt, int in, int out, const float* dz, int lddz, const float* h, int ldh,
                   int n, float* dx, int lddx, const Bf16Out& bf) {
  ForEachTile(in, n, [&]<int MV, int NT>(int m0, int j0, int rows) {
    const __mmask16 last = RowMask(rows - 16 * (MV - 1));
    __m512 acc[MV][NT];
    Accumulate<MV, NT>(out, wt + m0, ldwt, last, dz + j0 * lddz, 1, lddz, acc);
    StoreInputGradientTile<MV, NT>(acc, h, ldh, m0, j0, last, dx, lddx, bf);
  });
}

#if defined(__AVX512BF16__)
void ForwardBf16(const Bf16* w_pairs, int ldw, const float* bias, int out, int in, const Bf16* xb, int ldxb, int n,
                 float* z, int ldz, bool tanh, const Bf16Out& bf) {
  ForEachTile(out, n, [&]<int MV, int NT>(int m0, int j0, int rows) {
    const __mmask16 last = RowMask(rows - 16 * (MV - 1));
    __m512 acc[MV][NT];
    AccumulateBf16<MV, NT>((in + 1) / 2, w_pairs + 2 * m0, ldw, xb + j0 * ldxb, 2, ldxb, acc);
    StoreForwardTile<MV, NT>(acc, bias, m0, j0, last, tanh, z, ldz, bf);
  });
}

void InputGradientBf16(const Bf16* wt_pairs, int ldwt, int in, int out, const Bf16* dzb, int lddzb, const float* h,
                       int ldh, int n, float* dx, int lddx, const Bf16Out& bf) {
  ForEachTile(in, n, [&]<int MV, int NT>(int m0, int j0, int rows) {
    const __mmask16 last = RowMask(rows - 16 * (MV - 1));
    __m512 acc[MV][NT];
    AccumulateBf16<MV, NT>((out + 1) / 2, wt_pairs + 2 * m0, ldwt, dzb + j0 * lddzb, 2, lddzb, acc);
    StoreInputGradientTile<MV, NT>(acc, h, ldh, m0, j0, last, dx, lddx, bf);
  });
}

void WeightGradientBf16(const Bf16* dz_pairs, int lddz, int out, const Bf16* x_pairs, int ldx, int in, int n,
                        float* dw, int lddw) {
  ForEachTile(out, in, [&]<int MV, int NT>(int m0, int j0, int rows) {
    const __mmask16 last = RowMask(rows - 16 * (MV - 1));
    __m512 acc[MV][NT];
    AccumulateBf16<MV, NT>((n + 1) / 2, dz_pairs + 2 * m0, lddz, x_pairs + 2 * j0, 2 * ldx, 2, acc);
    StoreSums<MV, NT>(acc, m0, j0, last, dw, lddw);
  });
}
#endif

void WeightGradient(const float* dz, int lddz, int out, const float* x, int ldx, int in, int n, float* dw, int lddw,
                    float* db) {
  if (out < 16) {
    // Few outputs: dw's transpose (in x out, `in` floats per column), with the inputs along the vectors.
    ForEachTile(in, out, [&]<int MV, int NT>(int m0, int j0, int rows) {
      const __mmask16 last = RowMask(rows - 16 * (MV - 1));
      __m512 acc[MV][NT];
      Accumulate<MV, NT>(n, x + m0, ldx, last, dz + j0, lddz, 1, acc);
      StoreSums<MV, NT>(acc, m0, j0, last, dw, in);
    });
  } else {
    ForEachTile(out, in, [&]<int MV, int NT>(int m0, int j0, int rows) {
      const __mmask16 last = RowMask(rows - 16 * (MV - 1));
      __m512 acc[MV][NT];
      Accumulate<MV, NT>(n, dz + m0, lddz, last, x + j0, ldx, 1, acc);
      StoreSums<MV, NT>(acc, m0, j0, last, dw, lddw);
    });
  }
  BiasGradient(dz, lddz, out, n, db);
}

void BiasGradient(const float* dz, int lddz, int out, int n, float* db) {
  for (int m0 = 0; m0 < out; m0 += 16) {
    const __mmask16 mask = RowMask(out - m0);
    __m512 sum = _mm512_setzero_ps();
    for (int j = 0; j < n; ++j) sum = _mm512_add_ps(sum, _mm512_maskz_loadu_ps(mask, dz + j * lddz + m0));
    _mm512_mask_storeu_ps(db + m0, mask, sum);
  }
}

#else  // without AVX-512: the same products through Eigen, which picks the machine's vectors

namespace {
using Strided = Eigen::Map<Eigen::MatrixXf, 0, Eigen::OuterStride<>>;
using ConstStrided = Eigen::Map<const Eigen::MatrixXf, 0, Eigen::OuterStride<>>;
}  // namespace

void Forward(const float* w, int ldw, const float*, int, const float* bias, int out, int in, const float* x, int ldx,
             int n, float* z, int ldz, bool tanh, const Bf16Out&) {
  Strided zm(z, out, n, Eigen::OuterStride<>(ldz));
  zm.noalias() = ConstStrided(w, out, in, Eigen::OuterStride<>(ldw)) * ConstStrided(x, in, n, Eigen::OuterStride<>(ldx));
  zm.colwise() += Eigen::Map<const Eigen::VectorXf>(bias, out);
  if (tanh) zm.array() = zm.array().tanh();
}

void InputGradient(const float* wt, int ldwt, int in, int out, const float* dz, int lddz, const float* h, int ldh,
                   int n, float* dx, int lddx, const Bf16Out&) {
  Strided dxm(dx, in, n, Eigen::OuterStride<>(lddx));
  dxm.noalias() =
      ConstStrided(wt, in, out, Eigen::OuterStride<>(ldwt)) * ConstStrided(dz, out, n, Eigen::OuterStride<>(lddz));
  dxm.array() *= 1.0f - ConstStrided(h, in, n, Eigen::OuterStride<>(ldh)).array().square();
}

void WeightGradient(const float* dz, int lddz, int out, const float* x, int ldx, int in, int n, float* dw, int lddw,
                    float* db) {
  const ConstStrided dzm(dz, out, n, Eigen::OuterStride<>(lddz));
  const ConstStrided xm(x, in, n, Eigen::OuterStride<>(ldx));
  if (out < 16)  // the transpose, as on AVX-512
    Strided(dw, in, out, Eigen::OuterStride<>(in)).noalias() = xm * dzm.transpose();
  else
    Strided(dw, out, in, Eigen::OuterStride<>(lddw)).noalias() = dzm * xm.transpose();
  BiasGradient(dz, lddz, out, n, db);
}

void BiasGradient(const float* dz, int lddz, int out, int n, float* db) {
  Eigen::Map<Eigen::VectorXf>(db, out) = ConstStrided(dz, out, n, Eigen::OuterStride<>(lddz)).rowwise().sum();
}

#endif

#if !defined(__AVX512BF16__)
void ForwardBf16(const Bf16*, int, const float*, int, int, const Bf16*, int, int, float*, int, bool, const Bf16Out&) {
  throw std::logic_error("dense::ForwardBf16: this build has no AVX-512 BF16 (check dense::kBf16Native)");
}
void InputGradientBf16(const Bf16*, int, int, int, const Bf16*, int, const float*, int, int, float*, int,
                       const Bf16Out&) {
  throw std::logic_error("dense::InputGradientBf16: this build has no AVX-512 BF16 (check dense::kBf16Native)");
}
void WeightGradientBf16(const Bf16*, int, int, const Bf16*, int, int, int, float*, int) {
  throw std::logic_error("dense::WeightGradientBf16: this build has no AVX-512 BF16 (check dense::kBf16Native)");
}
#endif

void PackBf16Pairs(const float* a, int lda, int rows, int cols, Bf16* pairs, int ld) {
  std::fill_n(pairs, Bf16PairsSize(ld, cols), Bf16(0));
  for (int c = 0; c < cols; ++c)
    for (int r = 0; r < rows; ++r) pairs[((c / 2) * ld + r) * 2 + c % 2] = ToBf16(a[c * lda + r]);
}

void GatherColumns(const float* src, int ld, int rows, const int* columns, int count, float* dst, int lddst) {
#if defined(__AVX512F__)
  if (rows <= 16) {
    const __mmask16 mask = RowMask(rows);
    for (int j = 0; j < count; ++j)
      _mm512_mask_storeu_ps(dst + j * lddst, mask,
                            _mm512_maskz_loadu_ps(mask, src + static_cast<std::ptrdiff_t>(columns[j]) * ld));
    return;
  }
#endif
  for (int j = 0; j < count; ++j)
    for (int r = 0; r < rows; ++r) dst[j * lddst + r] = src[static_cast<std::ptrdiff_t>(columns[j]) * ld + r];
}

void Untranspose(float* dw, int out, int in, float* scratch) {
  std::copy_n(dw, out * in, scratch);
  for (int c = 0; c < in; ++c)
    for (int r = 0; r < out; ++r) dw[c * out + r] = scratch[r * in + c];
}

}  // namespace zerog::learner::dense
