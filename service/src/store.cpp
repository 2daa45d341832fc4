#include "store.hpp"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <climits>
#include <cstring>
#include <ctime>
#include <random>
#include <stdexcept>
#include <system_error>
#include <optional>
#include <unordered_set>

#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <sqlite3.h>

#include "db.hpp"
#include "run_states.hpp"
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

namespace {

// States by name; every change of a run's state is a move_run(s) of run_states.hpp.
constexpr v1::RunState kWaiting = v1::RUN_STATE_WAITING;
constexpr v1::RunState kQueued = v1::RUN_STATE_QUEUED;
constexpr v1::RunState kRunning = v1::RUN_STATE_RUNNING;
constexpr v1::RunState kSucceeded = v1::RUN_STATE_SUCCEEDED;
constexpr v1::RunState kFailed = v1::RUN_STATE_FAILED;
constexpr v1::RunState kCancelled = v1::RUN_STATE_CANCELLED;
constexpr int kPacking = v1::JOB_KIND_PACKING;
constexpr int kShear = v1::JOB_KIND_SHEAR;

// The partial indexes and the queries that must use them spell states as literals (SQLite uses a
// partial index only when the query's WHERE names the same constant); these macros are those
// literals, checked against the enum. Elsewhere states are bound parameters.
#define SQL_WAITING "1"
#define SQL_QUEUED "2"
#define SQL_RUNNING "3"
#define SQL_SUCCEEDED "4"
#define SQL_FAILED "5"
#define SQL_CANCELLED "6"
static_assert(kWaiting == 1 && kQueued == 2 && kRunning == 3);
static_assert(kSucceeded == 4 && kFailed == 5 && kCancelled == 6);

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
CREATE INDEX runs_queue ON runs(kind, priority DESC, seq) WHERE state = )sql" SQL_QUEUED R"sql(;
CREATE INDEX runs_expiry ON runs(lease_expires) WHERE state = )sql" SQL_RUNNING R"sql(;
CREATE INDEX runs_waiting ON runs(packing_id) WHERE state = )sql" SQL_WAITING R"sql(;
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

// v2 -> v3.
//  runs.completed_lease: the lease whose Complete stored the result (a repeated Complete of it
//    is answered already_stored).
//  campaigns.complete: 0 while a submission is being stored in batches (the campaign is
//    invisible), 1 after its last batch; existing campaigns are complete.
//  campaign_counts: per campaign, per (kind, state): n = the number of campaign_runs links whose
//    run has that kind and state (as COUNT(*) over the join), max_finished = the latest finished
//    time seen in that bucket (monotone: a run leaving a final state only goes to an unfinished
//    one, and comes back later). Filled from the existing rows, then kept by three triggers:
//    a new link counts its run; a run changing state moves all its links' counts; a finished
//    time set without a state change raises max_finished. Rows with n = 0 are kept (harmless).
//  run_events: the run's history (see store.hpp), newest last (seq).
// The two ALTER TABLEs are run by migrate() unless the columns exist; the rest may run over a
// database that has them already (rebuilt: the counts are recomputed from the rows).
constexpr const char* kSchemaV3 = R"sql(
CREATE TABLE IF NOT EXISTS campaign_counts(
  campaign_id  TEXT NOT NULL,
  kind         INTEGER NOT NULL,
  state        INTEGER NOT NULL,
  n            INTEGER NOT NULL,
  max_finished INTEGER,
  PRIMARY KEY(campaign_id, kind, state)
) WITHOUT ROWID;
DELETE FROM campaign_counts;
INSERT INTO campaign_counts(campaign_id, kind, state, n, max_finished)
  SELECT cr.campaign_id, r.kind, r.state, COUNT(*), MAX(r.finished) FROM campaign_runs cr
  JOIN runs r ON r.id = cr.run_id GROUP BY cr.campaign_id, r.kind, r.state;
CREATE TRIGGER IF NOT EXISTS campaign_counts_link AFTER INSERT ON campaign_runs BEGIN
  INSERT INTO campaign_counts(campaign_id, kind, state, n, max_finished)
    SELECT NEW.campaign_id, r.kind, r.state, 1, r.finished FROM runs r WHERE r.id = NEW.run_id
    ON CONFLICT(campaign_id, kind, state) DO UPDATE SET n = n + 1,
      max_finished = MAX(COALESCE(max_finished, excluded.max_finished), COALESCE(excluded.max_finished, max_finished));
END;
CREATE TRIGGER IF NOT EXISTS campaign_counts_state AFTER UPDATE OF state ON runs WHEN OLD.state <> NEW.state BEGIN
  UPDATE campaign_counts SET n = n - (SELECT COUNT(*) FROM campaign_runs x
                                      WHERE x.run_id = OLD.id AND x.campaign_id = campaign_counts.campaign_id)
    WHERE kind = OLD.kind AND state = OLD.state
      AND campaign_id IN (SELECT campaign_id FROM campaign_runs WHERE run_id = OLD.id);
  INSERT INTO campaign_counts(campaign_id, kind, state, n, max_finished)
    SELECT campaign_id, NEW.kind, NEW.state, COUNT(*), NEW.finished FROM campaign_runs
    WHERE run_id = NEW.id GROUP BY campaign_id
    ON CONFLICT(campaign_id, kind, state) DO UPDATE SET n = n + excluded.n,
      max_finished = MAX(COALESCE(max_finished, excluded.max_finished), COALESCE(excluded.max_finished, max_finished));
END;
CREATE TRIGGER IF NOT EXISTS campaign_counts_finished AFTER UPDATE OF finished ON runs
  WHEN OLD.state = NEW.state AND NEW.finished IS NOT NULL AND NEW.finished IS NOT OLD.finished BEGIN
  UPDATE campaign_counts SET max_finished = MAX(COALESCE(max_finished, NEW.finished), NEW.finished)
    WHERE kind = NEW.kind AND state = NEW.state
      AND campaign_id IN (SELECT campaign_id FROM campaign_runs WHERE run_id = NEW.id);
END;
CREATE TABLE IF NOT EXISTS run_events(
  seq     INTEGER PRIMARY KEY,
  run_id  TEXT NOT NULL,
  time_ms INTEGER NOT NULL,
  event   TEXT NOT NULL,
  detail  TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS run_events_run ON run_events(run_id, seq);
)sql";

// Schema v4: checkpoints (store.hpp, "checkpoints"), and per run the step the latest attempt
// resumed from and the steps computed twice over all attempts. The trigger drops a run's
// checkpoint row in the transaction that finishes the run.
constexpr const char* kSchemaV4 = R"sql(
CREATE TABLE IF NOT EXISTS checkpoints(
  run_id             TEXT PRIMARY KEY REFERENCES runs(id),
  path               TEXT NOT NULL,
  size               INTEGER NOT NULL,
  sha256             TEXT NOT NULL,
  steps              INTEGER NOT NULL,
  shear_displacement REAL NOT NULL,
  phase              TEXT NOT NULL,
  lease_id           TEXT NOT NULL,
  stored             INTEGER NOT NULL
);
CREATE TRIGGER IF NOT EXISTS checkpoints_of_finished_runs AFTER UPDATE OF state ON runs
  WHEN NEW.state IN ()sql" SQL_SUCCEEDED ", " SQL_FAILED ", " SQL_CANCELLED R"sql() BEGIN
  DELETE FROM checkpoints WHERE run_id = NEW.id;
END;
)sql";

// The columns run_from_row reads, in order (0..14).
#define RUN_COLUMNS                                                                                  \
  "r.id, r.kind, r.parameters_json, r.packing_seed, r.packing_id, r.priority, r.state, r.attempts, " \
  "r.max_attempts, r.progress_pb, r.error, r.result_pb, r.created, r.started, r.finished, r.resumed_steps, "   \
  "r.lost_steps, ck.steps, ck.shear_displacement, ck.phase, ck.size, ck.sha256, ck.stored"
// The join RUN_COLUMNS needs: FROM runs r RUN_CHECKPOINT_JOIN ...
#define RUN_CHECKPOINT_JOIN " LEFT JOIN checkpoints ck ON ck.run_id = r.id "
constexpr int kRunColumns = 23;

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
  r->set_resumed_steps(static_cast<std::uint64_t>(q.i64(15)));
  r->set_lost_steps(static_cast<std::uint64_t>(q.i64(16)));
  if (!q.is_null(17)) {
    v1::RunCheckpoint* c = r->mutable_checkpoint();
    c->set_steps(static_cast<std::uint64_t>(q.i64(17)));
    c->set_shear_displacement(q.f64(18));
    c->set_phase(q.text(19));
    c->set_size(static_cast<std::uint64_t>(q.i64(20)));
    c->set_sha256(q.text(21));
    set_timestamp(c->mutable_stored(), q.i64(22));
  }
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
    const int d = plain[i] - '0';
    if (key > (INT64_MAX - d) / 10) throw bad();  // does not fit an int64: not one of ours
    key = key * 10 + d;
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

// The first `n` bytes of `s` at most, never cutting a UTF-8 sequence.
std::string clip_utf8(const std::string& s, std::size_t n, const char* mark) {
  if (s.size() <= n) return s;
  std::size_t end = n;
  while (end > 0 && (static_cast<unsigned char>(s[end]) & 0xC0) == 0x80) --end;
  return s.substr(0, end) + mark;
}

std::string clip(const std::string& s) { return clip_utf8(s, kMaxErrorLength, " [...]"); }

// 0, or the errno of opening or fsyncing the directory.
int fsync_dir(const fs::path& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return errno;
  int err = 0;
  if (::fsync(fd) != 0) err = errno;
  ::close(fd);
  return err;
}

std::string utc_time(std::int64_t ms) {
  const std::time_t t = static_cast<std::time_t>(ms / 1000);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[64];
  std::strftime(buf, sizeof buf, "%Y-%m-%d %H:%M:%S UTC", &tm);
  return buf;
}

// One history event (see store.hpp), in the caller's transaction.
void add_event(Db& db, const std::string& run_id, std::int64_t now, const char* event, const std::string& detail) {
  db.query("INSERT INTO run_events(run_id, time_ms, event, detail) VALUES (?1, ?2, ?3, ?4)", run_id, now, event,
           clip_utf8(detail, kMaxEventDetail, " [...]"))
      .run();
}

struct LeaseRow {
  bool found = false;
  v1::RunState state = v1::RUN_STATE_UNSPECIFIED;
  int kind = 0;
  int attempts = 0;
  int max_attempts = 0;
  bool cancel_requested = false;
  std::string lease_id;
  std::string worker;
  std::string error;
  std::string packing_id;
  std::int64_t lease_expires = 0;  // ms since the epoch
  std::string completed_lease;
  std::string artifact_sha256;
  std::string artifact_path;
};

LeaseRow load_lease_row(Db& db, const std::string& run_id) {
  LeaseRow row;
  auto q = db.query(
      "SELECT state, kind, attempts, max_attempts, cancel_requested, COALESCE(lease_id, ''), "
      "COALESCE(worker, ''), error, COALESCE(packing_id, ''), COALESCE(lease_expires, 0), "
      "COALESCE(completed_lease, ''), COALESCE(artifact_sha256, ''), COALESCE(artifact_path, '') FROM runs WHERE id = ?1",
      run_id);
  if (q.step()) {
    row.found = true;
    row.state = static_cast<v1::RunState>(q.i32(0));
    row.kind = q.i32(1);
    row.attempts = q.i32(2);
    row.max_attempts = q.i32(3);
    row.cancel_requested = q.i64(4) != 0;
    row.lease_id = q.text(5);
    row.worker = q.text(6);
    row.error = q.text(7);
    row.packing_id = q.text(8);
    row.lease_expires = q.i64(9);
    row.completed_lease = q.text(10);
    row.artifact_sha256 = q.text(11);
    row.artifact_path = q.text(12);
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
                                   run_id, state_name(row.state)));
  }
  // Expired is expired, whether or not the once-a-second sweep has requeued the run yet.
  if (row.lease_expires < now_ms())
    throw ServiceError(StatusCode::ABORTED,
                       fmt::format("stale lease: the lease of run {} expired {} ms ago; drop the run", run_id,
                                   now_ms() - row.lease_expires));
  return row;
}

}  // namespace

namespace {

// While it lives, commits of `db` do not fsync (synchronous = NORMAL: safe against a crash of the
// server; a power loss can roll back these commits, not corrupt the database); FULL again after.
// For writes whose loss is harmless: submission batches before the last (which fsyncs them all),
// heartbeats (a lost extension only brings a lease's expiry forward). A heartbeat committed with
// FULL right after such a batch would pay for the batch's fsync: 0.1-0.3 s on a busy disk.
// fdatasync of a file by name (the WAL: its pages written by any connection are flushed); a
// failure is logged, the commit that follows fsyncs anyway.
void sync_file(const fs::path& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return;  // no WAL (yet): nothing to flush
  if (::fdatasync(fd) != 0) spdlog::warn("fdatasync of {} failed: {}", path.string(), std::strerror(errno));
  ::close(fd);
}

class RelaxedDurability {
 public:
  RelaxedDurability(Db& db, bool relaxed) : db_(db), relaxed_(relaxed) {
    if (relaxed_) db_.exec("PRAGMA synchronous = NORMAL");
  }
  RelaxedDurability(const RelaxedDurability&) = delete;
  RelaxedDurability& operator=(const RelaxedDurability&) = delete;
  ~RelaxedDurability() {
    if (!relaxed_) return;
    try {
      db_.exec("PRAGMA synchronous = FULL");
    } catch (const std::exception& e) {
      spdlog::error("cannot restore synchronous = FULL: {}", e.what());
    }
  }

 private:
  Db& db_;
  bool relaxed_;
};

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
  // A page cache that holds the indexes a large submission touches (the default 2 MB makes
  // every batch re-read them), and the automatic checkpoint only as a backstop (checkpoint_loop).
  db_->exec("PRAGMA cache_size = -65536");
  db_->exec("PRAGMA wal_autocheckpoint = 65536");
  db_->exec("PRAGMA journal_size_limit = 67108864");  // the WAL file is cut back to 64 MB on restart
  migrate();
  reconcile();
  fs::create_directories(checkpoints_dir(), ec);
  if (const int n = collect_checkpoint_files(std::chrono::seconds(0)); n > 0)
    spdlog::info("removed {} checkpoint files that no unfinished run names (uploads cut short, runs finished)", n);
  // The readers' connection, opened after the migration so it sees the current schema.
  const std::string db_path = (options_.data_dir / "rubble.sqlite3").string();
  rdb_ = std::make_unique<Db>(db_path, /*read_only=*/true);
  rdb_->exec("PRAGMA busy_timeout = 10000");
  rdb_->exec("PRAGMA cache_size = -32768");
  cdb_ = std::make_unique<Db>(db_path);
  cdb_->exec("PRAGMA busy_timeout = 10000");
  cdb_->exec("PRAGMA journal_mode = WAL");  // opens the database: a checkpoint needs a connection in WAL mode
  checkpointer_ = std::thread([this] { checkpoint_loop(); });
}

void Store::checkpoint_passive() {
  std::lock_guard lock(cdb_mutex_);
  int wal_frames = 0, backfilled = 0;
  const int rc =
      sqlite3_wal_checkpoint_v2(cdb_->handle(), nullptr, SQLITE_CHECKPOINT_PASSIVE, &wal_frames, &backfilled);
  if (rc != SQLITE_OK && rc != SQLITE_BUSY &&
      std::chrono::steady_clock::now() - last_checkpoint_error_ > std::chrono::minutes(1)) {
    last_checkpoint_error_ = std::chrono::steady_clock::now();
    spdlog::warn("WAL checkpoint failed: {} (retried; this warning at most once a minute)", sqlite3_errstr(rc));
  }
}

void Store::checkpoint_loop() {
  std::unique_lock lock(checkpoint_mutex_);
  while (!checkpoint_cv_.wait_for(lock, std::chrono::milliseconds(500), [&] { return checkpoint_stop_; })) {
    lock.unlock();
    checkpoint_passive();
    lock.lock();
  }
}

Store::~Store() {
  if (checkpointer_.joinable()) {
    {
      std::lock_guard lock(checkpoint_mutex_);
      checkpoint_stop_ = true;
    }
    checkpoint_cv_.notify_all();
    checkpointer_.join();
  }
  cdb_.reset();
  rdb_.reset();
  db_.reset();
  if (lock_fd_ >= 0) ::close(lock_fd_);
}

// Schema migrations, one step per version: user_version N -> N + 1 inside one transaction.
//   0 -> 1  the schema (kSchemaV1)
//   1 -> 2  results (result_pb, a RunResult) of succeeded shear runs stored without
//           breakage_events_before/during_shearing get them from their HDF5 file's /summary,
//           where the file has them (fill_breakage_split)
//   2 -> 3  runs.completed_lease, campaigns.complete, campaign_counts built from the existing
//           links and kept by triggers, run_events (kSchemaV3)
//   3 -> 4  checkpoints, runs.resumed_steps and runs.lost_steps (kSchemaV4)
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
      case 2: {
        const auto has_column = [&](const char* table, const char* column) {
          auto q = db_->query("SELECT 1 FROM pragma_table_info(?1) WHERE name = ?2", table, column);
          return q.step();
        };
        if (!has_column("runs", "completed_lease")) db_->exec("ALTER TABLE runs ADD COLUMN completed_lease TEXT");
        if (!has_column("campaigns", "complete"))
          db_->exec("ALTER TABLE campaigns ADD COLUMN complete INTEGER NOT NULL DEFAULT 1");
        db_->exec(kSchemaV3);
        break;
      }
      case 3: {
        const auto has_column = [&](const char* table, const char* column) {
          auto q = db_->query("SELECT 1 FROM pragma_table_info(?1) WHERE name = ?2", table, column);
          return q.step();
        };
        if (!has_column("runs", "resumed_steps"))
          db_->exec("ALTER TABLE runs ADD COLUMN resumed_steps INTEGER NOT NULL DEFAULT 0");
        if (!has_column("runs", "lost_steps")) db_->exec("ALTER TABLE runs ADD COLUMN lost_steps INTEGER NOT NULL DEFAULT 0");
        db_->exec(kSchemaV4);
        break;
      }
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

// Start-up: artifacts/*.h5 no run points to (kill -9 between the upload's link and its commit,
// or a completion that failed to clean up) are moved to <data_dir>/quarantine/ (kept, not
// deleted: they are someone's result); files runs point to but that are missing are logged.
// Nothing here fails the start: a file that cannot be moved is logged and left in place.
void Store::reconcile() {
  std::unordered_map<std::string, std::string> referenced;  // artifact_path -> run id
  {
    auto q = db_->query("SELECT id, artifact_path FROM runs WHERE artifact_path IS NOT NULL");
    while (q.step()) referenced.emplace(fs::path(q.text(1)).lexically_normal().string(), q.text(0));
  }
  const fs::path quarantine = options_.data_dir / "quarantine";
  std::unordered_set<std::string> present;
  std::error_code ec;
  bool moved = false;
  for (const auto& entry : fs::directory_iterator(artifacts_dir(), ec)) {
    const fs::path& p = entry.path();
    if (p.extension() != ".h5") continue;
    const std::string rel = fs::relative(p, options_.data_dir, ec).lexically_normal().string();
    if (referenced.count(rel)) {
      present.insert(rel);
      continue;
    }
    std::error_code e2;
    fs::create_directories(quarantine, e2);
    fs::path target = quarantine / p.filename();
    for (int k = 1; fs::exists(target, e2); ++k) target = quarantine / fmt::format("{}.{}", p.filename().string(), k);
    fs::rename(p, target, e2);
    if (e2) {
      spdlog::error("orphan artifact {} (no run points to it) could not be quarantined to {}: {}", p.filename().string(),
                    target.string(), e2.message());
      continue;
    }
    moved = true;
    ++reconcile_.quarantined;
    spdlog::warn("orphan artifact {} (no run points to it) quarantined to {}", p.filename().string(), target.string());
  }
  if (moved) {
    fsync_dir(quarantine);
    fsync_dir(artifacts_dir());
  }
  for (const auto& [rel, run_id] : referenced) {
    if (present.count(rel)) continue;
    std::error_code e2;
    if (fs::exists(options_.data_dir / rel, e2)) continue;  // outside artifacts/ (never written so)
    ++reconcile_.missing;
    spdlog::error("run {}: its artifact {} is missing (the run is SUCCEEDED but the file is gone; downloads of it "
                  "fail)",
                  run_id, rel);
  }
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

v1::Campaign Store::campaign_locked(Db& db, const std::string& id) {
  v1::Campaign c;
  std::int64_t created = 0;
  std::optional<std::int64_t> cancelled;
  {
    auto q = db.query(
        "SELECT id, name, priority, configuration_count, packing_seed_count, created, cancelled, complete "
        "FROM campaigns WHERE id = ?1",
        id);
    if (!q.step() || q.i64(7) == 0)
      throw ServiceError(StatusCode::NOT_FOUND, fmt::format("no campaign with id '{:.80}'", id));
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
  {
    auto w = db.query(
        "SELECT COALESCE(SUM(r.lost_steps), 0), COALESCE(SUM(r.resumed_steps), 0) FROM campaign_runs cr "
        "JOIN runs r ON r.id = cr.run_id WHERE cr.campaign_id = ?1",
        id);
    if (w.step()) {
      c.set_lost_steps(static_cast<std::uint64_t>(w.i64(0)));
      c.set_resumed_steps(static_cast<std::uint64_t>(w.i64(1)));
    }
  }
  auto q = db.query("SELECT kind, state, n, max_finished FROM campaign_counts WHERE campaign_id = ?1 AND n > 0", id);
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

bool Store::reopen_locked(const std::string& run_id, v1::RunState from, v1::RunState to, const std::string& error,
                          std::optional<std::int64_t> finished) {
  return move_run(*db_, run_id, from, to, "attempts = 0, error = ?2, cancel_requested = 0, finished = ?3", error,
                  finished);
}

void Store::revive_for_submission_locked(const std::string& run_id, v1::RunState to, const std::string& error,
                                         std::optional<std::int64_t> finished, int priority,
                                         const std::string& campaign_id, std::int64_t now) {
  if (reopen_locked(run_id, kCancelled, to, error, finished))
    add_event(*db_, run_id, now, "retried",
              fmt::format("was CANCELLED; now {}: campaign {} wants it", state_name(to),
                          campaign_id));
  db_->query("UPDATE runs SET cancel_requested = 0 WHERE id = ?1 AND state = ?2", run_id, kRunning).run();
  db_->query("UPDATE runs SET priority = MAX(priority, ?2) WHERE id = ?1", run_id, priority).run();
}

// submit(), under mutex_ in its first transaction: the campaign's row (created, or found half
// stored by a server that stopped during the submission) and its configurations. False when the
// campaign is complete already: `out` then holds it.
bool Store::begin_submission_locked(const NewCampaign& nc, std::int64_t now, SubmitOutcome& out) {
  bool exists = false;
  {
    auto q = db_->query("SELECT complete, cancelled, name FROM campaigns WHERE id = ?1", nc.id);
    if (q.step()) {
      exists = true;
      if (q.i64(0) != 0) {
        if (!q.is_null(1))
          throw ServiceError(
              StatusCode::FAILED_PRECONDITION,
              fmt::format("campaign {} '{:.80}' was cancelled at {}; resubmitting does not revive its runs: "
                          "`rubble retry --campaign {}` requeues its cancelled and failed runs",
                          nc.id, q.text(2), utc_time(q.i64(1)), nc.id));
        out.campaign = campaign_locked(*db_, nc.id);
        return false;
      }
    }
  }
  if (exists) {
    spdlog::warn("campaign {} was left half stored (the server stopped during its submission): completing it", nc.id);
  } else {
    db_->query(
           "INSERT INTO campaigns(id, name, spec_sha, spec_pb, priority, max_attempts, "
           "configuration_count, packing_seed_count, created, complete) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, 0)",
           nc.id, nc.name, nc.spec_sha, Blob{nc.spec_pb}, nc.priority, nc.max_attempts,
           static_cast<int>(nc.configurations.size()), nc.packing_seed_count, now)
        .run();
  }
  for (std::size_t i = 0; i < nc.configurations.size(); ++i) {
    const NewConfiguration& c = nc.configurations[i];
    db_->query(
           "INSERT OR IGNORE INTO configurations(campaign_id, position, name, grp, parameters_pb, "
           "parameters_json, size, box_length, pressure, cohesion) "
           "VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
           nc.id, static_cast<int>(i), c.name, c.group, Blob{c.parameters_pb}, c.parameters_json,
           c.size, c.box_length, c.pressure, c.cohesion)
        .run();
  }
  return true;
}

// submit(): one packing of the campaign: a new one QUEUED; a cancelled one revived (this campaign
// wants it); linked to the campaign either way.
void Store::store_packing_locked(const NewCampaign& nc, const NewRun& p, std::int64_t now, SubmitOutcome& out) {
  require_transition(v1::RUN_STATE_UNSPECIFIED, kQueued);
  db_->query(
         "INSERT OR IGNORE INTO runs(id, kind, parameters_json, packing_seed, priority, state, "
         "max_attempts, created) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
         p.id, kPacking, p.parameters_json, p.packing_seed, nc.priority, kQueued, nc.max_attempts, now)
      .run();
  if (db_->changes() > 0) ++out.new_runs;
  else revive_for_submission_locked(p.id, kQueued, "", std::nullopt, nc.priority, nc.id, now);
  db_->query(
         "INSERT OR IGNORE INTO campaign_runs(campaign_id, run_id, configuration, grp) VALUES (?1, ?2, '', '')",
         nc.id, p.id)
      .run();
}

// submit(): one shear run of the campaign: QUEUED when its packing is done, FAILED when it failed,
// CANCELLED when it was cancelled (since it was stored), WAITING otherwise; an existing run is
// revived unless that would cancel it; linked to its configuration. `packing_state` caches the
// packings' states within one batch.
void Store::store_shear_run_locked(const NewCampaign& nc, const NewRun& r, PackingStates& packing_state,
                                   std::int64_t now, SubmitOutcome& out) {
  auto it = packing_state.find(r.packing_id);
  if (it == packing_state.end()) {
    auto q = db_->query("SELECT state, error FROM runs WHERE id = ?1", r.packing_id);
    if (!q.step())
      throw ServiceError(StatusCode::INTERNAL,
                         fmt::format("shear run {} refers to packing {}, which is not stored", r.id, r.packing_id));
    it = packing_state.emplace(r.packing_id, PackingState{static_cast<v1::RunState>(q.i32(0)), q.text(1)}).first;
  }
  const PackingState& ps = it->second;
  v1::RunState state = kWaiting;
  std::string error;
  std::optional<std::int64_t> finished;
  if (ps.state == kSucceeded) {
    state = kQueued;
  } else if (ps.state == kFailed) {
    state = kFailed;
    error = clip(fmt::format("packing {} failed: {}", r.packing_id, ps.error));
    finished = now;
  } else if (ps.state == kCancelled) {
    state = kCancelled;
    error = fmt::format("packing {} was cancelled", r.packing_id);
    finished = now;
  }
  require_transition(v1::RUN_STATE_UNSPECIFIED, state);
  db_->query(
         "INSERT OR IGNORE INTO runs(id, kind, parameters_json, packing_seed, packing_id, priority, "
         "state, max_attempts, error, created, finished) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
         r.id, kShear, r.parameters_json, r.packing_seed, r.packing_id, nc.priority, state,
         nc.max_attempts, error, now, finished)
      .run();
  if (db_->changes() > 0) {
    ++out.new_runs;
    if (state == kFailed) add_event(*db_, r.id, now, "failed", error);
    if (state == kCancelled) add_event(*db_, r.id, now, "cancelled", error);
  } else if (state != kCancelled) {
    revive_for_submission_locked(r.id, state, error, finished, nc.priority, nc.id, now);
  }
  const NewConfiguration& c = nc.configurations.at(static_cast<std::size_t>(r.configuration));
  db_->query(
         "INSERT OR IGNORE INTO campaign_runs(campaign_id, run_id, configuration, grp) VALUES (?1, ?2, ?3, ?4)",
         nc.id, r.id, c.name, c.group)
      .run();
}

SubmitOutcome Store::submit(const NewCampaign& nc) {
  // One submission per campaign id at a time: of two concurrent ones, the second waits here and
  // then finds the campaign complete (created = false).
  std::shared_ptr<std::mutex> id_mutex;
  {
    std::lock_guard lock(submit_locks_mutex_);
    auto& m = submit_locks_[nc.id];
    if (!m) m = std::make_shared<std::mutex>();
    id_mutex = m;
  }
  struct Release {
    Store& s;
    const std::string& id;
    std::shared_ptr<std::mutex>& m;
    ~Release() {
      std::lock_guard lock(s.submit_locks_mutex_);
      m->unlock();
      auto it = s.submit_locks_.find(id);
      if (it != s.submit_locks_.end() && it->second.use_count() == 2) s.submit_locks_.erase(it);
      m.reset();
    }
  };
  id_mutex->lock();
  Release release{*this, nc.id, id_mutex};

  SubmitOutcome out;
  const std::int64_t now = now_ms();
  {
    std::lock_guard lock(mutex_);
    Transaction t(*db_);
    if (!begin_submission_locked(nc, now, out)) return out;
    t.commit();
  }

  // The runs, packings first, in batches: each batch one transaction under mutex_, so a
  // heartbeat or lease waits for one batch at most. Between batches workers may lease (and
  // finish) the packings already stored, so each batch reads its packings' states afresh.
  const std::size_t total = nc.packings.size() + nc.shear_runs.size();
  std::int64_t longest_batch_us = 0;
  std::size_t batches = 0;
  std::size_t k = 0;
  for (bool first = true; first || k < total; first = false) {
    // Between batches, with mutex_ not held, this thread copies the WAL back into the database
    // (a PASSIVE checkpoint: heartbeats and leases go on meanwhile), so the next batch restarts
    // the WAL instead of its commit running the automatic checkpoint under mutex_.
    if (!first && batches % 4 == 0) checkpoint_passive();
    const std::size_t batch_begin = k, batch_end = std::min(total, k + kSubmitBatch);
    // The last batch commits with fsync, which would flush every earlier batch's WAL frames
    // while mutex_ is held (0.1-0.2 s for 100 000 runs): they are flushed here, without it.
    if (batch_end == total && batches > 0) sync_file(options_.data_dir / "rubble.sqlite3-wal");
    std::lock_guard lock(mutex_);
    // Batches before the last commit without fsync (synchronous = NORMAL: still safe against a
    // crash of the server, and WAL frames are appended in order); the last one, which marks the
    // campaign complete, commits with FULL and its fsync makes every earlier batch durable with
    // it. Until then a power loss can only lose batches of an invisible, incomplete campaign,
    // which resubmitting completes. FULL is restored before mutex_ is released.
    const RelaxedDurability durability(*db_, batch_end != total);
    const auto batch_start = std::chrono::steady_clock::now();
    struct BatchTimer {
      std::chrono::steady_clock::time_point start;
      std::int64_t& longest;
      std::size_t& count;
      ~BatchTimer() {
        ++count;
        longest = std::max<std::int64_t>(
            longest,
            std::chrono::duration_cast<std::chrono::microseconds>(std::chrono::steady_clock::now() - start).count());
      }
    } timer{batch_start, longest_batch_us, batches};
    Transaction t(*db_);
    PackingStates packing_state;
    for (; k < batch_end; ++k) {
      // A batch also ends after kSubmitBatchMillis (checked every 16 runs): on a slow or busy
      // machine 500 runs can take longer than a heartbeat should wait.
      if (k % 16 == 15 && k > batch_begin && std::chrono::steady_clock::now() - batch_start > kSubmitBatchMillis)
        break;
      if (k < nc.packings.size()) {
        store_packing_locked(nc, nc.packings[k], now, out);
        continue;
      }
      store_shear_run_locked(nc, nc.shear_runs[k - nc.packings.size()], packing_state, now, out);
    }
    if (k == total) {
      db_->query("UPDATE campaigns SET complete = 1 WHERE id = ?1", nc.id).run();
      t.commit();
      out.created = true;
      out.campaign = campaign_locked(*db_, nc.id);
      break;
    }
    t.commit();
  }
  spdlog::info("campaign {}: {} runs stored in {} transactions, the longest {:.1f} ms", nc.id, total, batches,
               static_cast<double>(longest_batch_us) / 1000.0);
  return out;
}

v1::Campaign Store::campaign(const std::string& id) {
  std::lock_guard lock(read_mutex_);
  ReadTransaction t(*rdb_);
  return campaign_locked(*rdb_, id);
}

CampaignPage Store::list_campaigns(int page_size, const std::string& page_token) {
  const std::int64_t before = parse_token(page_token, 'c', INT64_MAX);
  std::lock_guard lock(read_mutex_);
  ReadTransaction t(*rdb_);
  CampaignPage page;
  std::vector<std::pair<std::int64_t, std::string>> ids;
  {
    auto q = rdb_->query("SELECT seq, id FROM campaigns WHERE seq < ?1 AND complete = 1 ORDER BY seq DESC LIMIT ?2",
                         before, page_size + 1);
    while (q.step()) ids.emplace_back(q.i64(0), q.text(1));
  }
  const bool more = ids.size() > static_cast<std::size_t>(page_size);
  if (more) ids.resize(static_cast<std::size_t>(page_size));
  for (const auto& [seq, id] : ids) page.campaigns.push_back(campaign_locked(*rdb_, id));
  if (more && !ids.empty()) page.next_page_token = make_token('c', ids.back().first);
  return page;
}

// Cancels one run: WAITING/QUEUED at once (a packing takes its waiting shear runs along),
// RUNNING flagged (the worker hears it through its heartbeat), finished runs untouched.
void Store::cancel_locked(const std::string& run_id, std::int64_t now) {
  LeaseRow row = load_lease_row(*db_, run_id);
  if (!row.found) return;
  if (row.state == kWaiting || row.state == kQueued) {
    move_run(*db_, run_id, row.state, kCancelled, "finished = ?2", now);
    add_event(*db_, run_id, now, "cancelled",
              fmt::format("cancelled by request while {}", state_name(row.state)));
    if (row.kind == kPacking) finish_packing_locked(run_id, v1::RUN_STATE_CANCELLED, "", now);
  } else if (row.state == kRunning) {
    db_->query("UPDATE runs SET cancel_requested = 1 WHERE id = ?1", run_id).run();
  }
}

v1::Campaign Store::cancel_campaign(const std::string& id) {
  std::lock_guard lock(mutex_);
  v1::Campaign c = campaign_locked(*db_, id);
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
  return campaign_locked(*db_, id);
}

bool Store::requeue_locked(const std::string& run_id, std::int64_t now, const std::string& why,
                           std::vector<std::string>& out) {
  const LeaseRow row = load_lease_row(*db_, run_id);
  if (!row.found || (row.state != kFailed && row.state != kCancelled)) return false;
  v1::RunState to = kQueued;
  std::string note;
  if (row.kind == kShear && !row.packing_id.empty()) {
    v1::RunState packing = load_lease_row(*db_, row.packing_id).state;
    if (packing == kFailed || packing == kCancelled) {
      requeue_locked(row.packing_id, now, fmt::format("{}: the packing of run {}", why, run_id), out);
      packing = load_lease_row(*db_, row.packing_id).state;
    }
    if (packing != kSucceeded) {
      to = kWaiting;
      note = fmt::format(", waiting for packing {} ({})", row.packing_id,
                         state_name(packing));
    }
  }
  if (!reopen_locked(run_id, row.state, to, "", std::nullopt)) return false;
  add_event(*db_, run_id, now, "retried",
            fmt::format("was {}; now {}{} ({})", state_name(row.state), state_name(to), note, why));
  out.push_back(run_id);
  return true;
}

RetryOutcome Store::retry(const std::string& run_id, const std::string& campaign_id) {
  RetryOutcome out;
  if (!run_id.empty()) {
    std::lock_guard lock(mutex_);
    const std::int64_t now = now_ms();
    Transaction t(*db_);
    const LeaseRow row = load_lease_row(*db_, run_id);
    if (!row.found) throw ServiceError(StatusCode::NOT_FOUND, fmt::format("no run with id '{:.80}'", run_id));
    if (row.state != kFailed && row.state != kCancelled)
      throw ServiceError(StatusCode::FAILED_PRECONDITION,
                         fmt::format("run {} is {}: only FAILED and CANCELLED runs can be retried", run_id,
                                     state_name(row.state)));
    requeue_locked(run_id, now, "rubble retry --run", out.run_ids);
    t.commit();
    spdlog::info("run {} retried: {} runs requeued", run_id, out.run_ids.size());
    return out;
  }
  // A campaign: made active again and its RUNNING runs' cancel requests dropped in one
  // transaction, then its FAILED and CANCELLED runs requeued in batches (packings first, so a
  // shear run finds its packing requeued already).
  std::vector<std::string> candidates;
  {
    std::lock_guard lock(mutex_);
    campaign_locked(*db_, campaign_id);  // NOT_FOUND
    Transaction t(*db_);
    db_->query("UPDATE campaigns SET cancelled = NULL WHERE id = ?1", campaign_id).run();
    db_->query(
           "UPDATE runs SET cancel_requested = 0 WHERE state = ?2 AND cancel_requested != 0 AND id IN "
           "(SELECT run_id FROM campaign_runs WHERE campaign_id = ?1)",
           campaign_id, kRunning)
        .run();
    auto q = db_->query(
        "SELECT r.id FROM runs r WHERE r.state IN (?2, ?3) AND r.id IN "
        "(SELECT run_id FROM campaign_runs WHERE campaign_id = ?1) ORDER BY r.kind = ?4 DESC, r.seq",
        campaign_id, kFailed, kCancelled, kPacking);
    while (q.step()) candidates.push_back(q.text(0));
    t.commit();
  }
  const std::string why = fmt::format("rubble retry --campaign {}", campaign_id);
  for (std::size_t begin = 0; begin < candidates.size(); begin += kSubmitBatch) {
    const std::size_t end = std::min(candidates.size(), begin + kSubmitBatch);
    std::lock_guard lock(mutex_);
    const std::int64_t now = now_ms();
    Transaction t(*db_);
    for (std::size_t k = begin; k < end; ++k) requeue_locked(candidates[k], now, why, out.run_ids);
    t.commit();
  }
  spdlog::info("campaign {} retried: {} runs requeued", campaign_id, out.run_ids.size());
  return out;
}

std::vector<AnalysisConfiguration> Store::analysis_input(const std::string& campaign_id) {
  std::lock_guard lock(read_mutex_);
  ReadTransaction t(*rdb_);
  {
    auto q = rdb_->query("SELECT 1 FROM campaigns WHERE id = ?1 AND complete = 1", campaign_id);
    if (!q.step()) throw ServiceError(StatusCode::NOT_FOUND, fmt::format("no campaign with id '{:.80}'", campaign_id));
  }
  std::vector<AnalysisConfiguration> out;
  std::unordered_map<std::string, std::size_t> index;
  {
    auto q = rdb_->query(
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
  auto q = rdb_->query(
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

v1::Run Store::run_locked(Db& db, const std::string& id, bool history) {
  auto q = db.query(
      "SELECT " RUN_COLUMNS ", COALESCE(cr.campaign_id, ''), COALESCE(cr.configuration, ''), "
      "COALESCE(cr.grp, '') FROM runs r" RUN_CHECKPOINT_JOIN "LEFT JOIN campaign_runs cr ON cr.link = "
      "(SELECT MIN(link) FROM campaign_runs WHERE run_id = r.id) WHERE r.id = ?1",
      id);
  if (!q.step()) throw ServiceError(StatusCode::NOT_FOUND, fmt::format("no run with id '{:.80}'", id));
  v1::Run r;
  run_from_row(q, &r);
  r.set_campaign_id(q.text(kRunColumns));
  r.set_configuration(q.text(kRunColumns + 1));
  r.set_group(q.text(kRunColumns + 2));
  if (history) {
    auto h = db.query(
        "SELECT time_ms, event, detail FROM (SELECT seq, time_ms, event, detail FROM run_events WHERE run_id = ?1 "
        "ORDER BY seq DESC LIMIT ?2) ORDER BY seq",
        id, kMaxHistory);
    while (h.step()) {
      v1::RunEvent* e = r.add_history();
      set_timestamp(e->mutable_time(), h.i64(0));
      e->set_event(h.text(1));
      e->set_detail(h.text(2));
    }
  }
  return r;
}

v1::Run Store::run(const std::string& id) {
  std::lock_guard lock(read_mutex_);
  ReadTransaction t(*rdb_);
  return run_locked(*rdb_, id, true);
}

RunPage Store::list_runs(const RunFilter& f) {
  // Tokens are checked before any lock is taken.
  const std::int64_t after_link = f.campaign_id.empty() ? 0 : parse_token(f.page_token, 'l', 0);
  const std::int64_t after_seq = f.campaign_id.empty() ? parse_token(f.page_token, 'r', 0) : 0;
  std::lock_guard lock(read_mutex_);
  ReadTransaction t(*rdb_);
  Db& db = *rdb_;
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
    const std::int64_t after = after_link;
    {
      auto q = db.query("SELECT 1 FROM campaigns WHERE id = ?1 AND complete = 1", f.campaign_id);
      if (!q.step()) throw ServiceError(StatusCode::NOT_FOUND, fmt::format("no campaign with id '{:.80}'", f.campaign_id));
    }
    {
      auto q = db.query(
          "SELECT COUNT(*) FROM campaign_runs cr JOIN runs r ON r.id = cr.run_id WHERE cr.campaign_id = ?1 "
          "AND (?2 = 0 OR r.state = ?2) AND (?3 = 0 OR r.kind = ?3) AND (?4 = '' OR cr.configuration = ?4)",
          f.campaign_id, static_cast<int>(f.state), static_cast<int>(f.kind), f.configuration);
      if (q.step()) page.total_size = q.i64(0);
    }
    auto q = db.query(
        "SELECT " RUN_COLUMNS ", cr.campaign_id, cr.configuration, cr.grp, cr.link FROM campaign_runs cr "
        "JOIN runs r ON r.id = cr.run_id" RUN_CHECKPOINT_JOIN "WHERE cr.campaign_id = ?1 AND cr.link > ?2 "
        "AND (?3 = 0 OR r.state = ?3) AND (?4 = 0 OR r.kind = ?4) AND (?5 = '' OR cr.configuration = ?5) "
        "ORDER BY cr.link LIMIT ?6",
        f.campaign_id, after, static_cast<int>(f.state), static_cast<int>(f.kind), f.configuration, limit);
    return read_page(q, 'l');
  }
  const std::int64_t after = after_seq;
  {
    auto q = db.query(
        "SELECT COUNT(*) FROM runs r WHERE (?1 = 0 OR r.state = ?1) AND (?2 = 0 OR r.kind = ?2) AND "
        "(?3 = '' OR EXISTS (SELECT 1 FROM campaign_runs x WHERE x.run_id = r.id AND x.configuration = ?3))",
        static_cast<int>(f.state), static_cast<int>(f.kind), f.configuration);
    if (q.step()) page.total_size = q.i64(0);
  }
  auto q = db.query(
      "SELECT " RUN_COLUMNS ", COALESCE(cr.campaign_id, ''), COALESCE(cr.configuration, ''), "
      "COALESCE(cr.grp, ''), r.seq FROM runs r" RUN_CHECKPOINT_JOIN "LEFT JOIN campaign_runs cr ON cr.link = "
      "(SELECT MIN(link) FROM campaign_runs WHERE run_id = r.id AND (?4 = '' OR configuration = ?4)) "
      "WHERE r.seq > ?1 AND (?2 = 0 OR r.state = ?2) AND (?3 = 0 OR r.kind = ?3) AND "
      "(?4 = '' OR EXISTS (SELECT 1 FROM campaign_runs x WHERE x.run_id = r.id AND x.configuration = ?4)) "
      "ORDER BY r.seq LIMIT ?5",
      after, static_cast<int>(f.state), static_cast<int>(f.kind), f.configuration, limit);
  return read_page(q, 'r');
}

v1::Run Store::cancel_run(const std::string& id) {
  std::lock_guard lock(mutex_);
  run_locked(*db_, id, false);  // NOT_FOUND
  Transaction t(*db_);
  cancel_locked(id, now_ms());
  t.commit();
  v1::Run r = run_locked(*db_, id, false);
  spdlog::info("run {} cancel requested: now {}", id, state_name(r.state()));
  return r;
}

ArtifactInfo Store::artifact(const std::string& run_id) {
  std::lock_guard lock(read_mutex_);
  ReadTransaction t(*rdb_);
  auto q = rdb_->query(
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
    move_runs(*db_, kWaiting, kQueued, "", "packing_id = ?1", packing_id);
    return;
  }
  const char* event = nullptr;
  std::string why;
  if (state == v1::RUN_STATE_FAILED) {
    event = "failed";
    why = clip(fmt::format("packing {} failed: {}", packing_id, error));
  } else if (state == v1::RUN_STATE_CANCELLED) {
    event = "cancelled";
    why = fmt::format("packing {} was cancelled", packing_id);
  } else {
    return;
  }
  db_->query(
         "INSERT INTO run_events(run_id, time_ms, event, detail) SELECT id, ?2, ?3, ?4 FROM runs "
         "WHERE packing_id = ?1 AND state = " SQL_WAITING,
         packing_id, now, event, clip_utf8(why, kMaxEventDetail, " [...]"))
      .run();
  move_runs(*db_, kWaiting, state, "error = ?2, finished = ?3", "packing_id = ?1", packing_id, why, now);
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
        "WHERE state = " SQL_RUNNING " AND lease_expires < ?1",
        now);
    while (q.step())
      expired.push_back({q.text(0), q.i32(1), q.i32(2), q.i32(3), q.i64(4) != 0, q.text(5), q.text(6)});
  }
  for (const Expired& e : expired) {
    const std::string who = fmt::format("worker {}, attempt {} of {}", e.worker, e.attempts, e.max_attempts);
    if (e.cancel) {
      move_run(*db_, e.id, kRunning, kCancelled, "lease_id = NULL, lease_expires = NULL, finished = ?2", now);
      add_event(*db_, e.id, now, "lease_expired", who + ": CANCELLED");
      add_event(*db_, e.id, now, "cancelled", "its lease expired after a cancel request");
      if (e.kind == kPacking) finish_packing_locked(e.id, v1::RUN_STATE_CANCELLED, "", now);
      spdlog::info("run {}: lease of {} expired after cancellation: CANCELLED", e.id, e.worker);
    } else if (e.attempts >= e.max_attempts) {
      const std::string error = clip(fmt::format("lease expired after {} attempts; last error: {}", e.attempts,
                                                 e.error.empty() ? "none" : e.error));
      move_run(*db_, e.id, kRunning, kFailed, "lease_id = NULL, lease_expires = NULL, error = ?2, finished = ?3", error,
               now);
      add_event(*db_, e.id, now, "lease_expired", who + ": FAILED");
      add_event(*db_, e.id, now, "failed", error);
      if (e.kind == kPacking) finish_packing_locked(e.id, v1::RUN_STATE_FAILED, error, now);
      spdlog::warn("run {}: lease of {} expired, attempts exhausted ({}): FAILED", e.id, e.worker, e.attempts);
    } else {
      move_run(*db_, e.id, kRunning, kQueued, "lease_id = NULL, lease_expires = NULL");
      add_event(*db_, e.id, now, "lease_expired", who + ": requeued");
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
    auto q = db_->query("SELECT 1 FROM runs WHERE state = " SQL_RUNNING " AND lease_expires < ?1 LIMIT 1", now);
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
        "SELECT id, priority, seq FROM runs WHERE kind = ?1 AND state = " SQL_QUEUED
        " ORDER BY priority DESC, seq LIMIT 1",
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
    // that another worker is still making) or the queue is empty for good. One count per
    // state, each over its partial index.
    auto q = db_->query(
        "SELECT (SELECT COUNT(*) FROM runs WHERE state = " SQL_WAITING ") + (SELECT COUNT(*) FROM runs WHERE state = "
        SQL_QUEUED ") + (SELECT COUNT(*) FROM runs WHERE state = " SQL_RUNNING ")");
    if (q.step()) out.unfinished = q.i64(0);
    t.commit();
    return out;
  }
  out.lease_id = random_hex128();
  out.expires_ms = now + std::int64_t{options_.lease_seconds} * 1000;
  // Where this attempt starts (the latest checkpoint, or the beginning) and what the last one
  // had reached: the steps between are computed twice.
  std::optional<v1::RunCheckpoint> checkpoint;
  {
    auto c = db_->query("SELECT steps, shear_displacement, phase, size, sha256, stored FROM checkpoints WHERE run_id = ?1",
                        best_id);
    if (c.step()) {
      checkpoint.emplace();
      checkpoint->set_steps(static_cast<std::uint64_t>(c.i64(0)));
      checkpoint->set_shear_displacement(c.f64(1));
      checkpoint->set_phase(c.text(2));
      checkpoint->set_size(static_cast<std::uint64_t>(c.i64(3)));
      checkpoint->set_sha256(c.text(4));
      set_timestamp(checkpoint->mutable_stored(), c.i64(5));
    }
  }
  const std::uint64_t start = checkpoint ? checkpoint->steps() : 0;
  std::uint64_t reached = 0;
  {
    auto p = db_->query("SELECT progress_pb FROM runs WHERE id = ?1 AND progress_pb IS NOT NULL", best_id);
    v1::Progress last;
    if (p.step() && last.ParseFromString(p.blob(0))) reached = last.steps();
  }
  const std::uint64_t lost = reached > start ? reached - start : 0;
  if (!move_run(*db_, best_id, kQueued, kRunning,
                "attempts = attempts + 1, lease_id = ?2, lease_expires = ?3, worker = ?4, started = ?5, "
                "progress_pb = NULL, cancel_requested = 0, resumed_steps = ?6, lost_steps = lost_steps + ?7",
                out.lease_id, out.expires_ms, worker, now, static_cast<std::int64_t>(start),
                static_cast<std::int64_t>(lost)))
    throw ServiceError(StatusCode::INTERNAL, "the run chosen for a lease is no longer queued");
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
  if (checkpoint) *out.job.mutable_checkpoint() = *checkpoint;
  add_event(*db_, best_id, now, "leased",
            fmt::format("worker {}, attempt {}{}", worker, out.job.attempt(),
                        checkpoint ? fmt::format(", resuming from the checkpoint at step {} ({}, δ = {:.4f} m){}",
                                                 checkpoint->steps(), checkpoint->phase(),
                                                 checkpoint->shear_displacement(),
                                                 lost > 0 ? fmt::format("; {} steps computed again", lost) : "")
                                   : (lost > 0 ? fmt::format(", from the start; {} steps computed again", lost) : "")));
  t.commit();
  return out;
}

HeartbeatOutcome Store::heartbeat(const std::string& run_id, const std::string& lease_id,
                                  const v1::Progress* progress) {
  std::lock_guard lock(mutex_);
  const RelaxedDurability relaxed(*db_, true);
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

namespace {
std::string lower_hex(std::string s) {
  for (char& ch : s)
    if (ch >= 'A' && ch <= 'F') ch = static_cast<char>(ch - 'A' + 'a');
  return s;
}
// The run is SUCCEEDED with the result `lease_id` stored, of the same artifact.
bool stored_by(const LeaseRow& row, const std::string& lease_id, const std::string& sha256) {
  return row.found && row.state == kSucceeded && !lease_id.empty() && row.completed_lease == lease_id &&
         !sha256.empty() && row.artifact_sha256 == lower_hex(sha256);
}
}  // namespace

Store::LeaseHolder Store::check_lease(const std::string& run_id, const std::string& lease_id,
                                      const std::string& sha256) {
  std::lock_guard lock(mutex_);
  LeaseHolder holder;
  LeaseRow row = load_lease_row(*db_, run_id);
  if (stored_by(row, lease_id, sha256)) holder.already_stored = true;
  else row = require_lease(*db_, run_id, lease_id);
  holder.worker = row.worker;
  holder.kind = static_cast<v1::JobKind>(row.kind);
  holder.packing_id = row.packing_id;
  auto q = db_->query("SELECT parameters_json FROM runs WHERE id = ?1", run_id);
  if (q.step()) holder.parameters_json = q.text(0);
  return holder;
}

bool Store::complete(const std::string& run_id, const std::string& lease_id, v1::RunResult result,
                     const fs::path& uploaded) {
  // The upload arrives under a name no other upload has (<run>.<lease>.<random>.h5), already
  // linked into place and made durable by store_upload() outside the lock, so the critical
  // section is the one commit: concurrent completions do not queue behind each other's fsync.
  std::lock_guard lock(mutex_);
  const std::int64_t now = now_ms();
  const fs::path relative = fs::relative(uploaded, options_.data_dir).lexically_normal();
  LeaseRow row;
  // Removes `uploaded`, unless (it cannot be, but the stored file is never touched) it is the
  // run's stored artifact.
  auto drop_upload = [&] {
    if (!row.artifact_path.empty() && fs::path(row.artifact_path).lexically_normal() == relative) return;
    std::error_code ec;
    fs::remove(uploaded, ec);
  };
  try {
    Transaction t(*db_);
    row = load_lease_row(*db_, run_id);
    if (stored_by(row, lease_id, result.artifact_sha256())) {
      drop_upload();
      return false;  // a repeated Complete of this lease raced the first one
    }
    row = require_lease(*db_, run_id, lease_id);
    check_result(result, static_cast<v1::JobKind>(row.kind));
    if (result.worker().empty()) result.set_worker(row.worker);
    move_run(*db_, run_id, kRunning, kSucceeded,
             "result_pb = ?2, artifact_path = ?3, artifact_size = ?4, artifact_sha256 = ?5, finished = ?6, "
             "lease_id = NULL, lease_expires = NULL, error = '', completed_lease = ?7",
             Blob{result.SerializeAsString()}, relative.string(), static_cast<std::int64_t>(result.artifact_size()),
             result.artifact_sha256(), now, lease_id);
    add_event(*db_, run_id, now, "succeeded", fmt::format("worker {}", row.worker));
    if (row.kind == kPacking) finish_packing_locked(run_id, v1::RUN_STATE_SUCCEEDED, "", now);
    t.commit();
  } catch (...) {
    row.artifact_path.clear();  // the row read in a rolled-back transaction: `uploaded` is ours
    drop_upload();              // a stale or failed completion leaves nothing behind
    throw;
  }
  return true;
}

fs::path Store::store_upload(const fs::path& tmp, const std::string& run_id, const std::string& lease_id) const {
  const auto unavailable = [&](const std::string& reason) {
    return ServiceError(StatusCode::UNAVAILABLE,
                        fmt::format("the server cannot store the upload of run {} now: {}; keep the result and retry",
                                    run_id, reason));
  };
  const fs::path dir = artifacts_dir();
  fs::path final_path;
  for (int attempt = 0;; ++attempt) {
    final_path = dir / fmt::format("{}.{}.{}.h5", run_id, lease_id, random_hex128().substr(0, 16));
    if (::link(tmp.c_str(), final_path.c_str()) == 0) break;  // never replaces: EEXIST instead
    const int err = errno;
    if (err == EEXIST && attempt < 8) continue;
    ::unlink(tmp.c_str());
    throw unavailable(fmt::format("cannot link the upload to {}: {}", final_path.filename().string(),
                                  std::strerror(err)));
  }
  if (::unlink(tmp.c_str()) != 0) {
    const int err = errno;
    ::unlink(final_path.c_str());
    throw unavailable(fmt::format("cannot remove the temporary file {}: {}", tmp.filename().string(),
                                  std::strerror(err)));
  }
  if (const int err = fsync_dir(dir); err != 0) {
    ::unlink(final_path.c_str());
    throw unavailable(fmt::format("cannot fsync the directory {}: {}", dir.string(), std::strerror(err)));
  }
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
  move_run(*db_, run_id, kRunning, state, "error = ?2, lease_id = NULL, lease_expires = NULL, finished = ?3", err,
           final_state ? std::optional<std::int64_t>(now) : std::nullopt);
  add_event(*db_, run_id, now, "failed", err);
  if (state == v1::RUN_STATE_CANCELLED) add_event(*db_, run_id, now, "cancelled", "it failed after a cancel request");
  if (row.kind == kPacking && final_state) finish_packing_locked(run_id, state, err, now);
  t.commit();
  return state;
}

v1::RunState Store::release(const std::string& run_id, const std::string& lease_id) {
  std::lock_guard lock(mutex_);
  const std::int64_t now = now_ms();
  Transaction t(*db_);
  const LeaseRow row = require_lease(*db_, run_id, lease_id);
  add_event(*db_, run_id, now, "released", fmt::format("worker {}", row.worker));
  v1::RunState state;
  if (row.cancel_requested) {
    state = v1::RUN_STATE_CANCELLED;
    move_run(*db_, run_id, kRunning, kCancelled,
             "lease_id = NULL, lease_expires = NULL, attempts = MAX(attempts - 1, 0), finished = ?2", now);
    add_event(*db_, run_id, now, "cancelled", "released after a cancel request");
    if (row.kind == kPacking) finish_packing_locked(run_id, state, "", now);
  } else {
    state = v1::RUN_STATE_QUEUED;
    move_run(*db_, run_id, kRunning, kQueued, "lease_id = NULL, lease_expires = NULL, attempts = MAX(attempts - 1, 0)");
  }
  t.commit();
  return state;
}

// ---- checkpoints ------------------------------------------------------------------------------

v1::RunCheckpoint Store::store_checkpoint(const std::string& run_id, const std::string& lease_id, const fs::path& tmp,
                                          const CheckpointRecord& record) {
  const auto unavailable = [&](const std::string& reason) {
    return ServiceError(StatusCode::UNAVAILABLE,
                        fmt::format("the server cannot store the checkpoint of run {} now: {}; the previous one is "
                                    "kept, try again later",
                                    run_id, reason));
  };
  // A name of its own (the content's digest): renaming it into place replaces nothing another
  // row names, and the previous checkpoint's file stays until the new row is committed.
  const fs::path dir = checkpoints_dir();
  const fs::path final_path = dir / fmt::format("{}.{}.h5", run_id, record.sha256);
  if (::rename(tmp.c_str(), final_path.c_str()) != 0) {
    const int err = errno;
    ::unlink(tmp.c_str());
    throw unavailable(fmt::format("cannot rename the upload to {}: {}", final_path.filename().string(), std::strerror(err)));
  }
  if (const int err = fsync_dir(dir); err != 0) {
    ::unlink(final_path.c_str());
    throw unavailable(fmt::format("cannot fsync the directory {}: {}", dir.string(), std::strerror(err)));
  }
  std::string previous;
  v1::RunCheckpoint out;
  {
    std::lock_guard lock(mutex_);
    const std::int64_t now = now_ms();
    try {
      Transaction t(*db_);
      require_lease(*db_, run_id, lease_id);
      {
        auto q = db_->query("SELECT path FROM checkpoints WHERE run_id = ?1", run_id);
        if (q.step()) previous = q.text(0);
      }
      const std::string rel = fs::relative(final_path, options_.data_dir).lexically_normal().string();
      db_->query(
             "INSERT INTO checkpoints(run_id, path, size, sha256, steps, shear_displacement, phase, lease_id, stored) "
             "VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9) ON CONFLICT(run_id) DO UPDATE SET path = excluded.path, "
             "size = excluded.size, sha256 = excluded.sha256, steps = excluded.steps, "
             "shear_displacement = excluded.shear_displacement, phase = excluded.phase, lease_id = excluded.lease_id, "
             "stored = excluded.stored",
             run_id, rel, static_cast<std::int64_t>(record.size), record.sha256, static_cast<std::int64_t>(record.steps),
             record.shear_displacement, record.phase, lease_id, now)
          .run();
      t.commit();
      if (previous == rel) previous.clear();  // the same bytes uploaded again
    } catch (...) {
      // Not recorded: the new file goes unless it is the one already recorded (same digest).
      if (previous != fs::relative(final_path, options_.data_dir).lexically_normal().string()) ::unlink(final_path.c_str());
      throw;
    }
    out.set_steps(record.steps);
    out.set_shear_displacement(record.shear_displacement);
    out.set_phase(record.phase);
    out.set_size(record.size);
    out.set_sha256(record.sha256);
    set_timestamp(out.mutable_stored(), now);
  }
  if (!previous.empty()) {
    std::error_code ec;
    fs::remove(options_.data_dir / previous, ec);
  }
  return out;
}

ArtifactInfo Store::checkpoint_for_lease(const std::string& run_id, const std::string& lease_id) {
  std::lock_guard lock(mutex_);
  ReadTransaction t(*db_);
  require_lease(*db_, run_id, lease_id);
  auto q = db_->query("SELECT path, size, sha256 FROM checkpoints WHERE run_id = ?1", run_id);
  if (!q.step())
    throw ServiceError(StatusCode::NOT_FOUND, fmt::format("run {} has no stored checkpoint; start it from the beginning",
                                                          run_id));
  ArtifactInfo a;
  a.path = options_.data_dir / q.text(0);
  a.size = static_cast<std::uint64_t>(q.i64(1));
  a.sha256 = q.text(2);
  return a;
}

void Store::refuse_checkpoint(const std::string& run_id, const std::string& lease_id, const std::string& reason) {
  std::string path;
  {
    std::lock_guard lock(mutex_);
    Transaction t(*db_);
    require_lease(*db_, run_id, lease_id);
    auto q = db_->query("SELECT path, steps FROM checkpoints WHERE run_id = ?1", run_id);
    std::int64_t steps = 0;
    if (q.step()) {
      path = q.text(0);
      steps = q.i64(1);
    }
    db_->query("DELETE FROM checkpoints WHERE run_id = ?1", run_id).run();
    db_->query("UPDATE runs SET resumed_steps = 0 WHERE id = ?1", run_id).run();
    add_event(*db_, run_id, now_ms(), "checkpoint_refused",
              fmt::format("the checkpoint at step {} was not resumed ({}); the run starts from the beginning", steps,
                          reason.substr(0, kMaxEventDetail / 2)));
    t.commit();
  }
  if (!path.empty()) {
    std::error_code ec;
    fs::remove(options_.data_dir / path, ec);
  }
}

int Store::collect_checkpoint_files(std::chrono::seconds min_age) {
  std::unordered_set<std::string> named;
  {
    std::lock_guard lock(mutex_);
    ReadTransaction t(*db_);
    auto q = db_->query("SELECT path FROM checkpoints");
    while (q.step()) named.insert(fs::path(q.text(0)).filename().string());
  }
  int removed = 0;
  std::error_code ec;
  const auto now = fs::file_time_type::clock::now();
  for (const auto& entry : fs::directory_iterator(checkpoints_dir(), ec)) {
    const fs::path& p = entry.path();
    std::error_code e2;
    const bool old = now - fs::last_write_time(p, e2) >= min_age;
    // A file being linked into place has no row for a moment: only files a minute old go.
    const bool stray = (p.extension() == ".h5" && !named.count(p.filename().string())) || p.extension() == ".tmp";
    if (stray && old && fs::remove(p, e2)) ++removed;
  }
  return removed;
}

}  // namespace rubble::service
