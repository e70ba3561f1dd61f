#include "learner/gae.h"

namespace zerog::learner {

void ComputeGae(std::span<const float> rewards, std::span<const float> values, float bootstrap_value,
                double gamma, double lambda, std::span<float> advantages) {
  double next_value = bootstrap_value;
  double running = 0.0;  // A_{t+1}
  for (std::size_t k = rewards.size(); k-- > 0;) {
    const double delta = rewards[k] + gamma * next_value - values[k];
    running = delta + gamma * lambda * running;
    advantages[k] = static_cast<float>(running);
    next_value = values[k];
  }
}

}  // namespace zerog::learner
