#include "run_states.hpp"

#include <stdexcept>

#include <fmt/format.h>

namespace rubble::service {

namespace {

using S = v1::RunState;
constexpr S kNew = v1::RUN_STATE_UNSPECIFIED;
constexpr S kWaiting = v1::RUN_STATE_WAITING;
constexpr S kQueued = v1::RUN_STATE_QUEUED;
constexpr S kRunning = v1::RUN_STATE_RUNNING;
constexpr S kSucceeded = v1::RUN_STATE_SUCCEEDED;
constexpr S kFailed = v1::RUN_STATE_FAILED;
constexpr S kCancelled = v1::RUN_STATE_CANCELLED;

constexpr RunTransition kTable[] = {
    {kNew, kQueued, "submitted: a packing, or a shear run whose packing succeeded"},
    {kNew, kWaiting, "submitted: a shear run whose packing is not done"},
    {kNew, kFailed, "submitted: a shear run whose packing failed"},
    {kNew, kCancelled, "submitted: a shear run whose packing was cancelled"},
    {kWaiting, kQueued, "its packing succeeded"},
    {kWaiting, kFailed, "its packing failed"},
    {kWaiting, kCancelled, "cancelled, or its packing was cancelled"},
    {kQueued, kRunning, "leased by a worker"},
    {kQueued, kCancelled, "cancelled"},
    {kRunning, kSucceeded, "completed with a valid result"},
    {kRunning, kQueued, "released, failed with attempts left, or its lease expired"},
    {kRunning, kFailed, "failed for good, or its lease expired on the last attempt"},
    {kRunning, kCancelled, "released, failed or expired after a cancel request"},
    {kFailed, kQueued, "retried"},
    {kFailed, kWaiting, "retried, its packing not done"},
    {kCancelled, kQueued, "retried, or revived by a campaign that needs it"},
    {kCancelled, kWaiting, "retried or revived, its packing not done"},
    {kCancelled, kFailed, "revived, its packing failed"},
};

}  // namespace

std::span<const RunTransition> run_transitions() { return kTable; }

const char* state_name(v1::RunState s) {
  switch (s) {
    case v1::RUN_STATE_WAITING: return "WAITING";
    case v1::RUN_STATE_QUEUED: return "QUEUED";
    case v1::RUN_STATE_RUNNING: return "RUNNING";
    case v1::RUN_STATE_SUCCEEDED: return "SUCCEEDED";
    case v1::RUN_STATE_FAILED: return "FAILED";
    case v1::RUN_STATE_CANCELLED: return "CANCELLED";
    default: return "UNSPECIFIED";
  }
}

bool transition_allowed(v1::RunState from, v1::RunState to) {
  for (const RunTransition& t : kTable)
    if (t.from == from && t.to == to) return true;
  return false;
}

void require_transition(v1::RunState from, v1::RunState to) {
  if (!transition_allowed(from, to))
    throw std::logic_error(fmt::format("run state change {} -> {} is not in the queue's state machine "
                                       "(service/src/run_states.cpp)",
                                       state_name(from), state_name(to)));
}

std::string sql_state(v1::RunState s) { return std::to_string(static_cast<int>(s)); }

}  // namespace rubble::service
