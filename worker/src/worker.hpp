#pragma once
#include <optional>
// The worker's loop: Lease -> (download the packing) -> run the engine while a LeaseKeeper
// heartbeats -> Complete, Fail or Release -> repeat. Stateless: everything it needs comes with
// the lease, and everything it keeps on disk is removed when the job ends.
#include <atomic>
#include <chrono>
#include <memory>
#include <string>

#include "rubble/net/connection.hpp"
#include "engine_job.hpp"
#include "rubble/v1/rubble.grpc.pb.h"

namespace rubble::worker {

class LeaseKeeper;

struct Options {
  net::Endpoint endpoint;
  std::string name;            // reported with each lease and result
  std::string work_dir;        // temporary files
  int threads = 1;             // engine threads per run; 0: auto (rubble::auto_threads per run)
  bool until_drained = false;  // exit once the server twice has nothing to lease
  std::chrono::milliseconds poll{2000};       // between Lease calls when nothing is runnable
  std::chrono::seconds give_up{300};          // the server unreachable this long: exit
  double checkpoint_seconds = 600.0;          // wall time between checkpoints (0: none at all)
};

using net::ExitStatus;

class Worker {
 public:
  // `stop` is set by the signal handler: the running job is stopped and released, then run()
  // returns exit_ok.
  Worker(Options options, const std::atomic<bool>& stop);
  ExitStatus run();

 private:
  enum class Outcome { done, stopped };
  Outcome process(const v1::LeaseResponse& lease);
  int threads_for(const std::string& parameters_json, bool packing_job, const std::string& run) const;
  JobOutput execute(const v1::LeaseResponse& lease, LeaseKeeper& keeper, const std::string& artifact_path,
                    const std::string& packing_path, const std::string& checkpoint_path);
  void fetch_packing(const v1::LeaseResponse& lease, LeaseKeeper& keeper, const std::string& path);
  JobOutput execute_shear(const v1::LeaseResponse& lease, LeaseKeeper& keeper, const std::string& artifact_path,
                          const std::string& packing_path, const std::string& checkpoint_path);
  // The leased checkpoint, downloaded and read (std::nullopt, and the server told why, when it
  // cannot be resumed: the run then starts from the beginning).
  std::optional<ShearCheckpoint> fetch_checkpoint(const v1::LeaseResponse& lease, LeaseKeeper& keeper,
                                                  const std::string& path, CheckpointMeta& meta);
  void upload_checkpoint(const v1::LeaseResponse& lease, LeaseKeeper& keeper, const std::string& path);
  void complete(const v1::LeaseResponse& lease, JobOutput& output, LeaseKeeper& keeper);
  void fail(const v1::LeaseResponse& lease, const LeaseKeeper& keeper, const std::string& error, bool retryable);
  void release(const v1::LeaseResponse& lease);

  // Repeats a call on transient failures with a growing pause, for at most `budget`; returns
  // the last status.
  enum class Retry { until_stopped, even_when_stopping };
  template <class Call>
  grpc::Status with_retries(Call&& call, std::chrono::seconds budget, Retry mode);
  // Downloads the stream `open(context)` starts into `path`, with retries; throws
  // Error(cancelled) when the worker stops or the lease is lost meanwhile (`what` says what was
  // being downloaded); otherwise returns the last status.
  template <class Open>
  grpc::Status download_for_lease(LeaseKeeper& keeper, const std::string& path, const char* what, Open open);
  // Sleeps for `d` unless stopped first; returns false when stopped.
  bool pause(std::chrono::milliseconds d) const;

  Options options_;
  const std::atomic<bool>& stop_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::WorkerService::Stub> stub_;
};

}  // namespace rubble::worker
