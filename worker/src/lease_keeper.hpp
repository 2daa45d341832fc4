#pragma once
// Keeps one lease alive while its job runs: a thread that sends Heartbeat every interval with
// the latest progress the engine reported, and remembers what the server answered. The engine
// thread reads two flags from it through its progress callback:
//
//   cancel_requested  the server wants the run stopped (CancelRun / CancelCampaign): stop and
//                     Release the lease;
//   lease_lost        the server no longer recognises the lease (ABORTED or NOT_FOUND: it
//                     expired or the run was requeued): stop, send nothing, drop the result.
//
// Transient failures (server unreachable) are not a verdict: the run continues and the next
// heartbeat tries again; if the lease expires meanwhile, the server says so on reconnection.
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <mutex>
#include <string>
#include <thread>

#include "rubble/net/connection.hpp"
#include "rubble/scene_data.hpp"
#include "rubble/v1/rubble.grpc.pb.h"

namespace rubble::worker {

class LeaseKeeper {
 public:
  LeaseKeeper(v1::WorkerService::Stub& stub, const net::Endpoint& endpoint, std::string lease_id, std::string run_id,
              std::chrono::milliseconds interval);
  ~LeaseKeeper();
  LeaseKeeper(const LeaseKeeper&) = delete;
  LeaseKeeper& operator=(const LeaseKeeper&) = delete;

  // From the engine thread; cheap (a copy under a mutex).
  void report(const Progress& progress);
  bool cancel_requested() const { return cancel_requested_.load(); }
  bool lease_lost() const { return lease_lost_.load(); }
  // Marks the lease lost from outside (another call answered ABORTED).
  void mark_lost() { lease_lost_.store(true); }
  // The leased checkpoint was not resumed: the next heartbeat tells the server why (once).
  void refuse_checkpoint(const std::string& reason) {
    std::lock_guard lock(mutex_);
    checkpoint_refused_ = reason;
  }
  // How long ago the server last answered a heartbeat (or since the keeper started): the
  // server is unreachable, not just unable to store an upload, when this grows.
  std::chrono::steady_clock::duration since_contact() const {
    return std::chrono::steady_clock::now() - std::chrono::steady_clock::time_point(
                                                  std::chrono::steady_clock::duration(last_contact_.load()));
  }

 private:
  void loop();
  void send_heartbeat();

  v1::WorkerService::Stub& stub_;
  const net::Endpoint& endpoint_;
  const std::string lease_id_, run_id_;
  const std::chrono::milliseconds interval_;

  std::mutex mutex_;
  std::condition_variable wake_;
  bool stopping_ = false;     // guarded by mutex_
  v1::Progress latest_;       // guarded by mutex_
  std::string checkpoint_refused_;  // guarded by mutex_; sent once
  std::atomic<bool> cancel_requested_{false};
  std::atomic<bool> lease_lost_{false};
  std::atomic<std::chrono::steady_clock::rep> last_contact_{std::chrono::steady_clock::now().time_since_epoch().count()};
  std::thread thread_;        // last: starts once everything above is initialised
};

}  // namespace rubble::worker
