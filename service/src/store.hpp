#pragma once
// The job queue: campaigns, configurations, runs and their links in one SQLite database
// (rubble.sqlite3 in the data directory, WAL), artifacts as files beside it
// (artifacts/<run>.<lease>.<random>.h5; older ones artifacts/<run>.<lease>.h5).
//
// Two connections, each guarded by its own mutex, so the store is safe to call from any number
// of gRPC threads:
//  - the write connection (mutex_): everything that changes the queue (lease, heartbeat,
//    complete, fail, release, sweep, submit, cancel, retry); every write is one BEGIN IMMEDIATE
//    transaction, and none holds mutex_ for long: a submission is stored in batches of at most
//    kSubmitBatch runs with mutex_ released between them, and campaign summaries are O(1)
//    (campaign_counts, kept by triggers), so a heartbeat waits at most one batch;
//  - the read connection (read_mutex_, read-only): campaign, list_campaigns, run, list_runs,
//    analysis_input, artifact. Each read is one snapshot (BEGIN ... COMMIT) and, in WAL mode,
//    never waits for a writer nor makes one wait: heartbeats and leases never queue behind a
//    campaign summary or a list.
// Schema version in PRAGMA user_version, migrated on open (see migrate()); then the artifacts
// directory is reconciled with the database (reconcile_report()).
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <unordered_map>
#include <vector>

#include "rubble/v1/rubble.pb.h"

namespace rubble::service {

class Db;

// 1: the schema; 2: shear results carry breakage_events_before/during_shearing where known
// (the v1 -> v2 step fills them in from the stored HDF5 files; see Store::migrate);
// 3: runs.completed_lease, campaigns.complete, campaign_counts (+ triggers), run_events.
inline constexpr int kSchemaVersion = 4;

// Most runs one submission transaction stores (mutex_ is released between two), and the time
// after which a batch ends early (checked every 16 runs).
inline constexpr std::size_t kSubmitBatch = 250;
inline constexpr std::chrono::milliseconds kSubmitBatchMillis{15};
// Most events Run.history carries (the latest ones).
inline constexpr int kMaxHistory = 200;
// Most bytes of an error a "failed" history event keeps.
inline constexpr std::size_t kMaxEventDetail = 500;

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

// created: this call stored the campaign (or completed one a dead server left half stored);
// false: it was already there, complete (campaign is then its current summary).
// new_runs: runs this call inserted (not those shared with other campaigns).
struct SubmitOutcome {
  v1::Campaign campaign;
  bool created = false;
  int new_runs = 0;
};

// What retry() requeued: each run now QUEUED or WAITING again, packings requeued along with
// their shear runs included (in the order they were requeued).
struct RetryOutcome {
  std::vector<std::string> run_ids;
};

// What the start-up reconciliation of artifacts/ with the database found.
//  quarantined: artifacts/*.h5 no runs.artifact_path names, moved to <data_dir>/quarantine/
//  missing:     runs.artifact_path values whose file does not exist (logged as errors)
struct ReconcileReport {
  int quarantined = 0;
  int missing = 0;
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

// A FIFO (ticket) mutex: whoever asked first gets it next. The write connection's lock, so that
// a submission releasing it between two batches cannot take it straight back (std::mutex is
// not fair) while heartbeats and leases wait: each waits for at most the holders queued before
// it. BasicLockable (std::lock_guard).
class FairMutex {
 public:
  void lock() {
    std::unique_lock l(m_);
    const std::uint64_t ticket = next_++;
    cv_.wait(l, [&] { return serving_ == ticket; });
  }
  void unlock() {
    {
      std::lock_guard l(m_);
      ++serving_;
    }
    cv_.notify_all();
  }

 private:
  std::mutex m_;
  std::condition_variable cv_;
  std::uint64_t next_ = 0, serving_ = 0;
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
  std::filesystem::path checkpoints_dir() const { return options_.data_dir / "checkpoints"; }

  // The start-up reconciliation's findings (constant after construction).
  const ReconcileReport& reconcile_report() const { return reconcile_; }

  // ---- campaigns ----
  // A campaign is visible (campaign, list_campaigns, list_runs, analysis_input, cancel, retry)
  // only once complete: its row is stored first with complete = 0, its runs in batches of
  // kSubmitBatch (each its own transaction, mutex_ released between), and the last batch sets
  // complete = 1. Until then: NOT_FOUND / not listed. Its runs are leasable as soon as stored.
  // Submissions of one campaign id are serialized (submit_locks_): of two concurrent ones,
  // exactly one gets created = true. A campaign left incomplete (the server died in the middle)
  // is completed by resubmitting it, idempotently (INSERT OR IGNORE), with created = true.
  // Resubmitting a complete campaign: created = false; a cancelled one: FAILED_PRECONDITION
  // (its runs are not revived; retry() does that). Cancelled runs this campaign shares with
  // others are revived (revive_for_submission_locked).
  SubmitOutcome submit(const NewCampaign& campaign);
  // O(1) in the campaign's size: the counts come from campaign_counts (per link, kind x state,
  // and the latest finished time), maintained by triggers in the transactions that change them.
  v1::Campaign campaign(const std::string& id);
  CampaignPage list_campaigns(int page_size, const std::string& page_token);
  v1::Campaign cancel_campaign(const std::string& id);
  std::vector<AnalysisConfiguration> analysis_input(const std::string& campaign_id);

  // Requeues FAILED and CANCELLED runs; exactly one of run_id and campaign_id is non-empty
  // (the caller checks). A run: FAILED or CANCELLED -> QUEUED (a shear run whose packing is not
  // SUCCEEDED -> WAITING, and a FAILED or CANCELLED packing is requeued along); any other state
  // -> ServiceError(FAILED_PRECONDITION) naming it; unknown -> NOT_FOUND. A campaign: all its
  // FAILED and CANCELLED runs the same way (packings first; in batches of kSubmitBatch), its
  // RUNNING runs lose a pending cancel request, and a cancelled campaign is active again
  // (cancelled = NULL); unknown or incomplete -> NOT_FOUND. Requeued runs: attempts = 0,
  // error = '', finished = NULL, history event "retried".
  RetryOutcome retry(const std::string& run_id, const std::string& campaign_id);

  // ---- runs ----
  // run(): with history (Run.history: the latest kMaxHistory events, oldest first).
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
  // Who holds a current lease, before an upload starts.
  //  already_stored: the run is SUCCEEDED with the result of this very lease (runs.completed_lease)
  //    and the same artifact_sha256 (`sha256`, hex, any case; empty never matches): a repeated
  //    Complete, to be answered accepted without reading further. worker/kind/... describe it.
  //  otherwise the lease must be current: NOT_FOUND (no such run) or ABORTED (stale), as
  //    heartbeat() does.
  // parameters_json and packing_id are the run's, for checking the upload against the run.
  struct LeaseHolder {
    std::string worker;
    v1::JobKind kind = v1::JOB_KIND_UNSPECIFIED;
    bool already_stored = false;
    std::string parameters_json;
    std::string packing_id;
  };
  LeaseHolder check_lease(const std::string& run_id, const std::string& lease_id,
                          const std::string& sha256 = {});
  // Moves a fully written, fsynced upload `tmp` to a name no other upload can have,
  // artifacts/<run>.<lease>.<16 random hex>.h5, with link(2) (which never replaces an existing
  // file), removes `tmp` and fsyncs the directory. Every filesystem failure (tmp is then removed
  // and nothing is left under the new name) is ServiceError(UNAVAILABLE, "the server cannot
  // store the upload of run X now: <reason>; keep the result and retry"). Called outside the
  // locks; complete() then records the returned path (or deletes it).
  std::filesystem::path store_upload(const std::filesystem::path& tmp, const std::string& run_id,
                                     const std::string& lease_id) const;
  // Records the result and `uploaded` (returned by store_upload: verified, durable) in one
  // transaction with the lease check; sets runs.completed_lease; history event "succeeded".
  // Returns true when stored; false when this lease's result with the same sha256 was already
  // stored (a repeated Complete that raced the first): `uploaded` is removed, the stored file
  // untouched. Stale lease or any error (SqliteError included): `uploaded` (and only that path,
  // never the run's stored artifact) is removed and the error rethrown (ABORTED when stale).
  bool complete(const std::string& run_id, const std::string& lease_id, v1::RunResult result,
                const std::filesystem::path& uploaded);
  v1::RunState fail(const std::string& run_id, const std::string& lease_id, const std::string& error,
                    bool retryable);
  v1::RunState release(const std::string& run_id, const std::string& lease_id);

  // Requeues (or fails, or cancels) RUNNING runs whose lease expired; returns how many.
  int sweep_expired();

  // ---- checkpoints (docs/service.md, "Checkpoints") ----
  // The server keeps the latest valid checkpoint of each unfinished run: a row of `checkpoints`
  // naming a file checkpoints/<run>.<sha256>.h5. A new one is stored (store_checkpoint) once it
  // is complete, verified and durable, in one transaction with the lease check; the previous
  // file is removed only after that commit. A run that ends (SUCCEEDED, FAILED, CANCELLED) loses
  // its row in the transaction that ends it (a trigger) and its file at the next
  // collect_checkpoint_files (the sweeper's, and at start-up).
  struct CheckpointRecord {
    std::uint64_t size = 0;
    std::string sha256;
    std::uint64_t steps = 0;
    double shear_displacement = 0.0;
    std::string phase;
  };
  // Links the verified, fsynced `tmp` (in checkpoints_dir()) into place and records it. Stale
  // lease: ABORTED (the new file removed, the previous checkpoint kept); filesystem failures:
  // UNAVAILABLE.
  v1::RunCheckpoint store_checkpoint(const std::string& run_id, const std::string& lease_id,
                                     const std::filesystem::path& tmp, const CheckpointRecord& record);
  // The checkpoint of a run held by a current lease (NOT_FOUND when it has none).
  ArtifactInfo checkpoint_for_lease(const std::string& run_id, const std::string& lease_id);
  // The worker could not resume from the leased checkpoint: drop it, with the reason in the
  // run's history ("checkpoint_refused"). Called by heartbeat() when its request says so.
  void refuse_checkpoint(const std::string& run_id, const std::string& lease_id, const std::string& reason);
  // Removes files of checkpoints/ that no row names and unfinished *.tmp uploads, of at least
  // `min_age` (a file being stored has no row for a moment; at start-up nothing is being
  // stored); returns how many.
  int collect_checkpoint_files(std::chrono::seconds min_age = std::chrono::seconds(60));

  // History events (run_events), written in the transaction of the transition they record:
  //   leased        "worker W, attempt N"
  //   lease_expired "worker W, attempt N of M: requeued | FAILED | CANCELLED"
  //   failed        the worker's error (at most kMaxEventDetail bytes), or why the run failed
  //                 (its packing failed, attempts exhausted)
  //   released      "worker W"
  //   succeeded     "worker W"
  //   cancelled     why (a request, its packing, a cancelled lease that ended)
  //   retried       "was FAILED|CANCELLED; now QUEUED|WAITING (...)"
  // Every transition into FAILED writes "failed", into CANCELLED "cancelled".

 private:
  // Members named *_locked run on the write connection with mutex_ held (inside a
  // Transaction when they write).
  int sweep_locked(std::int64_t now);
  // The campaign's summary on connection `db` (either one); NOT_FOUND when unknown or incomplete.
  static v1::Campaign campaign_locked(Db& db, const std::string& id);
  // The run on connection `db`; with its history when `history`.
  static v1::Run run_locked(Db& db, const std::string& id, bool history);
  void finish_packing_locked(const std::string& packing_id, v1::RunState state,
                             const std::string& error, std::int64_t now);
  void cancel_locked(const std::string& run_id, std::int64_t now);
  // The one "reopen a finished run" step: when the run is in state `from` (FAILED or CANCELLED),
  // moves it to `to` with attempts = 0, error, finished, cancel_requested = 0; true when it did.
  bool reopen_locked(const std::string& run_id, v1::RunState from, v1::RunState to, const std::string& error,
                     std::optional<std::int64_t> finished);
  // A submission wants run `run_id`: a CANCELLED run is reopened into `to`, a RUNNING one loses
  // its cancel request, and its priority is raised to `priority`.
  void revive_for_submission_locked(const std::string& run_id, v1::RunState to, const std::string& error,
                                    std::optional<std::int64_t> finished, int priority,
                                    const std::string& campaign_id, std::int64_t now);
  // submit()'s steps (store.cpp says what each does).
  struct PackingState {
    v1::RunState state;
    std::string error;
  };
  using PackingStates = std::unordered_map<std::string, PackingState>;
  bool begin_submission_locked(const NewCampaign& nc, std::int64_t now, SubmitOutcome& out);
  void store_packing_locked(const NewCampaign& nc, const NewRun& p, std::int64_t now, SubmitOutcome& out);
  void store_shear_run_locked(const NewCampaign& nc, const NewRun& r, PackingStates& packing_state, std::int64_t now,
                              SubmitOutcome& out);
  // retry() of one run (and its packing), appending to `out`; false when not FAILED/CANCELLED.
  bool requeue_locked(const std::string& run_id, std::int64_t now, const std::string& why,
                      std::vector<std::string>& out);
  void migrate();
  void fill_breakage_split();  // schema v1 -> v2
  void reconcile();            // artifacts/ against runs.artifact_path (constructor)

  StoreOptions options_;
  FairMutex mutex_;              // the write connection db_ (FIFO)
  std::unique_ptr<Db> db_;
  std::mutex read_mutex_;        // the read connection rdb_
  std::unique_ptr<Db> rdb_;
  std::mutex submit_locks_mutex_;  // submit_locks_
  std::unordered_map<std::string, std::shared_ptr<std::mutex>> submit_locks_;  // per campaign id
  ReconcileReport reconcile_;
  // WAL checkpoints off the write path: a connection of their own, a thread that runs a PASSIVE
  // checkpoint every 500 ms (it never blocks the writer nor the readers), and submit() running
  // one between batches, so commits under mutex_ do not copy the WAL back themselves (the write
  // connection's automatic checkpoint, at 256 MB of WAL, is only a backstop).
  void checkpoint_loop();
  void checkpoint_passive();  // one PASSIVE checkpoint on cdb_ (cdb_mutex_)
  std::mutex cdb_mutex_;
  std::unique_ptr<Db> cdb_;
  std::chrono::steady_clock::time_point last_checkpoint_error_{};
  std::mutex checkpoint_mutex_;
  std::condition_variable checkpoint_cv_;
  bool checkpoint_stop_ = false;
  std::thread checkpointer_;
  int lock_fd_ = -1;
};

std::int64_t now_ms();
void set_timestamp(google::protobuf::Timestamp* t, std::int64_t ms);

}  // namespace rubble::service
