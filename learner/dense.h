// The three products of a dense layer on one block of samples, written for the learner's shapes (128 and 64 wide,
// blocks of 64 samples): register tiles of 32 outputs x 8 samples on AVX-512, Eigen's products elsewhere. Layers of
// few outputs (the last ones) lay the vectors along the inputs instead, so that fewer lanes idle.
// Column-major throughout, one sample per column; every leading dimension is in floats.
//
// The tiles read the weights from L1 (a 128 x 64 layer is 32 kB) and broadcast one input per FMA group; the tanh
// and its derivative are applied as a tile is stored, so no pass over the activations is added. Each output is
// a fixed-order sum over its inputs, so the result never depends on which thread ran it.
#pragma once

#include <bit>
#include <cstdint>

namespace zerog::learner::dense {

// bfloat16, as its bits: the top half of a float. From a float by rounding to nearest even (finite values).
using Bf16 = std::uint16_t;
inline Bf16 ToBf16(float f) {
  const std::uint32_t u = std::bit_cast<std::uint32_t>(f);
  return static_cast<Bf16>((u + 0x7fffu + ((u >> 16) & 1u)) >> 16);
}

// Rows padded to whole 16-float vectors: weights and activations are kept so that every column starts aligned.
constexpr int Padded(int rows) { return (rows + 15) / 16 * 16; }

// Where a result also goes in bf16, for a layer in bf16 to read: `columns` column-major (ld_columns), and
// `sample_pairs` with samples 2k and 2k + 1 interleaved row by row (element (r, s) at ((s / 2) ld_pairs + r) 2 +
// s % 2; an odd last sample paired with zero), the layout WeightGradientBf16 reads. Used only where kBf16Native.
struct Bf16Out {
  Bf16* columns = nullptr;
  int ld_columns = 0;
  Bf16* sample_pairs = nullptr;
  int ld_pairs = 0;
};

// z (out x n, ldz) = w x + bias, then tanh when `tanh`. w: out x in (ldw >= out), and wt its transpose (in x out,
// ldwt >= in: a layer of fewer than 8 outputs reads w's rows); x: in x n (ldx).
void Forward(const float* w, int ldw, const float* wt, int ldwt, const float* bias, int out, int in, const float* x,
             int ldx, int n, float* z, int ldz, bool tanh, const Bf16Out& bf16 = {});

// dx (in x n, lddx) = (w^T dz) .* (1 - h^2): the gradient at the previous tanh layer's pre-activation.
// wt: w transposed (in x out, ldwt >= in); dz: out x n (lddz); h: that layer's output, in x n (ldh).
void InputGradient(const float* wt, int ldwt, int in, int out, const float* dz, int lddz, const float* h, int ldh,
                   int n, float* dx, int lddx, const Bf16Out& bf16 = {});

// dw (out x in, lddw) = dz x^T and db (out) = dz 1, written (not added). dz: out x n (lddz), x: in x n (ldx).
// A layer of fewer than 16 outputs gets dw transposed instead (in x out, `in` floats per column, lddw unused):
// Untranspose puts it back once the leaves are summed.
void WeightGradient(const float* dz, int lddz, int out, const float* x, int ldx, int in, int n, float* dw, int lddw,
                    float* db);
// db (out) = dz 1.
void BiasGradient(const float* dz, int lddz, int out, int n, float* db);

// The columns `columns[0..count)` of src (`rows` floats each, `ld` floats apart) into dst's first `count` columns
// (`lddst` floats apart): an epoch's shuffle gathered block by block.
void GatherColumns(const float* src, int ld, int rows, const int* columns, int count, float* dst, int lddst);

// Reduced precision (AVX-512 BF16): products of bf16 values summed in float, two per VDPBF16PS, twice the float
// FMA's rate. A matrix (rows x cols, column-major) as bf16 pairs: element (r, c) at pairs[((c / 2) ld + r) 2 + c % 2],
// ld >= rows, an odd last column paired with zeros: Bf16PairsSize(ld, cols) values.
inline int Bf16PairsSize(int ld, int cols) { return ld * ((cols + 1) / 2) * 2; }
void PackBf16Pairs(const float* a, int lda, int rows, int cols, Bf16* pairs, int ld);

// Whether this build's CPU target has VDPBF16PS; without it the Bf16 passes below throw, and the learner keeps
// every product in float (learner/mlp_pass.h).
#if defined(__AVX512BF16__)
inline constexpr bool kBf16Native = true;
#else
inline constexpr bool kBf16Native = false;
#endif

// Forward and InputGradient with the weights as bf16 pairs (w: out x in with ld = ldw; wt: in x out with ld = ldwt)
// and the other operand in bf16 (column-major, rows beyond its count zero up to an even number). The sums, the
// bias, the tanh and its derivative stay in float.
void ForwardBf16(const Bf16* w_pairs, int ldw, const float* bias, int out, int in, const Bf16* xb, int ldxb, int n,
                 float* z, int ldz, bool tanh, const Bf16Out& bf16 = {});
void InputGradientBf16(const Bf16* wt_pairs, int ldwt, int in, int out, const Bf16* dzb, int lddzb, const float* h,
                       int ldh, int n, float* dx, int lddx, const Bf16Out& bf16 = {});
// dw (out x in, lddw >= out, out >= 16) = dz x^T from both in Bf16Out's sample pairs (lddz, ldx: their ld_pairs).
void WeightGradientBf16(const Bf16* dz_pairs, int lddz, int out, const Bf16* x_pairs, int ldx, int in, int n,
                        float* dw, int lddw);

// Turns a weight gradient WeightGradient wrote transposed (out < 16) into out x in (column-major, `out` floats per
// column), in place; scratch: at least out * in floats.
void Untranspose(float* dw, int out, int in, float* scratch);

}  // namespace zerog::learner::dense
