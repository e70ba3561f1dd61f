// The three products of a dense layer on one block of samples, written for the learner's shapes (128 and 64 wide,
// blocks of 64 samples): register tiles of 32 outputs x 8 samples on AVX-512, a plain loop elsewhere. Column-major
// throughout, one sample per column; every leading dimension is in floats.
//
// The tiles read the weights from L1 (a 128 x 64 layer is 32 kB) and broadcast one input per FMA group; the tanh
// and its derivative are applied as a tile is stored, so no pass over the activations is added. Each output is
// a fixed-order sum over its inputs, so the result never depends on which thread ran it.
#pragma once

namespace zerog::learner::dense {

// Rows padded to whole 16-float vectors: weights and activations are kept so that every column starts aligned.
constexpr int Padded(int rows) { return (rows + 15) / 16 * 16; }

// z (out x n, ldz) = w x + bias, then tanh when `tanh`. w: out x in (ldw >= out), x: in x n (ldx).
void Forward(const float* w, int ldw, const float* bias, int out, int in, const float* x, int ldx, int n, float* z,
             int ldz, bool tanh);

// dx (in x n, lddx) = (w^T dz) .* (1 - h^2): the gradient at the previous tanh layer's pre-activation.
// wt: w transposed (in x out, ldwt >= in); dz: out x n (lddz); h: that layer's output, in x n (ldh).
void InputGradient(const float* wt, int ldwt, int in, int out, const float* dz, int lddz, const float* h, int ldh,
                   int n, float* dx, int lddx);

// dw (out x in, lddw) = dz x^T and db (out) = dz 1, written (not added). dz: out x n (lddz), x: in x n (ldx).
void WeightGradient(const float* dz, int lddz, int out, const float* x, int ldx, int in, int n, float* dw, int lddw,
                    float* db);

}  // namespace zerog::learner::dense
