#include "store.hpp"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <random>
#include <stdexcept>
#include <system_error>

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include "db.hpp"
#include "rubble/h5io.hpp"
#include "status.hpp"

namespace rubble::service {

namespace fs = std::filesystem;
using grpc::StatusCode;

std::int64_t now_ms() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

void set_timestamp(google::protobuf::Timestamp* t, std::int64_t ms) {
  std::int64_t s = ms / 1000;
  std::int64_t rem = ms % 1000;
  if (rem < 0) {
    rem += 1000;
    s -= 1;
  }
  t->set_seconds(s);
  t->set_nanos(static_cast<std::int32_t>(rem * 1000000));
}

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

namespace {

constexpr int kWaiting = v1::RUN_STATE_WAITING;
constexpr int kQueued = v1::RUN_STATE_QUEUED;
constexpr int kRunning = v1::RUN_STATE_RUNNING;
constexpr int kSucceeded = v1::RUN_STATE_SUCCEEDED;
constexpr int kFailed = v1::RUN_STATE_FAILED;
constexpr int kCancelled = v1::RUN_STATE_CANCELLED;
constexpr int kPacking = v1::JOB_KIND_PACKING;
constexpr int kShear = v1::JOB_KIND_SHEAR;

// The partial indexes and the queries that use them spell states as literals (1, 2, 3).
static_assert(kWaiting == 1 && kQueued == 2 && kRunning == 3);

constexpr std::size_t kMaxErrorLength = 8000;

// ---- schema ---------------------------------------------------------------------------------
//
// Times are integer milliseconds since the Unix epoch (UTC). States and kinds are the numeric
// values of the proto enums. Runs are shared: a run (same identity) may be linked to several
// campaigns through campaign_runs; packings are runs of kind PACKING linked with configuration ''.
constexpr const char* kSchemaV1 = R"sql(
CREATE TABLE campaigns(
  seq                 INTEGER PRIMARY KEY AUTOINCREMENT,
  id                  TEXT NOT NULL UNIQUE,
  name                TEXT NOT NULL,
  spec_sha            TEXT NOT NULL,
  spec_pb             BLOB NOT NULL,
  priority            INTEGER NOT NULL,
  max_attempts        INTEGER NOT NULL,
  configuration_count INTEGER NOT NULL,
  packing_seed_count  INTEGER NOT NULL,
  created             INTEGER NOT NULL,
  cancelled           INTEGER
);
CREATE TABLE configurations(
  campaign_id     TEXT NOT NULL REFERENCES campaigns(id),
  position        INTEGER NOT NULL,
  name            TEXT NOT NULL,
  grp             TEXT NOT NULL,
  parameters_pb   BLOB NOT NULL,
  parameters_json TEXT NOT NULL,
  size            TEXT NOT NULL,
  box_length      REAL NOT NULL,
  pressure        REAL NOT NULL,
  cohesion        REAL NOT NULL,
  PRIMARY KEY(campaign_id, name)
);
CREATE TABLE runs(
  seq              INTEGER PRIMARY KEY AUTOINCREMENT,
  id               TEXT NOT NULL UNIQUE,
  kind             INTEGER NOT NULL,
  parameters_json  TEXT NOT NULL,
  packing_seed     INTEGER NOT NULL,
  packing_id       TEXT REFERENCES runs(id),
  priority         INTEGER NOT NULL,
  state            INTEGER NOT NULL,
  attempts         INTEGER NOT NULL DEFAULT 0,
  max_attempts     INTEGER NOT NULL,
  cancel_requested INTEGER NOT NULL DEFAULT 0,
  lease_id         TEXT,
  lease_expires    INTEGER,
  worker           TEXT,
  progress_pb      BLOB,
  error            TEXT NOT NULL DEFAULT '',
  result_pb        BLOB,
  artifact_path    TEXT,
  artifact_size    INTEGER,
  artifact_sha256  TEXT,
  created          INTEGER NOT NULL,
  started          INTEGER,
  finished         INTEGER
);
-- Partial indexes: each holds only the rows in the state it serves, so a state change touches
-- few index pages.
CREATE INDEX runs_queue ON runs(kind, priority DESC, seq) WHERE state = 2;
CREATE INDEX runs_expiry ON runs(lease_expires) WHERE state = 3;
CREATE INDEX runs_waiting ON runs(packing_id) WHERE state = 1;
CREATE INDEX runs_lease ON runs(lease_id) WHERE lease_id IS NOT NULL;
CREATE TABLE campaign_runs(
  link          INTEGER PRIMARY KEY AUTOINCREMENT,
  campaign_id   TEXT NOT NULL REFERENCES campaigns(id),
  run_id        TEXT NOT NULL REFERENCES runs(id),
  configuration TEXT NOT NULL,
  grp           TEXT NOT NULL,
  UNIQUE(campaign_id, run_id, configuration)
);
CREATE INDEX campaign_runs_order ON campaign_runs(campaign_id);
CREATE INDEX campaign_runs_run ON campaign_runs(run_id);
)sql";

// The columns run_from_row reads, in order (0..14).
#define RUN_COLUMNS                                                                                  \
  "r.id, r.kind, r.parameters_json, r.packing_seed, r.packing_id, r.priority, r.state, r.attempts, " \
  "r.max_attempts, r.progress_pb, r.error, r.result_pb, r.created, r.started, r.finished"
constexpr int kRunColumns = 15;

void run_from_row(const Query& q, v1::Run* r) {
  r->set_id(q.text(0));
  r->set_kind(static_cast<v1::JobKind>(q.i32(1)));
  r->set_parameters_json(q.text(2));
  r->set_packing_seed(static_cast<std::uint64_t>(q.i64(3)));
  r->set_packing_id(q.text(4));
  r->set_priority(q.i32(5));
  r->set_state(static_cast<v1::RunState>(q.i32(6)));
  r->set_attempts(q.i32(7));
  r->set_max_attempts(q.i32(8));
  if (!q.is_null(9)) r->mutable_progress()->ParseFromString(q.blob(9));
  r->set_error(q.text(10));
  if (!q.is_null(11)) r->mutable_result()->ParseFromString(q.blob(11));
  set_timestamp(r->mutable_created(), q.i64(12));
  if (!q.is_null(13)) set_timestamp(r->mutable_started(), q.i64(13));
  if (!q.is_null(14)) set_timestamp(r->mutable_finished(), q.i64(14));
}

// Opaque page tokens: hex of "<tag>:<sort key>".
std::string make_token(char tag, std::int64_t key) {
  const std::string plain = fmt::format("{}:{}", tag, key);
  static constexpr char digits[] = "0123456789abcdef";
  std::string out;
  for (unsigned char c : plain) {
    out += digits[c >> 4];
    out += digits[c & 15];
  }
  return out;
}

std::int64_t parse_token(const std::string& token, char tag, std::int64_t empty_value) {
  if (token.empty()) return empty_value;
  const auto bad = [&] {
    return ServiceError(StatusCode::INVALID_ARGUMENT,
                        fmt::format("page_token '{:.40}' is not a token this server handed out; pass "
                                    "next_page_token from the previous page, or '' for the first",
                                    token));
  };
  if (token.size() % 2 != 0 || token.size() > 64) throw bad();
  std::string plain;
  for (std::size_t i = 0; i < token.size(); i += 2) {
    int v = 0;
    for (int k = 0; k < 2; ++k) {
      const char c = token[i + static_cast<std::size_t>(k)];
      int d;
      if (c >= '0' && c <= '9') d = c - '0';
      else if (c >= 'a' && c <= 'f') d = c - 'a' + 10;
      else throw bad();
      v = v * 16 + d;
    }
    plain += static_cast<char>(v);
  }
  if (plain.size() < 3 || plain[0] != tag || plain[1] != ':') throw bad();
  std::int64_t key = 0;
  for (std::size_t i = 2; i < plain.size(); ++i) {
    if (plain[i] < '0' || plain[i] > '9' || i > 20) throw bad();
    key = key * 10 + (plain[i] - '0');
  }
  return key;
}

std::string random_hex128() {
  static std::mutex m;
  static std::random_device rd;
  std::uint32_t w[4];
  {
    std::lock_guard lock(m);
    for (auto& x : w) x = rd();
  }
  return fmt::format("{:08x}{:08x}{:08x}{:08x}", w[0], w[1], w[2], w[3]);
}

std::string clip(const std::string& s) {
  if (s.size() <= kMaxErrorLength) return s;
  return s.substr(0, kMaxErrorLength) + " [...]";
}

void fsync_dir(const fs::path& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY);
  if (fd >= 0) {
    ::fsync(fd);
    ::close(fd);
  }
}

struct LeaseRow {
  bool found = false;
  int state = 0;
  int kind = 0;
  int attempts = 0;
  int max_attempts = 0;
  bool cancel_requested = false;
  std::string lease_id;
  std::string worker;
  std::string error;
  std::string packing_id;
  std::int64_t lease_expires = 0;  // ms since the epoch
};

LeaseRow load_lease_row(Db& db, const std::string& run_id) {
  LeaseRow row;
  auto q = db.query(
      "SELECT state, kind, attempts, max_attempts, cancel_requested, COALESCE(lease_id, ''), "
      "COALESCE(worker, ''), error, COALESCE(packing_id, ''), COALESCE(lease_expires, 0) FROM runs WHERE id = ?1",
      run_id);
  if (q.step()) {
    row.found = true;
    row.state = q.i32(0);
    row.kind = q.i32(1);
    row.attempts = q.i32(2);
    row.max_attempts = q.i32(3);
    row.cancel_requested = q.i64(4) != 0;
    row.lease_id = q.text(5);
    row.worker = q.text(6);
    row.error = q.text(7);
    row.packing_id = q.text(8);
    row.lease_expires = q.i64(9);
  }
  return row;
}

// The run's row when `lease_id` is its current lease; ServiceError otherwise.
LeaseRow require_lease(Db& db, const std::string& run_id, const std::string& lease_id) {
  LeaseRow row = load_lease_row(db, run_id);
  if (!row.found) throw ServiceError(StatusCode::NOT_FOUND, fmt::format("no run with id '{:.80}'", run_id));
  if (row.state != kRunning || row.lease_id != lease_id) {
    throw ServiceError(StatusCode::ABORTED,
                       fmt::format("stale lease: run {} is {} and no longer held by this lease (it "
                                   "expired or the run was requeued); drop the run",
                                   run_id, state_name(static_cast<v1::RunState>(row.state))));
  }
  // Expired is expired, whether or not the once-a-second sweep has requeued the run yet.
  if (row.lease_expires < now_ms())
    throw ServiceError(StatusCode::ABORTED,
                       fmt::format("stale lease: the lease of run {} expired {} ms ago; drop the run", run_id,
                                   now_ms() - row.lease_expires));
  return row;
}

}  // namespace

// ---- open, lock, migrate -------------------------------------------------------------------------

Store::Store(const StoreOptions& options) : options_(options) {
  std::error_code ec;
  fs::create_directories(options_.data_dir, ec);
  if (ec) throw ServiceError(StatusCode::INTERNAL, fmt::format("cannot create data directory {}: {}", options_.data_dir.string(), ec.message()));
  fs::create_directories(artifacts_dir(), ec);
  if (ec) throw ServiceError(StatusCode::INTERNAL, fmt::format("cannot create {}: {}", artifacts_dir().string(), ec.message()));

  // One server per data directory: an exclusive lock the kernel drops when the process dies.
  const fs::path lock_path = options_.data_dir / "rubble.lock";
  lock_fd_ = ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (lock_fd_ < 0)
    throw ServiceError(StatusCode::INTERNAL, fmt::format("cannot open {}: {}", lock_path.string(), std::strerror(errno)));
  if (::flock(lock_fd_, LOCK_EX | LOCK_NB) != 0) {
    ::close(lock_fd_);
    lock_fd_ = -1;
    throw ServiceError(StatusCode::FAILED_PRECONDITION,
                       fmt::format("data directory {} is in use by another rubble-server (lock {})",
                                   options_.data_dir.string(), lock_path.string()));
  }

  // Uploads that never finished (the server stopped mid-upload) are garbage.
  for (const auto& entry : fs::directory_iterator(artifacts_dir(), ec)) {
    if (entry.path().extension() == ".tmp") fs::remove(entry.path(), ec);
  }

  db_ = std::make_unique<Db>((options_.data_dir / "rubble.sqlite3").string());
  db_->exec("PRAGMA busy_timeout = 10000");
  db_->exec("PRAGMA journal_mode = WAL");
  db_->exec("PRAGMA synchronous = FULL");
  db_->exec("PRAGMA foreign_keys = ON");
  migrate();
}

Store::~Store() {
  db_.reset();
  if (lock_fd_ >= 0) ::close(lock_fd_);
}

// Schema migrations, one step per version: user_version N -> N + 1 inside one transaction.
//   0 -> 1  the schema (kSchemaV1)
//   1 -> 2  results (result_pb, a RunResult) of succeeded shear runs stored without
//           breakage_events_before/during_shearing get them from their HDF5 file's /summary,
//           where the file has them (fill_breakage_split)
void Store::migrate() {
  const std::int64_t version = db_->pragma_int("user_version");
  if (version > kSchemaVersion) {
    throw ServiceError(StatusCode::FAILED_PRECONDITION,
                       fmt::format("database schema version {} is newer than this server's ({}); "
                                   "use a newer rubble-server",
                                   version, kSchemaVersion));
  }
  for (std::int64_t v = version; v < kSchemaVersion; ++v) {
    Transaction t(*db_);
    switch (v) {
      case 0:
        db_->exec(kSchemaV1);
        break;
      case 1:
        fill_breakage_split();
        break;
      default:
        throw ServiceError(StatusCode::INTERNAL, fmt::format("no migration from schema version {}", v));
    }
    db_->exec(fmt::format("PRAGMA user_version = {}", v + 1).c_str());
    t.commit();
    spdlog::info("database schema migrated from version {} to {}", v, v + 1);
  }
}

// v1 -> v2. A result stored before the split existed has breakage_events but not the events
// before and during shearing. The run's HDF5 file holds them in /summary when the engine that
// wrote it knew them (the engine version did not change with the split, so such files exist);
// then they go into the result, checked like a worker's (the file's breakage_events must equal
// the result's). Otherwise the fields stay unset: the result's split is unknown, and the
// analysis leaves the run out of those two statistics.
void Store::fill_breakage_split() {
  struct Stored {
    std::string id, result_pb, artifact_path;
  };
  std::vector<Stored> stored;
  {
    auto q = db_->query(
        "SELECT id, result_pb, COALESCE(artifact_path, '') FROM runs WHERE kind = ?1 AND state = ?2 AND "
        "result_pb IS NOT NULL",
        kShear, kSucceeded);
    while (q.step()) stored.push_back({q.text(0), q.blob(1), q.text(2)});
  }
  if (stored.empty()) return;  // a new database, or nothing succeeded yet
  std::size_t filled = 0, had = 0;
  std::vector<std::string> unknown;
  for (const Stored& s : stored) {
    v1::RunResult r;
    if (!r.ParseFromString(s.result_pb)) {
      unknown.push_back(fmt::format("{}: the stored result does not parse", s.id));
      continue;
    }
    if (r.has_breakage_events_before_shearing() && r.has_breakage_events_during_shearing()) {
      ++had;
      continue;
    }
    try {
      if (s.artifact_path.empty()) throw std::runtime_error("no artifact");
      const StoredRunSummary file = read_run_summary((options_.data_dir / s.artifact_path).string());
      const ShearRunSummary& f = file.summary;
      if (f.breakage_events != r.breakage_events())
        throw std::runtime_error(fmt::format("its file has breakage_events = {}, the result {}", f.breakage_events,
                                             r.breakage_events()));
      r.set_breakage_events_before_shearing(f.breakage_events_before_shearing);
      r.set_breakage_events_during_shearing(f.breakage_events_during_shearing);
      check_result(r, v1::JOB_KIND_SHEAR);
    } catch (const std::exception& e) {
      unknown.push_back(fmt::format("{}: {}", s.id, e.what()));
      continue;
    }
    db_->query("UPDATE runs SET result_pb = ?2 WHERE id = ?1", s.id, Blob{r.SerializeAsString()}).run();
    ++filled;
  }
  spdlog::info("schema 1 -> 2: breakage events before and during shearing of {} succeeded shear runs: {} read "
               "from their HDF5 files, {} already in the result, {} unknown",
               stored.size(), filled, had, unknown.size());
  for (std::size_t k = 0; k < unknown.size() && k < 5; ++k)
    spdlog::info("  unknown: run {:.300}", unknown[k]);
  if (unknown.size() > 5) spdlog::info("  ... and {} more", unknown.size() - 5);
}

void check_result(const v1::RunResult& r, v1::JobKind kind) {
  const bool before = r.has_breakage_events_before_shearing();
  const bool during = r.has_breakage_events_during_shearing();
  if (kind == v1::JOB_KIND_SHEAR && !(before && during)) {
    throw ServiceError(StatusCode::INVALID_ARGUMENT,
                       fmt::format("header.result.{} is unset: a shear run's result must give the breakage events "
                                   "before and during shearing (breakage_events_before_shearing + "
                                   "breakage_events_during_shearing = breakage_events = {} events); is the worker "
                                   "older than the server? nothing stored",
                                   before ? "breakage_events_during_shearing" : "breakage_events_before_shearing",
                                   r.breakage_events()));
  }
  if (!before && !during) return;
  if (before != during)
    throw ServiceError(StatusCode::INVALID_ARGUMENT,
                       fmt::format("header.result.{} is set but {} is not: give both or neither; nothing stored",
                                   before ? "breakage_events_before_shearing" : "breakage_events_during_shearing",
                                   before ? "breakage_events_during_shearing" : "breakage_events_before_shearing"));
  const std::uint64_t b = r.breakage_events_before_shearing(), d = r.breakage_events_during_shearing();
  if (b > r.breakage_events() || d != r.breakage_events() - b)
    throw ServiceError(StatusCode::INVALID_ARGUMENT,
                       fmt::format("header.result.breakage_events_before_shearing = {} events + "
                                   "breakage_events_during_shearing = {} events do not add up to breakage_events = {} "
                                   "events; nothing stored",
                                   b, d, r.breakage_events()));
}

// ---- campaigns --------------------------------------------------------------------------------

v1::Campaign Store::campaign_locked(const std::string& id) {
  v1::Campaign c;
  std::int64_t created = 0;
  std::optional<std::int64_t> cancelled;
  {
    auto q = db_->query(
        "SELECT id, name, priority, configuration_count, packing_seed_count, created, cancelled "
        "FROM campaigns WHERE id = ?1",
        id);
    if (!q.step()) throw ServiceError(StatusCode::NOT_FOUND, fmt::format("no campaign with id '{:.80}'", id));
    c.set_id(q.text(0));
    c.set_name(q.text(1));
    c.set_priority(q.i32(2));
    c.set_configuration_count(q.i32(3));
    c.set_packing_seed_count(q.i32(4));
    created = q.i64(5);
    if (!q.is_null(6)) cancelled = q.i64(6);
  }
  set_timestamp(c.mutable_created(), created);
  std::int64_t last_finished = created;
  bool active = false;
  auto q = db_->query(
      "SELECT r.kind, r.state, COUNT(*), MAX(r.finished) FROM campaign_runs cr "
      "JOIN runs r ON r.id = cr.run_id WHERE cr.campaign_id = ?1 GROUP BY r.kind, r.state",
      id);
  while (q.step()) {
    v1::RunCounts* counts = q.i32(0) == kPacking ? c.mutable_packings() : c.mutable_shear_runs();
    const std::int64_t n = q.i64(2);
    switch (q.i32(1)) {
      case kWaiting: counts->set_waiting(counts->waiting() + n); active = true; break;
      case kQueued: counts->set_queued(counts->queued() + n); active = true; break;
      case kRunning: counts->set_running(counts->running() + n); active = true; break;
      case kSucceeded: counts->set_succeeded(counts->succeeded() + n); break;
      case kFailed: counts->set_failed(counts->failed() + n); break;
      case kCancelled: counts->set_cancelled(counts->cancelled() + n); break;
      default: break;
    }
    counts->set_total(counts->total() + n);
    if (!q.is_null(3)) last_finished = std::max(last_finished, q.i64(3));
  }
  if (cancelled) {
    c.set_state(v1::CAMPAIGN_STATE_CANCELLED);
    set_timestamp(c.mutable_finished(), *cancelled);
  } else if (!active) {
    c.set_state(v1::CAMPAIGN_STATE_DONE);
    set_timestamp(c.mutable_finished(), last_finished);
  } else {
    c.set_state(v1::CAMPAIGN_STATE_ACTIVE);
  }
  return c;
}

SubmitOutcome Store::submit(const NewCampaign& nc) {
  std::lock_guard lock(mutex_);
  SubmitOutcome out;
  {
    auto q = db_->query("SELECT 1 FROM campaigns WHERE id = ?1", nc.id);
    if (q.step()) {
      out.campaign = campaign_locked(nc.id);
      return out;
    }
  }
  const std::int64_t now = now_ms();
  Transaction t(*db_);
  db_->query(
         "INSERT INTO campaigns(id, name, spec_sha, spec_pb, priority, max_attempts, "
         "configuration_count, packing_seed_count, created) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
         nc.id, nc.name, nc.spec_sha, Blob{nc.spec_pb}, nc.priority, nc.max_attempts,
         static_cast<int>(nc.configurations.size()), nc.packing_seed_count, now)
      .run();
  for (std::size_t i = 0; i < nc.configurations.size(); ++i) {
    const NewConfiguration& c = nc.configurations[i];
    db_->query(
           "INSERT INTO configurations(campaign_id, position, name, grp, parameters_pb, "
           "parameters_json, size, box_length, pressure, cohesion) "
           "VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
           nc.id, static_cast<int>(i), c.name, c.group, Blob{c.parameters_pb}, c.parameters_json,
           c.size, c.box_length, c.pressure, c.cohesion)
        .run();
  }

  // Packings: new ones QUEUED; cancelled ones revived (this campaign wants them).
  struct PackingState {
    int state;
    std::string error;
  };
  std::unordered_map<std::string, PackingState> packing_state;
  for (const NewRun& p : nc.packings) {
    db_->query(
           "INSERT OR IGNORE INTO runs(id, kind, parameters_json, packing_seed, priority, state, "
           "max_attempts, created) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
           p.id, kPacking, p.parameters_json, p.packing_seed, nc.priority, kQueued, nc.max_attempts, now)
        .run();
    if (db_->changes() > 0) {
      ++out.new_runs;
    } else {
      db_->query(
             "UPDATE runs SET state = ?2, attempts = 0, error = '', cancel_requested = 0, finished = NULL "
             "WHERE id = ?1 AND state = ?3",
             p.id, kQueued, kCancelled)
          .run();
      db_->query("UPDATE runs SET cancel_requested = 0 WHERE id = ?1 AND state = ?2", p.id, kRunning).run();
      db_->query("UPDATE runs SET priority = MAX(priority, ?2) WHERE id = ?1", p.id, nc.priority).run();
    }
    db_->query("INSERT OR IGNORE INTO campaign_runs(campaign_id, run_id, configuration, grp) VALUES (?1, ?2, '', '')",
               nc.id, p.id)
        .run();
    auto q = db_->query("SELECT state, error FROM runs WHERE id = ?1", p.id);
    if (q.step()) packing_state[p.id] = PackingState{q.i32(0), q.text(1)};
  }

  // Shear runs: QUEUED when the packing is done, FAILED when it failed, WAITING otherwise.
  for (const NewRun& r : nc.shear_runs) {
    const PackingState& ps = packing_state.at(r.packing_id);
    int state = kWaiting;
    std::string error;
    std::optional<std::int64_t> finished;
    if (ps.state == kSucceeded) {
      state = kQueued;
    } else if (ps.state == kFailed) {
      state = kFailed;
      error = clip(fmt::format("packing {} failed: {}", r.packing_id, ps.error));
      finished = now;
    }
    db_->query(
           "INSERT OR IGNORE INTO runs(id, kind, parameters_json, packing_seed, packing_id, priority, "
           "state, max_attempts, error, created, finished) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
           r.id, kShear, r.parameters_json, r.packing_seed, r.packing_id, nc.priority, state,
           nc.max_attempts, error, now, finished)
        .run();
    if (db_->changes() > 0) {
      ++out.new_runs;
    } else {
      db_->query(
             "UPDATE runs SET state = ?2, attempts = 0, error = ?4, cancel_requested = 0, finished = ?5 "
             "WHERE id = ?1 AND state = ?3",
             r.id, state, kCancelled, error, finished)
          .run();
      db_->query("UPDATE runs SET cancel_requested = 0 WHERE id = ?1 AND state = ?2", r.id, kRunning).run();
      db_->query("UPDATE runs SET priority = MAX(priority, ?2) WHERE id = ?1", r.id, nc.priority).run();
    }
    const NewConfiguration& c = nc.configurations.at(static_cast<std::size_t>(r.configuration));
    db_->query("INSERT OR IGNORE INTO campaign_runs(campaign_id, run_id, configuration, grp) VALUES (?1, ?2, ?3, ?4)",
               nc.id, r.id, c.name, c.group)
        .run();
  }
  t.commit();
  out.created = true;
  out.campaign = campaign_locked(nc.id);
  return out;
}

v1::Campaign Store::campaign(const std::string& id) {
  std::lock_guard lock(mutex_);
  return campaign_locked(id);
}

CampaignPage Store::list_campaigns(int page_size, const std::string& page_token) {
  std::lock_guard lock(mutex_);
  const std::int64_t before = parse_token(page_token, 'c', INT64_MAX);
  CampaignPage page;
  std::vector<std::pair<std::int64_t, std::string>> ids;
  {
    auto q = db_->query("SELECT seq, id FROM campaigns WHERE seq < ?1 ORDER BY seq DESC LIMIT ?2", before,
                        page_size + 1);
    while (q.step()) ids.emplace_back(q.i64(0), q.text(1));
  }
  const bool more = ids.size() > static_cast<std::size_t>(page_size);
  if (more) ids.resize(static_cast<std::size_t>(page_size));
  for (const auto& [seq, id] : ids) page.campaigns.push_back(campaign_locked(id));
  if (more && !ids.empty()) page.next_page_token = make_token('c', ids.back().first);
  return page;
}

// Cancels one run: WAITING/QUEUED at once (a packing takes its waiting shear runs along),
// RUNNING flagged (the worker hears it through its heartbeat), finished runs untouched.
void Store::cancel_locked(const std::string& run_id, std::int64_t now) {
  LeaseRow row = load_lease_row(*db_, run_id);
  if (!row.found) return;
  if (row.state == kWaiting || row.state == kQueued) {
    db_->query("UPDATE runs SET state = ?2, finished = ?3 WHERE id = ?1", run_id, kCancelled, now).run();
    if (row.kind == kPacking) finish_packing_locked(run_id, v1::RUN_STATE_CANCELLED, "", now);
  } else if (row.state == kRunning) {
    db_->query("UPDATE runs SET cancel_requested = 1 WHERE id = ?1", run_id).run();
  }
}

v1::Campaign Store::cancel_campaign(const std::string& id) {
  std::lock_guard lock(mutex_);
  v1::Campaign c = campaign_locked(id);
  if (c.state() == v1::CAMPAIGN_STATE_CANCELLED) return c;
  const std::int64_t now = now_ms();
  Transaction t(*db_);
  db_->query("UPDATE campaigns SET cancelled = ?2 WHERE id = ?1", id, now).run();
  // Runs still to do that no other live campaign needs.
  std::vector<std::string> runs;
  {
    auto q = db_->query(
        "SELECT DISTINCT cr.run_id FROM campaign_runs cr JOIN runs r ON r.id = cr.run_id "
        "WHERE cr.campaign_id = ?1 AND r.state IN (?2, ?3, ?4) AND NOT EXISTS ("
        "  SELECT 1 FROM campaign_runs o JOIN campaigns oc ON oc.id = o.campaign_id "
        "  WHERE o.run_id = cr.run_id AND oc.cancelled IS NULL) "
        "ORDER BY r.kind DESC",  // shear runs first, then their packings
        id, kWaiting, kQueued, kRunning);
    while (q.step()) runs.push_back(q.text(0));
  }
  for (const auto& r : runs) cancel_locked(r, now);
  t.commit();
  spdlog::info("campaign {} cancelled ({} unfinished runs cancelled or flagged)", id, runs.size());
  return campaign_locked(id);
}

std::vector<AnalysisConfiguration> Store::analysis_input(const std::string& campaign_id) {
  std::lock_guard lock(mutex_);
  {
    auto q = db_->query("SELECT 1 FROM campaigns WHERE id = ?1", campaign_id);
    if (!q.step()) throw ServiceError(StatusCode::NOT_FOUND, fmt::format("no campaign with id '{:.80}'", campaign_id));
  }
  std::vector<AnalysisConfiguration> out;
  std::unordered_map<std::string, std::size_t> index;
  {
    auto q = db_->query(
        "SELECT name, grp, parameters_json, size, box_length, pressure, cohesion FROM configurations "
        "WHERE campaign_id = ?1 ORDER BY position",
        campaign_id);
    while (q.step()) {
      AnalysisConfiguration c;
      c.name = q.text(0);
      c.group = q.text(1);
      c.parameters_json = q.text(2);
      c.size = q.text(3);
      c.box_length = q.f64(4);
      c.pressure = q.f64(5);
      c.cohesion = q.f64(6);
      index[c.name] = out.size();
      out.push_back(std::move(c));
    }
  }
  auto q = db_->query(
      "SELECT cr.configuration, r.id, r.result_pb FROM campaign_runs cr JOIN runs r ON r.id = cr.run_id "
      "WHERE cr.campaign_id = ?1 AND r.kind = ?2 AND r.state = ?3 AND r.result_pb IS NOT NULL ORDER BY cr.link",
      campaign_id, kShear, kSucceeded);
  while (q.step()) {
    auto it = index.find(q.text(0));
    if (it == index.end()) continue;
    v1::RunResult result;
    if (!result.ParseFromString(q.blob(2))) continue;
    out[it->second].results.emplace_back(q.text(1), std::move(result));
  }
  return out;
}

// ---- runs -------------------------------------------------------------------------------------

v1::Run Store::run_locked(const std::string& id) {
  auto q = db_->query(
      "SELECT " RUN_COLUMNS ", COALESCE(cr.campaign_id, ''), COALESCE(cr.configuration, ''), "
      "COALESCE(cr.grp, '') FROM runs r LEFT JOIN campaign_runs cr ON cr.link = "
      "(SELECT MIN(link) FROM campaign_runs WHERE run_id = r.id) WHERE r.id = ?1",
      id);
  if (!q.step()) throw ServiceError(StatusCode::NOT_FOUND, fmt::format("no run with id '{:.80}'", id));
  v1::Run r;
  run_from_row(q, &r);
  r.set_campaign_id(q.text(kRunColumns));
  r.set_configuration(q.text(kRunColumns + 1));
  r.set_group(q.text(kRunColumns + 2));
  return r;
}

v1::Run Store::run(const std::string& id) {
  std::lock_guard lock(mutex_);
  return run_locked(id);
}

RunPage Store::list_runs(const RunFilter& f) {
  std::lock_guard lock(mutex_);
  RunPage page;
  const int limit = f.page_size + 1;
  // Both queries select the run columns, then campaign, configuration, group and the sort key;
  // one row past the page says there is a next page, whose token is the last key shown.
  auto read_page = [&](auto& q, char token_kind) {
    std::int64_t last_key = 0;
    while (q.step()) {
      if (page.runs.size() == static_cast<std::size_t>(f.page_size)) {
        page.next_page_token = make_token(token_kind, last_key);
        break;
      }
      v1::Run& r = page.runs.emplace_back();
      run_from_row(q, &r);
      r.set_campaign_id(q.text(kRunColumns));
      r.set_configuration(q.text(kRunColumns + 1));
      r.set_group(q.text(kRunColumns + 2));
      last_key = q.i64(kRunColumns + 3);
    }
    return page;
  };
  if (!f.campaign_id.empty()) {
    const std::int64_t after = parse_token(f.page_token, 'l', 0);
    {
      auto q = db_->query("SELECT 1 FROM campaigns WHERE id = ?1", f.campaign_id);
      if (!q.step()) throw ServiceError(StatusCode::NOT_FOUND, fmt::format("no campaign with id '{:.80}'", f.campaign_id));
    }
    {
      auto q = db_->query(
          "SELECT COUNT(*) FROM campaign_runs cr JOIN runs r ON r.id = cr.run_id WHERE cr.campaign_id = ?1 "
          "AND (?2 = 0 OR r.state = ?2) AND (?3 = 0 OR r.kind = ?3) AND (?4 = '' OR cr.configuration = ?4)",
          f.campaign_id, static_cast<int>(f.state), static_cast<int>(f.kind), f.configuration);
      if (q.step()) page.total_size = q.i64(0);
    }
    auto q = db_->query(
        "SELECT " RUN_COLUMNS ", cr.campaign_id, cr.configuration, cr.grp, cr.link FROM campaign_runs cr "
        "JOIN runs r ON r.id = cr.run_id WHERE cr.campaign_id = ?1 AND cr.link > ?2 "
        "AND (?3 = 0 OR r.state = ?3) AND (?4 = 0 OR r.kind = ?4) AND (?5 = '' OR cr.configuration = ?5) "
        "ORDER BY cr.link LIMIT ?6",
        f.campaign_id, after, static_cast<int>(f.state), static_cast<int>(f.kind), f.configuration, limit);
    return read_page(q, 'l');
  }
  const std::int64_t after = parse_token(f.page_token, 'r', 0);
  {
    auto q = db_->query(
        "SELECT COUNT(*) FROM runs r WHERE (?1 = 0 OR r.state = ?1) AND (?2 = 0 OR r.kind = ?2) AND "
        "(?3 = '' OR EXISTS (SELECT 1 FROM campaign_runs x WHERE x.run_id = r.id AND x.configuration = ?3))",
        static_cast<int>(f.state), static_cast<int>(f.kind), f.configuration);
    if (q.step()) page.total_size = q.i64(0);
  }
  auto q = db_->query(
      "SELECT " RUN_COLUMNS ", COALESCE(cr.campaign_id, ''), COALESCE(cr.configuration, ''), "
      "COALESCE(cr.grp, ''), r.seq FROM runs r LEFT JOIN campaign_runs cr ON cr.link = "
      "(SELECT MIN(link) FROM campaign_runs WHERE run_id = r.id AND (?4 = '' OR configuration = ?4)) "
      "WHERE r.seq > ?1 AND (?2 = 0 OR r.state = ?2) AND (?3 = 0 OR r.kind = ?3) AND "
      "(?4 = '' OR EXISTS (SELECT 1 FROM campaign_runs x WHERE x.run_id = r.id AND x.configuration = ?4)) "
      "ORDER BY r.seq LIMIT ?5",
      after, static_cast<int>(f.state), static_cast<int>(f.kind), f.configuration, limit);
  return read_page(q, 'r');
}

v1::Run Store::cancel_run(const std::string& id) {
  std::lock_guard lock(mutex_);
  run_locked(id);  // NOT_FOUND
  Transaction t(*db_);
  cancel_locked(id, now_ms());
  t.commit();
  v1::Run r = run_locked(id);
  spdlog::info("run {} cancel requested: now {}", id, state_name(r.state()));
  return r;
}

ArtifactInfo Store::artifact(const std::string& run_id) {
  std::lock_guard lock(mutex_);
  auto q = db_->query(
      "SELECT state, artifact_path, artifact_size, artifact_sha256 FROM runs WHERE id = ?1", run_id);
  if (!q.step()) throw ServiceError(StatusCode::NOT_FOUND, fmt::format("no run with id '{:.80}'", run_id));
  if (q.is_null(1)) {
    throw ServiceError(StatusCode::FAILED_PRECONDITION,
                       fmt::format("run {} has no artifact (state {}); only SUCCEEDED runs have one", run_id,
                                   state_name(static_cast<v1::RunState>(q.i32(0)))));
  }
  return ArtifactInfo{options_.data_dir / q.text(1), static_cast<std::uint64_t>(q.i64(2)), q.text(3)};
}

// ---- workers ----------------------------------------------------------------------------------

// A packing reached a final state: its waiting shear runs follow (queued, failed or cancelled).
void Store::finish_packing_locked(const std::string& packing_id, v1::RunState state,
                                  const std::string& error, std::int64_t now) {
  if (state == v1::RUN_STATE_SUCCEEDED) {
    db_->query("UPDATE runs SET state = ?2 WHERE packing_id = ?1 AND state = 1", packing_id, kQueued).run();
  } else if (state == v1::RUN_STATE_FAILED) {
    db_->query("UPDATE runs SET state = ?2, error = ?3, finished = ?4 WHERE packing_id = ?1 AND state = 1",
               packing_id, kFailed, clip(fmt::format("packing {} failed: {}", packing_id, error)), now)
        .run();
  } else if (state == v1::RUN_STATE_CANCELLED) {
    db_->query("UPDATE runs SET state = ?2, error = ?3, finished = ?4 WHERE packing_id = ?1 AND state = 1",
               packing_id, kCancelled, fmt::format("packing {} was cancelled", packing_id), now)
        .run();
  }
}

int Store::sweep_locked(std::int64_t now) {
  struct Expired {
    std::string id;
    int kind, attempts, max_attempts;
    bool cancel;
    std::string error, worker;
  };
  std::vector<Expired> expired;
  {
    auto q = db_->query(
        "SELECT id, kind, attempts, max_attempts, cancel_requested, error, COALESCE(worker, '') FROM runs "
        "WHERE state = 3 AND lease_expires < ?1",
        now);
    while (q.step())
      expired.push_back({q.text(0), q.i32(1), q.i32(2), q.i32(3), q.i64(4) != 0, q.text(5), q.text(6)});
  }
  for (const Expired& e : expired) {
    if (e.cancel) {
      db_->query("UPDATE runs SET state = ?2, lease_id = NULL, lease_expires = NULL, finished = ?3 WHERE id = ?1",
                 e.id, kCancelled, now)
          .run();
      if (e.kind == kPacking) finish_packing_locked(e.id, v1::RUN_STATE_CANCELLED, "", now);
      spdlog::info("run {}: lease of {} expired after cancellation: CANCELLED", e.id, e.worker);
    } else if (e.attempts >= e.max_attempts) {
      const std::string error = clip(fmt::format("lease expired after {} attempts; last error: {}", e.attempts,
                                                 e.error.empty() ? "none" : e.error));
      db_->query(
             "UPDATE runs SET state = ?2, lease_id = NULL, lease_expires = NULL, error = ?3, finished = ?4 WHERE id = ?1",
             e.id, kFailed, error, now)
          .run();
      if (e.kind == kPacking) finish_packing_locked(e.id, v1::RUN_STATE_FAILED, error, now);
      spdlog::warn("run {}: lease of {} expired, attempts exhausted ({}): FAILED", e.id, e.worker, e.attempts);
    } else {
      db_->query("UPDATE runs SET state = ?2, lease_id = NULL, lease_expires = NULL WHERE id = ?1", e.id, kQueued)
          .run();
      spdlog::info("run {}: lease of {} expired (attempt {} of {}): requeued", e.id, e.worker, e.attempts,
                   e.max_attempts);
    }
  }
  return static_cast<int>(expired.size());
}

int Store::sweep_expired() {
  std::lock_guard lock(mutex_);
  const std::int64_t now = now_ms();
  {
    auto q = db_->query("SELECT 1 FROM runs WHERE state = 3 AND lease_expires < ?1 LIMIT 1", now);
    if (!q.step()) return 0;
  }
  Transaction t(*db_);
  const int n = sweep_locked(now);
  t.commit();
  return n;
}

LeaseOutcome Store::lease(const std::string& worker, const std::vector<v1::JobKind>& kinds) {
  std::lock_guard lock(mutex_);
  const std::int64_t now = now_ms();
  Transaction t(*db_);
  sweep_locked(now);
  std::vector<int> wanted;
  if (kinds.empty()) wanted = {kPacking, kShear};
  for (auto k : kinds)
    if (std::find(wanted.begin(), wanted.end(), static_cast<int>(k)) == wanted.end()) wanted.push_back(k);
  // The best queued run of each wanted kind (highest priority, then oldest); the best of those.
  std::string best_id;
  std::int64_t best_priority = 0, best_seq = 0;
  for (int kind : wanted) {
    auto q = db_->query(
        "SELECT id, priority, seq FROM runs WHERE kind = ?1 AND state = 2 ORDER BY priority DESC, seq LIMIT 1",
        kind);
    if (!q.step()) continue;
    const std::int64_t p = q.i64(1), s = q.i64(2);
    if (best_id.empty() || p > best_priority || (p == best_priority && s < best_seq)) {
      best_id = q.text(0);
      best_priority = p;
      best_seq = s;
    }
  }
  LeaseOutcome out;
  if (best_id.empty()) {
    // A draining worker must know whether more may come (shear runs waiting for a packing
    // that another worker is still making) or the queue is empty for good.
    auto q = db_->query("SELECT COUNT(*) FROM runs WHERE state IN (?1, ?2, ?3)", kWaiting, kQueued, kRunning);
    if (q.step()) out.unfinished = q.i64(0);
    t.commit();
    return out;
  }
  out.lease_id = random_hex128();
  out.expires_ms = now + std::int64_t{options_.lease_seconds} * 1000;
  db_->query(
         "UPDATE runs SET state = ?2, attempts = attempts + 1, lease_id = ?3, lease_expires = ?4, worker = ?5, "
         "started = ?6, progress_pb = NULL, cancel_requested = 0 WHERE id = ?1",
         best_id, kRunning, out.lease_id, out.expires_ms, worker, now)
      .run();
  auto q = db_->query("SELECT kind, parameters_json, packing_seed, COALESCE(packing_id, ''), attempts FROM runs WHERE id = ?1",
                      best_id);
  if (!q.step()) throw ServiceError(StatusCode::INTERNAL, "leased run vanished");
  out.granted = true;
  out.job.set_run_id(best_id);
  out.job.set_kind(static_cast<v1::JobKind>(q.i32(0)));
  out.job.set_parameters_json(q.text(1));
  out.job.set_packing_seed(static_cast<std::uint64_t>(q.i64(2)));
  out.job.set_packing_id(q.text(3));
  out.job.set_attempt(q.i32(4));
  t.commit();
  return out;
}

HeartbeatOutcome Store::heartbeat(const std::string& run_id, const std::string& lease_id,
                                  const v1::Progress* progress) {
  std::lock_guard lock(mutex_);
  Transaction t(*db_);
  const LeaseRow row = require_lease(*db_, run_id, lease_id);
  HeartbeatOutcome out;
  out.expires_ms = now_ms() + std::int64_t{options_.lease_seconds} * 1000;
  out.cancel_requested = row.cancel_requested;
  if (progress) {
    db_->query("UPDATE runs SET lease_expires = ?2, progress_pb = ?3 WHERE id = ?1", run_id, out.expires_ms,
               Blob{progress->SerializeAsString()})
        .run();
  } else {
    db_->query("UPDATE runs SET lease_expires = ?2 WHERE id = ?1", run_id, out.expires_ms).run();
  }
  t.commit();
  return out;
}

ArtifactInfo Store::packing_for_lease(const std::string& lease_id, const std::string& packing_id) {
  std::lock_guard lock(mutex_);
  std::string run_id, run_packing;
  int kind = 0;
  {
    auto q = db_->query("SELECT id, kind, COALESCE(packing_id, '') FROM runs WHERE lease_id = ?1 AND state = ?2",
                        lease_id, kRunning);  // runs_lease (lease_id IS NOT NULL is implied by =)
    if (!q.step())
      throw ServiceError(StatusCode::ABORTED,
                         "stale lease: no running run holds this lease (it expired or the run was requeued)");
    run_id = q.text(0);
    kind = q.i32(1);
    run_packing = q.text(2);
  }
  if (kind != kShear || run_packing != packing_id) {
    throw ServiceError(StatusCode::FAILED_PRECONDITION,
                       fmt::format("run {} (leased) starts from packing '{}', not '{:.80}'", run_id, run_packing,
                                   packing_id));
  }
  auto q = db_->query("SELECT state, artifact_path, artifact_size, artifact_sha256 FROM runs WHERE id = ?1",
                      packing_id);
  if (!q.step() || q.is_null(1)) {
    throw ServiceError(StatusCode::FAILED_PRECONDITION,
                       fmt::format("packing {} has no artifact yet", packing_id));
  }
  return ArtifactInfo{options_.data_dir / q.text(1), static_cast<std::uint64_t>(q.i64(2)), q.text(3)};
}

Store::LeaseHolder Store::check_lease(const std::string& run_id, const std::string& lease_id) {
  std::lock_guard lock(mutex_);
  const LeaseRow row = require_lease(*db_, run_id, lease_id);
  return LeaseHolder{row.worker, static_cast<v1::JobKind>(row.kind)};
}

void Store::complete(const std::string& run_id, const std::string& lease_id, v1::RunResult result,
                     const fs::path& uploaded) {
  // The upload arrives under a name of its own lease (<run>.<lease>.h5), already renamed into
  // place and made durable by store_upload() outside the lock, so the critical section is the
  // one commit: concurrent completions do not queue behind each other's directory fsync.
  std::lock_guard lock(mutex_);
  const std::int64_t now = now_ms();
  const fs::path relative = fs::relative(uploaded, options_.data_dir);
  std::error_code ec;
  Transaction t(*db_);
  LeaseRow row;
  try {
    row = require_lease(*db_, run_id, lease_id);
    check_result(result, static_cast<v1::JobKind>(row.kind));
    if (result.worker().empty()) result.set_worker(row.worker);
    db_->query(
           "UPDATE runs SET state = ?2, result_pb = ?3, artifact_path = ?4, artifact_size = ?5, "
           "artifact_sha256 = ?6, finished = ?7, lease_id = NULL, lease_expires = NULL, error = '' WHERE id = ?1",
           run_id, kSucceeded, Blob{result.SerializeAsString()}, relative.string(),
           static_cast<std::int64_t>(result.artifact_size()), result.artifact_sha256(), now)
        .run();
    if (row.kind == kPacking) finish_packing_locked(run_id, v1::RUN_STATE_SUCCEEDED, "", now);
    t.commit();
  } catch (...) {
    fs::remove(uploaded, ec);  // a stale or failed completion leaves nothing behind
    throw;
  }
}

fs::path Store::store_upload(const fs::path& tmp, const std::string& run_id, const std::string& lease_id) const {
  const fs::path final_path = artifacts_dir() / (run_id + "." + lease_id + ".h5");
  std::error_code ec;
  fs::rename(tmp, final_path, ec);
  if (ec) {
    fs::remove(tmp, ec);
    throw ServiceError(StatusCode::INTERNAL, fmt::format("cannot store the artifact of run {}: {}", run_id, ec.message()));
  }
  fsync_dir(final_path.parent_path());
  return final_path;
}

v1::RunState Store::fail(const std::string& run_id, const std::string& lease_id, const std::string& error,
                         bool retryable) {
  std::lock_guard lock(mutex_);
  const std::int64_t now = now_ms();
  Transaction t(*db_);
  const LeaseRow row = require_lease(*db_, run_id, lease_id);
  const std::string err = clip(error.empty() ? std::string("(the worker gave no error message)") : error);
  v1::RunState state;
  if (row.cancel_requested) {
    state = v1::RUN_STATE_CANCELLED;
  } else if (retryable && row.attempts < row.max_attempts) {
    state = v1::RUN_STATE_QUEUED;
  } else {
    state = v1::RUN_STATE_FAILED;
  }
  const bool final_state = state != v1::RUN_STATE_QUEUED;
  db_->query(
         "UPDATE runs SET state = ?2, error = ?3, lease_id = NULL, lease_expires = NULL, finished = ?4 WHERE id = ?1",
         run_id, static_cast<int>(state), err, final_state ? std::optional<std::int64_t>(now) : std::nullopt)
      .run();
  if (row.kind == kPacking && final_state) finish_packing_locked(run_id, state, err, now);
  t.commit();
  return state;
}

v1::RunState Store::release(const std::string& run_id, const std::string& lease_id) {
  std::lock_guard lock(mutex_);
  const std::int64_t now = now_ms();
  Transaction t(*db_);
  const LeaseRow row = require_lease(*db_, run_id, lease_id);
  v1::RunState state;
  if (row.cancel_requested) {
    state = v1::RUN_STATE_CANCELLED;
    db_->query(
           "UPDATE runs SET state = ?2, lease_id = NULL, lease_expires = NULL, attempts = MAX(attempts - 1, 0), "
           "finished = ?3 WHERE id = ?1",
           run_id, kCancelled, now)
        .run();
    if (row.kind == kPacking) finish_packing_locked(run_id, state, "", now);
  } else {
    state = v1::RUN_STATE_QUEUED;
    db_->query(
           "UPDATE runs SET state = ?2, lease_id = NULL, lease_expires = NULL, attempts = MAX(attempts - 1, 0) "
           "WHERE id = ?1",
           run_id, kQueued)
        .run();
  }
  t.commit();
  return state;
}

}  // namespace rubble::service
