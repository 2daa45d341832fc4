#pragma once
// The job queue: campaigns, configurations, runs and their links in one SQLite database
// (rubble.sqlite3 in the data directory), artifacts as files beside it (artifacts/<run>.h5).
//
// One connection guarded by one mutex: every public member takes the lock, so the store is
// safe to call from any number of gRPC threads, and every write is one BEGIN IMMEDIATE
// transaction. Schema version in PRAGMA user_version, migrated on open (see migrate()).
#include <chrono>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "rubble/v1/rubble.pb.h"

namespace rubble::service {

class Db;

// 1: the schema; 2: shear results carry breakage_events_before/during_shearing where known
// (the v1 -> v2 step fills them in from the stored HDF5 files; see Store::migrate).
inline constexpr int kSchemaVersion = 2;

// The numbers of a RunResult the server checks before it accepts the upload behind it:
// a shear run's result must split breakage_events into the events before and during shearing
// (both set, summing to breakage_events); a packing's may leave them unset, and when it sets
// them the sum must hold too. ServiceError(INVALID_ARGUMENT) naming the fields and values.
void check_result(const v1::RunResult& result, v1::JobKind kind);

// ---- submission (prepared and validated by submission.cpp, stored here in one transaction) --

struct NewConfiguration {
  std::string name;
  std::string group;
  std::string parameters_pb;    // the Configuration's ShearParameters, serialized
  std::string parameters_json;  // canonical engine JSON with packing.seed = 0 (seed-free)
  std::string size;             // particles size class
  double box_length = 0.0;      // m
  double pressure = 0.0;        // Pa
  double cohesion = 0.0;        // Pa (+inf: no breakage)
};

struct NewRun {
  std::string id;
  v1::JobKind kind = v1::JOB_KIND_UNSPECIFIED;
  std::string parameters_json;
  std::uint64_t packing_seed = 0;
  std::string packing_id;       // shear runs
  int configuration = -1;       // shear runs: index into NewCampaign::configurations
};

struct NewCampaign {
  std::string id;
  std::string name;
  std::string spec_sha;         // full SHA-256 of the identity text
  std::string spec_pb;          // the normalised spec, serialized deterministically
  int priority = 0;
  int max_attempts = 3;
  int packing_seed_count = 0;
  std::vector<NewConfiguration> configurations;
  std::vector<NewRun> packings;    // distinct
  std::vector<NewRun> shear_runs;  // configurations x seeds
};

struct SubmitOutcome {
  v1::Campaign campaign;
  bool created = false;
  int new_runs = 0;
};

// ---- queries ----------------------------------------------------------------------------------

struct RunFilter {
  std::string campaign_id;
  v1::RunState state = v1::RUN_STATE_UNSPECIFIED;
  v1::JobKind kind = v1::JOB_KIND_UNSPECIFIED;
  std::string configuration;
  int page_size = 100;
  std::string page_token;
};

struct RunPage {
  std::vector<v1::Run> runs;
  std::string next_page_token;
  std::int64_t total_size = 0;
};

struct CampaignPage {
  std::vector<v1::Campaign> campaigns;
  std::string next_page_token;
};

struct ArtifactInfo {
  std::filesystem::path path;
  std::uint64_t size = 0;
  std::string sha256;
};

struct LeaseOutcome {
  bool granted = false;
  std::int64_t unfinished = 0;  // not granted: WAITING, QUEUED and RUNNING runs
  v1::Job job;
  std::string lease_id;
  std::int64_t expires_ms = 0;
};

struct HeartbeatOutcome {
  std::int64_t expires_ms = 0;
  bool cancel_requested = false;
};

struct AnalysisConfiguration {
  std::string name;
  std::string group;
  std::string parameters_json;  // seed-free canonical JSON
  std::string size;
  double box_length = 0.0;
  double pressure = 0.0;
  double cohesion = 0.0;
  std::vector<std::pair<std::string, v1::RunResult>> results;  // (run id, result) of SUCCEEDED runs
};

struct StoreOptions {
  std::filesystem::path data_dir;
  int lease_seconds = 60;
  int default_max_attempts = 3;
};

class Store {
 public:
  explicit Store(const StoreOptions& options);
  ~Store();
  Store(const Store&) = delete;
  Store& operator=(const Store&) = delete;

  const StoreOptions& options() const { return options_; }
  std::filesystem::path artifacts_dir() const { return options_.data_dir / "artifacts"; }

  // Campaigns.
  SubmitOutcome submit(const NewCampaign& campaign);
  v1::Campaign campaign(const std::string& id);
  CampaignPage list_campaigns(int page_size, const std::string& page_token);
  v1::Campaign cancel_campaign(const std::string& id);
  std::vector<AnalysisConfiguration> analysis_input(const std::string& campaign_id);

  // Runs.
  v1::Run run(const std::string& id);
  RunPage list_runs(const RunFilter& filter);
  v1::Run cancel_run(const std::string& id);
  ArtifactInfo artifact(const std::string& run_id);

  // Workers. A lease is current while its run is RUNNING under that lease id (the sweeper
  // requeues or fails runs whose lease expired); anything else is a stale lease (ABORTED).
  LeaseOutcome lease(const std::string& worker, const std::vector<v1::JobKind>& kinds);
  HeartbeatOutcome heartbeat(const std::string& run_id, const std::string& lease_id,
                             const v1::Progress* progress);
  ArtifactInfo packing_for_lease(const std::string& lease_id, const std::string& packing_id);
  // Who holds a current lease (ABORTED when stale), before an upload starts.
  struct LeaseHolder {
    std::string worker;
    v1::JobKind kind = v1::JOB_KIND_UNSPECIFIED;
  };
  LeaseHolder check_lease(const std::string& run_id, const std::string& lease_id);
  // Records the result and `uploaded` (stored by store_upload: verified, durable) in one
  // transaction with the lease check. Stale lease: the file is deleted and
  // ServiceError(ABORTED) thrown.
  // Renames a fully written, fsynced upload to its lease's own name in artifacts/ and makes
  // the rename durable; complete() then records it (or deletes it when the lease is stale).
  std::filesystem::path store_upload(const std::filesystem::path& tmp, const std::string& run_id,
                                     const std::string& lease_id) const;
  void complete(const std::string& run_id, const std::string& lease_id, v1::RunResult result,
                const std::filesystem::path& uploaded);
  v1::RunState fail(const std::string& run_id, const std::string& lease_id, const std::string& error,
                    bool retryable);
  v1::RunState release(const std::string& run_id, const std::string& lease_id);

  // Requeues (or fails, or cancels) RUNNING runs whose lease expired; returns how many.
  int sweep_expired();

 private:
  int sweep_locked(std::int64_t now);
  v1::Campaign campaign_locked(const std::string& id);
  v1::Run run_locked(const std::string& id);
  void finish_packing_locked(const std::string& packing_id, v1::RunState state,
                             const std::string& error, std::int64_t now);
  void cancel_locked(const std::string& run_id, std::int64_t now);
  void migrate();
  void fill_breakage_split();  // schema v1 -> v2

  StoreOptions options_;
  std::mutex mutex_;
  std::unique_ptr<Db> db_;
  int lock_fd_ = -1;
};

std::int64_t now_ms();
void set_timestamp(google::protobuf::Timestamp* t, std::int64_t ms);
const char* state_name(v1::RunState s);

}  // namespace rubble::service
