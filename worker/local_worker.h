// A rollout worker on the learner's own host (zerog-worker --attach NAME): it takes the config, the policy and
// its episodes from the learner's shared-memory batch (common/shared_batch.h) instead of ZeroMQ messages.
//
//   inputs:  the region NAME (the config, each batch's policy and range)
//   outputs: each claimed episode's serialized Trajectory in its slot; a log line on stdout when it joins
//   exit:    ClientSummary.exit_code 0 after the learner's shutdown, 1 when the learner's process has ended or
//            the region holds something a worker cannot take (named in the message), 130 when stopped
#pragma once

#include <functional>
#include <string>

#include "worker/worker_client.h"

namespace zerog::worker {

ClientSummary RunLocalWorker(const std::string& region_name, const std::function<bool()>& should_stop);

}  // namespace zerog::worker
