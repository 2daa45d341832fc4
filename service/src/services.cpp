#include "services.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <malloc.h>
#include <mutex>
#include <set>
#include <thread>
#include <vector>

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include "analysis.hpp"
#include "result_check.hpp"
#include "run_states.hpp"
#include "db.hpp"
#include "rubble/h5io.hpp"
#include "rubble/sha256.hpp"
#include "status.hpp"

namespace rubble::service {

namespace fs = std::filesystem;
using grpc::Status;
using grpc::StatusCode;

namespace {

// Refused calls are logged, at most kRefusedLogLines a minute; then one line says how many more
// there were (a caller hammering the server with bad tokens cannot fill the disk with logs).
class RefusedLog {
 public:
  static constexpr int kRefusedLogLines = 10;
  void log(const char* service, const char* method, const std::string& peer, const std::string& why) {
    std::lock_guard lock(m_);
    const auto now = std::chrono::steady_clock::now();
    if (now - window_ >= std::chrono::minutes(1)) {
      if (suppressed_ > 0)
        spdlog::warn("{} more refused calls (bad or missing tokens) in the last minute were not logged", suppressed_);
      window_ = now;
      lines_ = 0;
      suppressed_ = 0;
    }
    if (lines_ < kRefusedLogLines) {
      ++lines_;
      spdlog::warn("{}/{} from {}: {}{}", service, method, quote(peer), why,
                   lines_ == kRefusedLogLines ? " (further refused calls this minute are counted, not logged)" : "");
    } else {
      ++suppressed_;
    }
  }

 private:
  std::mutex m_;
  std::chrono::steady_clock::time_point window_ = std::chrono::steady_clock::now();
  int lines_ = 0;
  long suppressed_ = 0;
};
RefusedLog refused_log;

// SQLite cannot write (disk full, read-only or vanished files, locked): the server's fault,
// for the caller to retry, not a bad request.
Status storage_status(const SqliteError& e) {
  switch (e.code()) {
    case 13:  // SQLITE_FULL
    case 10:  // SQLITE_IOERR
    case 8:   // SQLITE_READONLY
    case 14:  // SQLITE_CANTOPEN
    case 5:   // SQLITE_BUSY
    case 6:   // SQLITE_LOCKED
      return {StatusCode::UNAVAILABLE,
              fmt::format("the server cannot write its database now ({}); nothing was changed, retry later", e.what())};
    default:
      return {StatusCode::INTERNAL, std::string("database error: ") + e.what()};
  }
}

// Auth, then the body; every exception becomes a status in to_status. INTERNAL is logged.
template <class F>
Status guarded(ServiceContext& c, grpc::ServerContext* ctx, Role role, const char* service, const char* method,
               F&& body) {
  Status s = c.auth.check(*ctx, role, service);
  if (!s.ok()) {
    refused_log.log(service, method, ctx->peer(), s.error_message());
    return s;
  }
  try {
    body();
    return Status::OK;
  } catch (const SqliteError& e) {
    Status st = storage_status(e);
    spdlog::error("{}/{}: {}: {}", service, method, code_name(st.error_code()), st.error_message());
    return st;
  } catch (...) {
    Status st = to_status(std::current_exception());
    if (st.error_code() == StatusCode::INTERNAL || st.error_code() == StatusCode::DATA_LOSS)
      spdlog::error("{}/{}: {}: {}", service, method, code_name(st.error_code()), st.error_message());
    return st;
  }
}

[[noreturn]] void invalid(const std::string& m) { throw ServiceError(StatusCode::INVALID_ARGUMENT, m); }

void require_id(const std::string& value, const char* field) {
  if (value.empty()) invalid(fmt::format("{} is empty", field));
  if (value.size() > 128) invalid(fmt::format("{} is {} bytes long; ids are at most 128", field, value.size()));
}

int page_size(int requested, int default_size, int max_size) {
  if (requested < 0) invalid(fmt::format("page_size = {} is negative; give 0 (default {}) to {}", requested, default_size, max_size));
  if (requested > max_size) invalid(fmt::format("page_size = {} is more than the limit of {}", requested, max_size));
  return requested == 0 ? default_size : requested;
}

bool is_hex_id(const std::string& s) {
  if (s.empty() || s.size() > 128) return false;
  for (char ch : s)
    if (!((ch >= '0' && ch <= '9') || (ch >= 'a' && ch <= 'f'))) return false;
  return true;
}

// Streams a stored artifact in chunks of at most `chunk` bytes.
void stream_file(const ArtifactInfo& a, grpc::ServerContext* ctx, grpc::ServerWriter<v1::ArtifactChunk>* writer,
                 std::size_t chunk, StreamSlots::Slot& slot) {
  const int fd = ::open(a.path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0)
    throw ServiceError(StatusCode::DATA_LOSS, fmt::format("artifact file {} cannot be read: {}", a.path.string(), std::strerror(errno)));
  struct Closer {
    int fd;
    ~Closer() { ::close(fd); }
  } closer{fd};
  const off_t size = ::lseek(fd, 0, SEEK_END);
  ::lseek(fd, 0, SEEK_SET);
  if (size < 0 || static_cast<std::uint64_t>(size) != a.size)
    throw ServiceError(StatusCode::DATA_LOSS, fmt::format("artifact file {} has {} bytes, {} were stored", a.path.string(), size, a.size));
  std::vector<char> buf(chunk);
  std::uint64_t offset = 0;
  do {
    if (ctx->IsCancelled()) throw ServiceError(StatusCode::CANCELLED, "the client cancelled the download");
    std::size_t got = 0;
    while (got < chunk && offset + got < a.size) {
      const ssize_t n = ::read(fd, buf.data() + got, chunk - got);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) throw ServiceError(StatusCode::DATA_LOSS, fmt::format("reading {} failed", a.path.string()));
      got += static_cast<std::size_t>(n);
    }
    v1::ArtifactChunk msg;
    msg.set_data(buf.data(), got);
    msg.set_offset(offset);
    msg.set_total_size(a.size);
    msg.set_sha256(a.sha256);
    if (!writer->Write(msg)) throw ServiceError(StatusCode::CANCELLED, "the client went away during the download");
    slot.touch();
    offset += got;
  } while (offset < a.size);
}

}  // namespace

// ================================ CampaignService =============================================

Status CampaignServiceImpl::SubmitCampaign(grpc::ServerContext* ctx, const v1::SubmitCampaignRequest* req,
                                           v1::SubmitCampaignResponse* resp) {
  return guarded(c_, ctx, Role::client, "CampaignService", "SubmitCampaign", [&] {
    const StreamSlots::Slot query = c_.queries.acquire(ctx, "CampaignService/SubmitCampaign");
    const auto t0 = std::chrono::steady_clock::now();
    NewCampaign nc;
    try {
      reject_unknown_fields(*req, "");
      nc = prepare_campaign(req->spec(), c_.store.options().default_max_attempts, c_.limits);
    } catch (const ServiceError& e) {
      spdlog::info("submission '{}' rejected: {}", quote(req->spec().name()), quote(e.what(), 600));
      throw;
    }
    SubmitOutcome o = c_.store.submit(nc);
    *resp->mutable_campaign() = o.campaign;
    resp->set_created(o.created);
    resp->set_new_runs(o.new_runs);
    const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    spdlog::info("campaign {} '{}' {}: {} configurations x {} seeds, {} packings, {} new runs ({:.0f} ms)", nc.id,
                 nc.name, o.created ? "submitted" : "resubmitted (already stored)", nc.configurations.size(),
                 nc.packing_seed_count, nc.packings.size(), o.new_runs, ms);
    if (nc.shear_runs.size() > 10000) {
      nc = NewCampaign{};
      ::malloc_trim(0);  // a large submission's parameters go back to the system, not to the heap's free lists
    }
  });
}

Status CampaignServiceImpl::GetCampaign(grpc::ServerContext* ctx, const v1::GetCampaignRequest* req, v1::Campaign* resp) {
  return guarded(c_, ctx, Role::client, "CampaignService", "GetCampaign", [&] {
    const StreamSlots::Slot query = c_.queries.acquire(ctx, "CampaignService/GetCampaign");
    require_id(req->id(), "id");
    *resp = c_.store.campaign(req->id());
  });
}

Status CampaignServiceImpl::ListCampaigns(grpc::ServerContext* ctx, const v1::ListCampaignsRequest* req,
                                          v1::ListCampaignsResponse* resp) {
  return guarded(c_, ctx, Role::client, "CampaignService", "ListCampaigns", [&] {
    const StreamSlots::Slot query = c_.queries.acquire(ctx, "CampaignService/ListCampaigns");
    const int n = page_size(req->page_size(), 50, c_.max_page_size);
    CampaignPage page = c_.store.list_campaigns(n, req->page_token());
    for (auto& c : page.campaigns) *resp->add_campaigns() = std::move(c);
    resp->set_next_page_token(page.next_page_token);
  });
}

Status CampaignServiceImpl::CancelCampaign(grpc::ServerContext* ctx, const v1::CancelCampaignRequest* req,
                                           v1::Campaign* resp) {
  return guarded(c_, ctx, Role::client, "CampaignService", "CancelCampaign", [&] {
    const StreamSlots::Slot query = c_.queries.acquire(ctx, "CampaignService/CancelCampaign");
    require_id(req->id(), "id");
    *resp = c_.store.cancel_campaign(req->id());
  });
}

Status CampaignServiceImpl::WatchCampaign(grpc::ServerContext* ctx, const v1::WatchCampaignRequest* req,
                                          grpc::ServerWriter<v1::CampaignProgress>* writer) {
  return guarded(c_, ctx, Role::client, "CampaignService", "WatchCampaign", [&] {
    require_id(req->id(), "id");
    int interval = req->interval_ms();
    if (interval == 0) interval = 1000;
    if (interval < 100 || interval > 60000)
      invalid(fmt::format("interval_ms = {} is outside the allowed range [100, 60000] ms (0 = 1000)", req->interval_ms()));
    (void)c_.store.campaign(req->id());  // NOT_FOUND before a slot is taken
    StreamSlots::Slot slot = c_.streams.acquire(ctx, "CampaignService/WatchCampaign");
    while (true) {
      v1::CampaignProgress p;
      *p.mutable_campaign() = c_.store.campaign(req->id());
      const v1::Campaign& c = p.campaign();
      const std::int64_t created_ms = c.created().seconds() * 1000 + c.created().nanos() / 1000000;
      const double hours = std::max(1e-9, static_cast<double>(now_ms() - created_ms) / 3.6e6);
      const auto finished = c.shear_runs().succeeded() + c.shear_runs().failed() + c.packings().succeeded() +
                            c.packings().failed();
      const auto remaining = c.shear_runs().waiting() + c.shear_runs().queued() + c.shear_runs().running() +
                             c.packings().waiting() + c.packings().queued() + c.packings().running();
      const double rate = static_cast<double>(finished) / hours;
      p.set_runs_per_hour(rate);
      p.set_eta_seconds(remaining == 0 ? 0.0 : rate > 0 ? static_cast<double>(remaining) / rate * 3600.0 : -1.0);
      if (!writer->Write(p)) return;  // the client went away
      slot.touch();
      if (c.state() != v1::CAMPAIGN_STATE_ACTIVE) return;
      const auto until = std::chrono::steady_clock::now() + std::chrono::milliseconds(interval);
      while (std::chrono::steady_clock::now() < until) {
        if (ctx->IsCancelled()) return;
        if (c_.shutting_down.load()) throw ServiceError(StatusCode::UNAVAILABLE, "the server is shutting down");
        std::this_thread::sleep_for(std::chrono::milliseconds(std::min(50, interval)));
      }
    }
  });
}

Status CampaignServiceImpl::GetAnalysis(grpc::ServerContext* ctx, const v1::GetAnalysisRequest* req,
                                        v1::CampaignAnalysis* resp) {
  return guarded(c_, ctx, Role::client, "CampaignService", "GetAnalysis", [&] {
    const StreamSlots::Slot query = c_.queries.acquire(ctx, "CampaignService/GetAnalysis");
    require_id(req->id(), "id");
    *resp = analyse(req->id(), c_.store.analysis_input(req->id()));
  });
}

// ================================ RunService ===================================================

Status RunServiceImpl::GetRun(grpc::ServerContext* ctx, const v1::GetRunRequest* req, v1::Run* resp) {
  return guarded(c_, ctx, Role::client, "RunService", "GetRun", [&] {
    const StreamSlots::Slot query = c_.queries.acquire(ctx, "RunService/GetRun");
    require_id(req->id(), "id");
    *resp = c_.store.run(req->id());
  });
}

Status RunServiceImpl::ListRuns(grpc::ServerContext* ctx, const v1::ListRunsRequest* req, v1::ListRunsResponse* resp) {
  return guarded(c_, ctx, Role::client, "RunService", "ListRuns", [&] {
    const StreamSlots::Slot query = c_.queries.acquire(ctx, "RunService/ListRuns");
    reject_unknown_fields(*req, "");  // an unknown filter must not silently widen the listing
    RunFilter f;
    f.page_size = page_size(req->page_size(), 100, c_.max_page_size);
    if (!v1::RunState_IsValid(req->state())) invalid(fmt::format("state = {} is not a RunState", static_cast<int>(req->state())));
    if (!v1::JobKind_IsValid(req->kind())) invalid(fmt::format("kind = {} is not a JobKind", static_cast<int>(req->kind())));
    if (req->campaign_id().size() > 128) invalid("campaign_id is longer than 128 bytes");
    if (req->configuration().size() > 1000) invalid("configuration is longer than 1000 bytes");
    f.campaign_id = req->campaign_id();
    f.state = req->state();
    f.kind = req->kind();
    f.configuration = req->configuration();
    f.page_token = req->page_token();
    RunPage page = c_.store.list_runs(f);
    for (auto& r : page.runs) *resp->add_runs() = std::move(r);
    resp->set_next_page_token(page.next_page_token);
    resp->set_total_size(page.total_size);
  });
}

Status RunServiceImpl::CancelRun(grpc::ServerContext* ctx, const v1::CancelRunRequest* req, v1::Run* resp) {
  return guarded(c_, ctx, Role::client, "RunService", "CancelRun", [&] {
    const StreamSlots::Slot query = c_.queries.acquire(ctx, "RunService/CancelRun");
    require_id(req->id(), "id");
    *resp = c_.store.cancel_run(req->id());
  });
}

Status RunServiceImpl::DownloadArtifact(grpc::ServerContext* ctx, const v1::DownloadArtifactRequest* req,
                                        grpc::ServerWriter<v1::ArtifactChunk>* writer) {
  return guarded(c_, ctx, Role::client, "RunService", "DownloadArtifact", [&] {
    require_id(req->run_id(), "run_id");
    const ArtifactInfo a = c_.store.artifact(req->run_id());
    StreamSlots::Slot slot = c_.streams.acquire(ctx, "RunService/DownloadArtifact");
    stream_file(a, ctx, writer, c_.max_chunk_bytes, slot);
  });
}

Status RunServiceImpl::RetryRuns(grpc::ServerContext* ctx, const v1::RetryRunsRequest* req, v1::RetryRunsResponse* resp) {
  return guarded(c_, ctx, Role::client, "RunService", "RetryRuns", [&] {
    const StreamSlots::Slot query = c_.queries.acquire(ctx, "RunService/RetryRuns");
    reject_unknown_fields(*req, "");
    if (req->run_id().empty() == req->campaign_id().empty())
      invalid("give exactly one of run_id and campaign_id: which run, or which campaign's failed and cancelled runs");
    if (!req->run_id().empty()) require_id(req->run_id(), "run_id");
    if (!req->campaign_id().empty()) require_id(req->campaign_id(), "campaign_id");
    const RetryOutcome o = c_.store.retry(req->run_id(), req->campaign_id());
    resp->set_requeued(static_cast<int>(o.run_ids.size()));
    for (std::size_t i = 0; i < o.run_ids.size() && i < 1000; ++i) resp->add_run_ids(o.run_ids[i]);
    spdlog::info("retry of {} {}: {} runs requeued", req->run_id().empty() ? "campaign" : "run",
                 req->run_id().empty() ? req->campaign_id() : req->run_id(), o.run_ids.size());
  });
}

// ================================ WorkerService ================================================

Status WorkerServiceImpl::Lease(grpc::ServerContext* ctx, const v1::LeaseRequest* req, v1::LeaseResponse* resp) {
  return guarded(c_, ctx, Role::worker, "WorkerService", "Lease", [&] {
    check_name("worker", req->worker(), kMaxResultString, true);
    std::vector<v1::JobKind> kinds;
    for (int i = 0; i < req->kinds_size(); ++i) {
      const int k = req->kinds(i);
      if (k != v1::JOB_KIND_PACKING && k != v1::JOB_KIND_SHEAR)
        invalid(fmt::format("kinds[{}] = {} is not JOB_KIND_PACKING (1) or JOB_KIND_SHEAR (2); leave kinds empty for any", i, k));
      kinds.push_back(static_cast<v1::JobKind>(k));
    }
    const std::string worker = req->worker().empty() ? ctx->peer() : req->worker();
    LeaseOutcome o = c_.store.lease(worker, kinds);
    resp->set_granted(o.granted);
    resp->set_lease_seconds(c_.store.options().lease_seconds);
    if (!o.granted) {
      resp->set_unfinished(o.unfinished);
      return;
    }
    *resp->mutable_job() = o.job;
    resp->set_lease_id(o.lease_id);
    set_timestamp(resp->mutable_expires(), o.expires_ms);
    spdlog::info("leased {} run {} (attempt {}) to {}", o.job.kind() == v1::JOB_KIND_PACKING ? "packing" : "shear",
                 o.job.run_id(), o.job.attempt(), worker);
  });
}

Status WorkerServiceImpl::Heartbeat(grpc::ServerContext* ctx, const v1::HeartbeatRequest* req, v1::HeartbeatResponse* resp) {
  return guarded(c_, ctx, Role::worker, "WorkerService", "Heartbeat", [&] {
    require_id(req->run_id(), "run_id");
    require_id(req->lease_id(), "lease_id");
    if (req->has_progress()) check_progress(req->progress());
    if (!req->checkpoint_refused().empty()) {
      check_name("checkpoint_refused", req->checkpoint_refused(), kMaxWorkerError, true);
      c_.store.refuse_checkpoint(req->run_id(), req->lease_id(), req->checkpoint_refused());
      spdlog::warn("run {}: the worker did not resume its checkpoint: {}", req->run_id(),
                   quote(req->checkpoint_refused(), 200));
    }
    HeartbeatOutcome o = c_.store.heartbeat(req->run_id(), req->lease_id(), req->has_progress() ? &req->progress() : nullptr);
    set_timestamp(resp->mutable_expires(), o.expires_ms);
    resp->set_cancel_requested(o.cancel_requested);
  });
}

Status WorkerServiceImpl::DownloadPacking(grpc::ServerContext* ctx, const v1::DownloadPackingRequest* req,
                                          grpc::ServerWriter<v1::ArtifactChunk>* writer) {
  return guarded(c_, ctx, Role::worker, "WorkerService", "DownloadPacking", [&] {
    require_id(req->lease_id(), "lease_id");
    require_id(req->packing_id(), "packing_id");
    const ArtifactInfo a = c_.store.packing_for_lease(req->lease_id(), req->packing_id());
    StreamSlots::Slot slot = c_.streams.acquire(ctx, "WorkerService/DownloadPacking");
    stream_file(a, ctx, writer, c_.max_chunk_bytes, slot);
  });
}

namespace {

// Leases with an upload in progress: a second Complete under one lease is refused at its header,
// so two streams can never race to store (or clean up) the same run's result.
class UploadsInProgress {
 public:
  class Claim {
   public:
    Claim(UploadsInProgress& owner, std::string lease) : owner_(owner), lease_(std::move(lease)) {}
    Claim(const Claim&) = delete;
    Claim& operator=(const Claim&) = delete;
    ~Claim() {
      std::lock_guard lock(owner_.m_);
      owner_.leases_.erase(lease_);
    }

   private:
    UploadsInProgress& owner_;
    std::string lease_;
  };
  std::unique_ptr<Claim> claim(const std::string& run_id, const std::string& lease_id) {
    std::lock_guard lock(m_);
    if (!leases_.insert(lease_id).second)
      throw ServiceError(StatusCode::ALREADY_EXISTS,
                         fmt::format("an upload of run {} under this lease is already in progress; keep the result "
                                     "and retry once it has ended",
                                     run_id));
    return std::make_unique<Claim>(*this, lease_id);
  }

 private:
  std::mutex m_;
  std::set<std::string> leases_;
};
UploadsInProgress uploads_in_progress;

[[noreturn]] void cannot_store(const std::string& run_id, const std::string& why) {
  throw ServiceError(StatusCode::UNAVAILABLE,
                     fmt::format("the server cannot store the upload of run {} now: {}; keep the result and retry",
                                 run_id, why));
}

// An upload being received into a temporary file of `dir` (created exclusively); removed when
// this goes out of scope unless released. Complete and UploadCheckpoint share it.
class UploadFile {
 public:
  UploadFile(const fs::path& dir, const std::string& run_id) : run_id_(run_id) {
    static std::atomic<std::uint64_t> counter{0};
    path_ = dir / fmt::format("{}.{}.{}.tmp", run_id, now_ms(), counter.fetch_add(1));
    fd_ = ::open(path_.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
    if (fd_ < 0) {
      const int err = errno;
      path_.clear();
      cannot_store(run_id, fmt::format("cannot create a file in {}: {}", dir.string(), std::strerror(err)));
    }
  }
  UploadFile(const UploadFile&) = delete;
  UploadFile& operator=(const UploadFile&) = delete;
  ~UploadFile() {
    if (fd_ >= 0) ::close(fd_);
    std::error_code ec;
    if (!path_.empty()) fs::remove(path_, ec);
  }
  const fs::path& path() const { return path_; }
  void release() { path_.clear(); }

  // Reads the chunks after the header until the stream ends: each at most the chunk limit, no
  // more than `declared` bytes in all; a long upload keeps its lease alive.
  template <class Request>
  void receive(grpc::ServerContext* ctx, grpc::ServerReader<Request>* reader, ServiceContext& c,
               const std::string& run_id, const std::string& lease_id, std::uint64_t declared, const char* size_field,
               StreamSlots::Slot& slot) {
    const auto extend_every = std::chrono::milliseconds(std::max(1000, c.store.options().lease_seconds * 1000 / 3));
    auto last_extend = std::chrono::steady_clock::now();
    Request msg;
    while (reader->Read(&msg)) {
      slot.touch();
      if (msg.part_case() != Request::kChunk) invalid("a second header in the upload stream: after the header, only chunks");
      const std::string& data = msg.chunk();
      if (data.size() > c.max_chunk_bytes)
        invalid(fmt::format("a chunk of {} bytes is more than the limit of {} bytes", data.size(), c.max_chunk_bytes));
      if (received_ + data.size() > declared)
        invalid(fmt::format("more bytes than {} = {} (received {} so far)", size_field, declared, received_ + data.size()));
      std::size_t done = 0;
      while (done < data.size()) {
        const ssize_t n = ::write(fd_, data.data() + done, data.size() - done);
        if (n < 0 && errno == EINTR) continue;
        if (n < 0) cannot_store(run_id_, fmt::format("writing the upload failed: {}", std::strerror(errno)));
        done += static_cast<std::size_t>(n);
      }
      hash_.update(data.data(), data.size());
      received_ += data.size();
      if (std::chrono::steady_clock::now() - last_extend > extend_every) {
        c.store.heartbeat(run_id, lease_id, nullptr);
        last_extend = std::chrono::steady_clock::now();
      }
    }
    if (ctx->IsCancelled()) throw ServiceError(StatusCode::CANCELLED, "the upload was cancelled (by the worker, or idle for too long)");
  }

  // The bytes are all there and the declared ones; then durable (fsync) and closed.
  void finish(std::uint64_t declared, const std::string& declared_sha, const char* size_field, const char* sha_field) {
    if (received_ != declared)
      invalid(fmt::format("received {} bytes but {} = {}; nothing stored", received_, size_field, declared));
    const std::string actual = hash_.hex_digest();
    if (actual != declared_sha)
      throw ServiceError(StatusCode::DATA_LOSS, fmt::format("the uploaded bytes have sha256 {} but {} = {}; nothing stored",
                                                            actual, sha_field, declared_sha));
    if (::fsync(fd_) != 0) cannot_store(run_id_, fmt::format("fsync of the upload failed: {}", std::strerror(errno)));
    ::close(fd_);
    fd_ = -1;
  }

 private:
  std::string run_id_;
  fs::path path_;
  int fd_ = -1;
  Sha256 hash_;
  std::uint64_t received_ = 0;
};

// A hex SHA-256 from a client, in lower case; INVALID_ARGUMENT naming `field` otherwise.
std::string checked_sha256(std::string sha, const char* field) {
  for (char& ch : sha)
    if (ch >= 'A' && ch <= 'F') ch = static_cast<char>(ch - 'A' + 'a');
  if (sha.size() != 64 || !is_hex_id(sha)) invalid(fmt::format("{} = '{}' is not 64 hex digits", field, quote(sha)));
  return sha;
}

}  // namespace

Status WorkerServiceImpl::Complete(grpc::ServerContext* ctx, grpc::ServerReader<v1::CompleteRequest>* reader,
                                   v1::CompleteResponse* resp) {
  return guarded(c_, ctx, Role::worker, "WorkerService", "Complete", [&] {
    StreamSlots::Slot slot = c_.streams.acquire(ctx, "WorkerService/Complete");
    v1::CompleteRequest msg;
    if (!reader->Read(&msg)) {
      if (ctx->IsCancelled()) throw ServiceError(StatusCode::CANCELLED, "the upload was cancelled before its header");
      invalid("empty Complete stream: the first message must be the header");
    }
    slot.touch();
    if (msg.part_case() != v1::CompleteRequest::kHeader) invalid("the first Complete message must be the header");
    const v1::CompleteHeader header = msg.header();
    require_id(header.run_id(), "header.run_id");
    require_id(header.lease_id(), "header.lease_id");
    if (!is_hex_id(header.run_id())) invalid("header.run_id is not a run id");
    if (!is_hex_id(header.lease_id())) invalid("header.lease_id is not a lease id");
    v1::RunResult result = header.result();
    const std::string declared_sha = checked_sha256(result.artifact_sha256(), "header.result.artifact_sha256");
    result.set_artifact_sha256(declared_sha);
    const std::uint64_t declared_size = result.artifact_size();
    if (declared_size > c_.max_upload_bytes)
      throw ServiceError(StatusCode::RESOURCE_EXHAUSTED,
                         fmt::format("header.result.artifact_size = {} bytes is more than the upload limit of {} bytes",
                                     declared_size, c_.max_upload_bytes));
    // One upload per lease at a time; stale leases and results whose numbers do not add up are
    // turned away before any byte is stored; a repeat of a stored completion is acknowledged.
    const auto claim = uploads_in_progress.claim(header.run_id(), header.lease_id());
    const Store::LeaseHolder holder = c_.store.check_lease(header.run_id(), header.lease_id(), declared_sha);
    if (holder.already_stored) {
      resp->set_accepted(true);
      resp->set_already_stored(true);
      spdlog::info("run {}: its result under this lease was already stored (a repeated Complete)", header.run_id());
      return;
    }
    check_result(result, holder.kind);
    check_result_fields(result, holder.kind, holder.worker);

    UploadFile upload(c_.store.artifacts_dir(), header.run_id());
    upload.receive(ctx, reader, c_, header.run_id(), header.lease_id(), declared_size, "header.result.artifact_size",
                   slot);
    upload.finish(declared_size, declared_sha, "header.result.artifact_size", "header.result.artifact_sha256");
    const fs::path tmp = upload.path();
    const std::uint64_t received = declared_size;
    check_artifact(tmp, holder.kind, header.run_id(), holder.parameters_json, result);
    // store_upload links the file under a name of its own (never replacing one) and removes
    // tmp; complete() records it or, failing, removes that file and only that.
    const fs::path stored = c_.store.store_upload(tmp, header.run_id(), header.lease_id());
    upload.release();
    bool stored_now = false;
    try {
      stored_now = c_.store.complete(header.run_id(), header.lease_id(), result, stored);
    } catch (const ServiceError& e) {
      spdlog::info("result of run {} dropped: {}", header.run_id(), e.what());
      throw;
    }
    resp->set_accepted(true);
    resp->set_already_stored(!stored_now);  // a repeat that raced the first: its copy was removed
    spdlog::info("run {} completed ({} bytes){}", header.run_id(), received,
                 stored_now ? "" : ": already stored by an earlier Complete of this lease");
  });
}

Status WorkerServiceImpl::Fail(grpc::ServerContext* ctx, const v1::FailRequest* req, v1::FailResponse* resp) {
  return guarded(c_, ctx, Role::worker, "WorkerService", "Fail", [&] {
    require_id(req->run_id(), "run_id");
    require_id(req->lease_id(), "lease_id");
    if (req->error().size() > kMaxWorkerError)
      invalid(fmt::format("error is {} bytes long, more than the limit of {} bytes ('{}'); clip it", req->error().size(),
                          kMaxWorkerError, quote(req->error())));
    const v1::RunState s = c_.store.fail(req->run_id(), req->lease_id(), req->error(), req->retryable());
    resp->set_state(s);
    spdlog::info("run {} failed ({}): now {}: {}", req->run_id(), req->retryable() ? "retryable" : "final",
                 state_name(s), quote(req->error(), 200));
  });
}

Status WorkerServiceImpl::Release(grpc::ServerContext* ctx, const v1::ReleaseRequest* req, v1::ReleaseResponse*) {
  return guarded(c_, ctx, Role::worker, "WorkerService", "Release", [&] {
    require_id(req->run_id(), "run_id");
    require_id(req->lease_id(), "lease_id");
    const v1::RunState s = c_.store.release(req->run_id(), req->lease_id());
    spdlog::info("run {} released: now {}", req->run_id(), state_name(s));
  });
}

Status WorkerServiceImpl::UploadCheckpoint(grpc::ServerContext* ctx, grpc::ServerReader<v1::UploadCheckpointRequest>* reader,
                                           v1::UploadCheckpointResponse* resp) {
  return guarded(c_, ctx, Role::worker, "WorkerService", "UploadCheckpoint", [&] {
    StreamSlots::Slot slot = c_.streams.acquire(ctx, "WorkerService/UploadCheckpoint");
    v1::UploadCheckpointRequest msg;
    if (!reader->Read(&msg)) {
      if (ctx->IsCancelled()) throw ServiceError(StatusCode::CANCELLED, "the upload was cancelled before its header");
      invalid("empty UploadCheckpoint stream: the first message must be the header");
    }
    slot.touch();
    if (msg.part_case() != v1::UploadCheckpointRequest::kHeader) invalid("the first UploadCheckpoint message must be the header");
    const v1::CheckpointHeader header = msg.header();
    require_id(header.run_id(), "header.run_id");
    require_id(header.lease_id(), "header.lease_id");
    if (!is_hex_id(header.run_id())) invalid("header.run_id is not a run id");
    if (!is_hex_id(header.lease_id())) invalid("header.lease_id is not a lease id");
    const std::string declared_sha = checked_sha256(header.sha256(), "header.sha256");
    if (header.size() > c_.max_upload_bytes)
      throw ServiceError(StatusCode::RESOURCE_EXHAUSTED,
                         fmt::format("header.size = {} bytes is more than the upload limit of {} bytes", header.size(),
                                     c_.max_upload_bytes));
    // The same claim as Complete's: one upload per lease at a time (a checkpoint racing the
    // result of the same lease would only be dropped by the run's end anyway).
    const auto claim = uploads_in_progress.claim(header.run_id(), header.lease_id());
    const Store::LeaseHolder holder = c_.store.check_lease(header.run_id(), header.lease_id());
    if (holder.kind != v1::JOB_KIND_SHEAR) invalid(fmt::format("run {} is a packing: packings have no checkpoints", header.run_id()));

    UploadFile upload(c_.store.checkpoints_dir(), header.run_id());
    upload.receive(ctx, reader, c_, header.run_id(), header.lease_id(), header.size(), "header.size", slot);
    upload.finish(header.size(), declared_sha, "header.size", "header.sha256");
    // A checkpoint of this run: its own digest and layout check, and the run's parameters.
    CheckpointHeader h;
    try {
      h = read_checkpoint_header(upload.path().string());
    } catch (const Error& e) {
      invalid(fmt::format("the uploaded checkpoint of run {} is not a valid checkpoint ({}); the previous one is kept",
                          header.run_id(), e.what()));
    }
    if (h.meta.parameters_json != holder.parameters_json)
      invalid(fmt::format("the uploaded checkpoint is of another run (its parameters are not those of run {}); the "
                          "previous one is kept",
                          header.run_id()));
    const v1::RunCheckpoint stored = c_.store.store_checkpoint(
        header.run_id(), header.lease_id(), upload.path(),
        Store::CheckpointRecord{.size = header.size(), .sha256 = declared_sha, .steps = h.steps,
                                .shear_displacement = h.shear_displacement, .phase = h.phase});
    upload.release();  // store_checkpoint moved it into place (or removed it)
    *resp->mutable_checkpoint() = stored;
    spdlog::info("run {}: checkpoint stored (step {}, {}, δ = {:.4f} m, {} bytes)", header.run_id(), h.steps, h.phase,
                 h.shear_displacement, header.size());
  });
}

Status WorkerServiceImpl::DownloadCheckpoint(grpc::ServerContext* ctx, const v1::DownloadCheckpointRequest* req,
                                             grpc::ServerWriter<v1::ArtifactChunk>* writer) {
  return guarded(c_, ctx, Role::worker, "WorkerService", "DownloadCheckpoint", [&] {
    require_id(req->lease_id(), "lease_id");
    require_id(req->run_id(), "run_id");
    const ArtifactInfo a = c_.store.checkpoint_for_lease(req->run_id(), req->lease_id());
    StreamSlots::Slot slot = c_.streams.acquire(ctx, "WorkerService/DownloadCheckpoint");
    stream_file(a, ctx, writer, c_.max_chunk_bytes, slot);
  });
}

}  // namespace rubble::service
