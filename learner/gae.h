// Generalized advantage estimation for one episode. lambda = 1 gives the Monte-Carlo advantages of
// eq. (2): discounted return-to-go minus V.
#pragma once

#include <span>

namespace zerog::learner {

// values[t] = V(s_t) for the T steps; bootstrap_value = V(s_T) when the episode was cut off (time limit,
// or success treated as truncation), 0 when it truly ended. Writes T advantages.
void ComputeGae(std::span<const float> rewards, std::span<const float> values, float bootstrap_value,
                double gamma, double lambda, std::span<float> advantages);

}  // namespace zerog::learner
