#include "worker.hpp"

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <optional>
#include <thread>

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include "lease_keeper.hpp"
#include "rubble/checkpointer.hpp"
#include "rubble/config.hpp"
#include "rubble/cost_model.hpp"
#include "rubble/config.hpp"
#include "rubble/net/printable.hpp"
#include "rubble/error.hpp"
#include "rubble/sha256.hpp"

namespace rubble::worker {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

constexpr std::size_t kChunkBytes = 1 << 20;  // the contract's largest chunk
constexpr auto kStreamDeadline = std::chrono::minutes(30);
// A worker asked to stop while the server cannot take its result keeps trying this long, then
// releases the lease (the run is requeued without counting an attempt).
constexpr auto kStoppingUploadBudget = std::chrono::seconds(60);
constexpr auto kUploadFirstPause = std::chrono::seconds(1);
constexpr auto kUploadLongestPause = std::chrono::seconds(30);
// The longest error sent with Fail (the server keeps at most this much).
constexpr std::size_t kMaxErrorBytes = 8000;

std::string short_id(const std::string& id) { return id.substr(0, 12); }

const char* kind_name(v1::JobKind kind) {
  switch (kind) {
    case v1::JOB_KIND_PACKING: return "packing";
    case v1::JOB_KIND_SHEAR: return "shear run";
    default: return "job of unknown kind";
  }
}

// The files of one job in the work directory, removed when the job ends whatever happened.
struct JobFiles {
  JobFiles(const std::string& dir, const std::string& run_id)
      : artifact(fmt::format("{}/{}.h5", dir, run_id)),
        xdmf(fmt::format("{}/{}.xdmf", dir, run_id)),
        packing(fmt::format("{}/{}.packing.h5", dir, run_id)),
        checkpoint(fmt::format("{}/{}.checkpoint.h5", dir, run_id)),
        leased_checkpoint(checkpoint + ".leased") {}  // execute_shear downloads to this name
  JobFiles(const JobFiles&) = delete;
  JobFiles& operator=(const JobFiles&) = delete;
  ~JobFiles() {
    std::error_code ec;
    for (const std::string* p : {&artifact, &xdmf, &packing, &checkpoint, &leased_checkpoint}) fs::remove(*p, ec);
  }
  std::string artifact, xdmf, packing, checkpoint, leased_checkpoint;
};

// After the header: the file at `path` in chunks of at most kChunkBytes, each in `message`'s
// chunk field. False when a write failed (the stream broke: Finish() says why).
template <class Writer, class Message>
bool send_chunks(Writer& writer, Message& message, const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::string buffer(kChunkBytes, '\0');
  while (in) {
    in.read(buffer.data(), static_cast<std::streamsize>(buffer.size()));
    const auto n = static_cast<std::size_t>(in.gcount());
    if (n == 0) break;
    message.set_chunk(buffer.data(), n);
    if (!writer.Write(message)) return false;
  }
  return true;
}

// A lease that stopped being ours: the server said so, or it no longer knows the lease.
bool lease_gone(const grpc::Status& s) {
  return s.error_code() == grpc::StatusCode::ABORTED || s.error_code() == grpc::StatusCode::NOT_FOUND;
}

// Complete answered with one of these did not refuse the result: the server cannot store it
// now (UNAVAILABLE: disk full, unwritable directory; or it is unreachable), is at its stream
// limit (RESOURCE_EXHAUSTED), another upload under this lease is in progress (ALREADY_EXISTS),
// or the upload did not get through (DEADLINE_EXCEEDED, and UNKNOWN or CANCELLED from a dropped
// or idle-cancelled stream). The result and the lease are kept and the upload is tried again.
bool upload_retryable(grpc::StatusCode code) {
  switch (code) {
    case grpc::StatusCode::UNAVAILABLE:
    case grpc::StatusCode::RESOURCE_EXHAUSTED:
    case grpc::StatusCode::ALREADY_EXISTS:
    case grpc::StatusCode::DEADLINE_EXCEEDED:
    case grpc::StatusCode::UNKNOWN:
    case grpc::StatusCode::CANCELLED: return true;
    default: return false;
  }
}

// The server's message is escaped: it goes into log lines.
std::string describe(const grpc::Status& s) {
  return fmt::format("{}: {}", net::status_name(s.error_code()), net::printable(s.error_message()));
}

double seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }

std::string finish_line(const v1::Job& job, const v1::RunResult& r) {
  if (job.kind() == v1::JOB_KIND_PACKING)
    return fmt::format("{} blocks, porosity {:.4f}{}", r.final_particles(), r.porosity(),
                       r.reached_target_porosity() ? "" : " (target not reached)");
  return fmt::format("S̄ = {:.3f} N, τ̄_R = {:.1f} Pa, {} breakage events ({} before shearing, {} during)",
                     r.window().mean_shear_force(), r.window().mean_shear_resistance(), r.breakage_events(),
                     r.breakage_events_before_shearing(), r.breakage_events_during_shearing());
}

}  // namespace

Worker::Worker(Options options, const std::atomic<bool>& stop)
    : options_(std::move(options)),
      stop_(stop),
      channel_(net::make_channel(options_.endpoint)),
      stub_(v1::WorkerService::NewStub(channel_)) {}

bool Worker::pause(std::chrono::milliseconds d) const {
  // Short naps, so that a signal is honoured within a tenth of a second.
  const auto until = Clock::now() + d;
  while (Clock::now() < until) {
    if (stop_.load()) return false;
    std::this_thread::sleep_for(std::min<Clock::duration>(100ms, until - Clock::now()));
  }
  return !stop_.load();
}

template <class Call>
grpc::Status Worker::with_retries(Call&& call, std::chrono::seconds budget, Retry mode) {
  const auto start = Clock::now();
  std::chrono::milliseconds wait = 500ms;
  for (;;) {
    grpc::Status status = call();
    if (status.ok() || !net::is_transient(status.error_code())) return status;
    if (Clock::now() - start + wait > budget) return status;
    spdlog::warn("server {} not answering ({}); retrying in {:.1f} s", options_.endpoint.address, describe(status),
                 std::chrono::duration<double>(wait).count());
    // The reports that end a job are owed to the server even by a stopping worker (the budget
    // bounds them); anything else gives way to a signal.
    if (mode == Retry::until_stopped) {
      if (!pause(wait)) return status;
    } else {
      std::this_thread::sleep_for(wait);
    }
    wait = std::min<std::chrono::milliseconds>(wait * 2, 30s);
  }
}

// Threads for a run of this packing: the worker's --threads, or with --threads auto one per
// kParticlesPerThread blocks up to the cores this process may use.
// The parameters are read only for auto, and a job whose parameters do not parse gets one
// thread here: the engine then reports what is wrong with them, in its own order (the packing's
// download and checksum first).
int Worker::threads_for(const std::string& parameters_json, bool packing_job, const std::string& run) const {
  if (options_.threads > 0) return options_.threads;
  PackingParams packing;
  try {
    packing = packing_job ? packing_params_from_json(parameters_json) : shear_run_params_from_json(parameters_json).packing;
  } catch (const Error&) {
    return 1;
  }
  const int blocks = packing.block_count() * packing.layers;
  const int cores = available_cores();
  const int threads = auto_threads(blocks, cores);
  spdlog::info("run {}: {} blocks, {} core{} -> {} thread{} (--threads auto)", run, blocks, cores, cores == 1 ? "" : "s",
               threads, threads == 1 ? "" : "s");
  return threads;
}

ExitStatus Worker::run() {
  spdlog::info("worker {} polling {} ({}, work dir {})", options_.name, options_.endpoint.address,
               options_.threads > 0 ? fmt::format("{} thread{}", options_.threads, options_.threads == 1 ? "" : "s")
                                    : fmt::format("threads auto: one per {:.0f} blocks, up to {} cores",
                                                  kParticlesPerThread, available_cores()),
               options_.work_dir);
  int empty_leases = 0;
  while (!stop_.load()) {
    v1::LeaseRequest request;
    request.set_worker(options_.name);
    v1::LeaseResponse lease;
    // A server that is down or restarting is waited for, but not for ever.
    const grpc::Status status = with_retries(
        [&] {
          auto ctx = net::make_context(options_.endpoint);
          return stub_->Lease(ctx.get(), request, &lease);
        },
        options_.give_up, Retry::until_stopped);
    if (stop_.load()) break;
    if (!status.ok()) {
      const auto code = status.error_code();
      if (code == grpc::StatusCode::UNAUTHENTICATED || code == grpc::StatusCode::PERMISSION_DENIED) {
        spdlog::error("the server {} refused the worker: {}", options_.endpoint.address, describe(status));
        return exit_unauthenticated;
      }
      if (net::is_transient(code)) {
        spdlog::error("cannot reach the server at {} for {} s ({}); giving up", options_.endpoint.address,
                      options_.give_up.count(), describe(status));
        return exit_unavailable;
      }
      spdlog::error("Lease failed: {}", describe(status));
      return exit_other;
    }
    if (!lease.granted()) {
      // Drained only when nothing is left anywhere: shear runs waiting for a packing that
      // another worker is making will become runnable, so keep polling for them.
      if (options_.until_drained && lease.unfinished() == 0 && ++empty_leases >= 2) {
        spdlog::info("nothing left to run; exiting (--until-drained)");
        return exit_ok;
      }
      if (lease.unfinished() > 0) empty_leases = 0;
      pause(options_.poll);
      continue;
    }
    empty_leases = 0;
    if (process(lease) == Outcome::stopped) break;
  }
  spdlog::info("worker {} stopped", options_.name);
  return exit_ok;
}

Worker::Outcome Worker::process(const v1::LeaseResponse& lease) {
  const v1::Job& job = lease.job();
  const std::string id = short_id(job.run_id());
  spdlog::info("run {}: {} started (seed {}, attempt {})", id, kind_name(job.kind()), job.packing_seed(),
               job.attempt());
  // A quarter of the lease: three heartbeats may be lost before it expires.
  const int lease_seconds = lease.lease_seconds() > 0 ? lease.lease_seconds() : 30;
  const auto interval = std::max<std::chrono::milliseconds>(250ms, std::chrono::milliseconds(lease_seconds * 250));
  JobFiles files(options_.work_dir, job.run_id());
  LeaseKeeper keeper(*stub_, options_.endpoint, lease.lease_id(), job.run_id(), interval);
  const auto stopped_outcome = [&] { return stop_.load() ? Outcome::stopped : Outcome::done; };

  JobOutput output;
  try {
    output = execute(lease, keeper, files.artifact, files.packing, files.checkpoint);
  } catch (const Error& e) {
    if (e.code() == ErrorCode::cancelled) {
      if (keeper.lease_lost()) {
        spdlog::warn("run {}: stopped, the lease was lost; nothing sent", id);
      } else {
        release(lease);
        spdlog::info("run {}: stopped ({}); lease released", id,
                     keeper.cancel_requested() ? "cancelled on the server" : "the worker is stopping");
      }
      return stopped_outcome();
    }
    // The engine is deterministic: invalid parameters, degenerate geometry and a run that blows
    // up fail the same way on every attempt. File and transfer errors may not.
    const bool deterministic = e.code() == ErrorCode::invalid_input || e.code() == ErrorCode::degenerate_geometry ||
                               e.code() == ErrorCode::numerical_blowup;
    fail(lease, keeper, e.what(), !deterministic);
    return stopped_outcome();
  } catch (const std::exception& e) {
    fail(lease, keeper, e.what(), true);
    return stopped_outcome();
  }
  if (keeper.lease_lost()) {
    spdlog::warn("run {}: finished, but the lease was lost meanwhile; result dropped", id);
  } else if (keeper.cancel_requested()) {
    release(lease);
    spdlog::info("run {}: finished, but it was cancelled on the server; lease released", id);
  } else {
    complete(lease, output, keeper);
  }
  return stopped_outcome();
}

JobOutput Worker::execute(const v1::LeaseResponse& lease, LeaseKeeper& keeper, const std::string& artifact_path,
                          const std::string& packing_path, const std::string& checkpoint_path) {
  const v1::Job& job = lease.job();
  switch (job.kind()) {
    case v1::JOB_KIND_PACKING: {
      const ProgressCallback progress = [&](const Progress& p) {
        keeper.report(p);
        return !stop_.load() && !keeper.cancel_requested() && !keeper.lease_lost();
      };
      return run_packing_job(job.parameters_json(), threads_for(job.parameters_json(), true, short_id(job.run_id())),
                             artifact_path, progress);
    }
    case v1::JOB_KIND_SHEAR:
      return execute_shear(lease, keeper, artifact_path, packing_path, checkpoint_path);
    default:
      throw Error(ErrorCode::invalid_input, fmt::format("the server leased a job of unknown kind {}",
                                                        static_cast<int>(job.kind())));
  }
}

// A shear run: from the leased checkpoint when there is one that resumes, else from its packing;
// checkpoints every options_.checkpoint_seconds and on SIGTERM, each uploaded at once.
JobOutput Worker::execute_shear(const v1::LeaseResponse& lease, LeaseKeeper& keeper, const std::string& artifact_path,
                                const std::string& packing_path, const std::string& checkpoint_path) {
  const v1::Job& job = lease.job();
  const std::string id = short_id(job.run_id());
  ShearJob sj;
  sj.parameters_json = job.parameters_json();
  sj.threads = threads_for(job.parameters_json(), false, id);
  sj.output_path = artifact_path;
  std::optional<ShearCheckpoint> from;
  if (job.has_checkpoint()) from = fetch_checkpoint(lease, keeper, checkpoint_path + ".leased", sj.resume_meta);
  if (from) {
    sj.resume = &*from;
    spdlog::info("run {}: resuming from its checkpoint at step {} ({}, δ = {:.4f} m)", id, from->steps, from->phase,
                 from->shear_displacement);
  } else {
    fetch_packing(lease, keeper, packing_path);
    sj.packing_path = packing_path;
  }
  const bool checkpoints = options_.checkpoint_seconds > 0.0;
  std::optional<Checkpointer> keeper_of_checkpoints;
  if (checkpoints)
    keeper_of_checkpoints.emplace(Checkpointer::Options{
        .path = checkpoint_path,
        .every_seconds = options_.checkpoint_seconds,
        .stop = &stop_,
        .prior_wall_time = from ? sj.resume_meta.wall_time : 0.0,
        .after_write = [&](const std::string& path, const ShearCheckpoint&) { upload_checkpoint(lease, keeper, path); },
        .on_error = [&](const std::string& m) { spdlog::warn("run {}: {}", id, m); }});
  // With checkpoints a stopping worker ends the run through the checkpointer (a last
  // checkpoint, uploaded, then Error(cancelled)), not through the progress report.
  sj.control.progress = [&](const Progress& p) {
    keeper.report(p);
    return (checkpoints || !stop_.load()) && !keeper.cancel_requested() && !keeper.lease_lost();
  };
  if (checkpoints) {
    sj.control.checkpoint_due = [&](std::uint64_t steps) { return keeper_of_checkpoints->due(steps); };
    sj.control.checkpoint = [&](const ShearCheckpoint& ck) { keeper_of_checkpoints->write(ck); };
  }
  return run_shear_job(sj);
}

std::optional<ShearCheckpoint> Worker::fetch_checkpoint(const v1::LeaseResponse& lease, LeaseKeeper& keeper,
                                                        const std::string& path, CheckpointMeta& meta) {
  const v1::Job& job = lease.job();
  const std::string id = short_id(job.run_id());
  v1::DownloadCheckpointRequest request;
  request.set_lease_id(lease.lease_id());
  request.set_run_id(job.run_id());
  const grpc::Status status = download_for_lease(keeper, path, "the checkpoint", [&](grpc::ClientContext* ctx) {
    return stub_->DownloadCheckpoint(ctx, request);
  });
  std::string why;
  if (!status.ok()) {
    why = fmt::format("downloading it failed: {}", describe(status));
  } else {
    try {
      ShearCheckpoint ck = read_checkpoint(path, &meta);
      ShearRunParams params = shear_run_params_from_json(job.parameters_json());
      if (const std::string d = run_difference(ck.params, params); !d.empty())
        throw Error(ErrorCode::invalid_input, fmt::format("it is of other parameters ({})", d));
      std::error_code ec;
      fs::remove(path, ec);
      return ck;
    } catch (const Error& e) {
      why = e.what();
    }
  }
  std::error_code ec;
  fs::remove(path, ec);
  spdlog::warn("run {}: its checkpoint at step {} is not resumed ({}); the run starts from the beginning", id,
               job.checkpoint().steps(), why);
  keeper.refuse_checkpoint(why);
  return std::nullopt;
}

void Worker::upload_checkpoint(const v1::LeaseResponse& lease, LeaseKeeper& keeper, const std::string& path) {
  const v1::Job& job = lease.job();
  const std::string id = short_id(job.run_id());
  if (keeper.lease_lost()) return;
  v1::UploadCheckpointRequest message;
  v1::CheckpointHeader& header = *message.mutable_header();
  header.set_lease_id(lease.lease_id());
  header.set_run_id(job.run_id());
  try {
    header.set_size(fs::file_size(path));
    header.set_sha256(sha256_file_hex(path));
  } catch (const std::exception& e) {
    spdlog::warn("run {}: the checkpoint cannot be read for its upload ({}); the run goes on", id, e.what());
    return;
  }
  v1::UploadCheckpointResponse response;
  // One try, bounded: the run goes on whatever happens, and the next checkpoint tries again.
  auto ctx = net::make_context(options_.endpoint, std::chrono::seconds(60));
  auto writer = stub_->UploadCheckpoint(ctx.get(), &response);
  if (writer->Write(message) && send_chunks(*writer, message, path)) writer->WritesDone();
  const grpc::Status status = writer->Finish();
  if (status.ok()) {
    spdlog::info("run {}: checkpoint at step {} uploaded ({} bytes, δ = {:.4f} m)", id, response.checkpoint().steps(),
                 header.size(), response.checkpoint().shear_displacement());
  } else if (lease_gone(status)) {
    keeper.mark_lost();
    spdlog::warn("run {}: the checkpoint was refused, the lease is lost ({}); the run stops", id, describe(status));
  } else {
    spdlog::warn("run {}: the checkpoint could not be uploaded ({}); the run goes on, the next checkpoint tries again",
                 id, describe(status));
  }
}

template <class Open>
grpc::Status Worker::download_for_lease(LeaseKeeper& keeper, const std::string& path, const char* what, Open open) {
  const auto keep_going = [&] { return !stop_.load() && !keeper.cancel_requested() && !keeper.lease_lost(); };
  const grpc::Status status = with_retries(
      [&] {
        auto ctx = net::make_context(options_.endpoint, kStreamDeadline);
        auto reader = open(ctx.get());
        return net::download_to_file(*ctx, *reader, path, keep_going);
      },
      options_.give_up, Retry::until_stopped);
  if (status.ok()) return status;
  if (!keep_going()) throw Error(ErrorCode::cancelled, fmt::format("stopped while downloading {}", what));
  if (status.error_code() == grpc::StatusCode::ABORTED) {
    keeper.mark_lost();
    throw Error(ErrorCode::cancelled, fmt::format("the lease was lost while downloading {}", what));
  }
  return status;
}

void Worker::fetch_packing(const v1::LeaseResponse& lease, LeaseKeeper& keeper, const std::string& path) {
  const v1::Job& job = lease.job();
  if (job.packing_id().empty())
    throw Error(ErrorCode::invalid_input, "the shear run names no packing (packing_id is empty)");
  v1::DownloadPackingRequest request;
  request.set_lease_id(lease.lease_id());
  request.set_packing_id(job.packing_id());
  const grpc::Status status = download_for_lease(keeper, path, "the packing", [&](grpc::ClientContext* ctx) {
    return stub_->DownloadPacking(ctx, request);
  });
  if (status.ok()) return;
  throw Error(ErrorCode::io, fmt::format("downloading packing {}: {}", short_id(job.packing_id()), describe(status)));
}

void Worker::complete(const v1::LeaseResponse& lease, JobOutput& output, LeaseKeeper& keeper) {
  const v1::Job& job = lease.job();
  const std::string id = short_id(job.run_id());
  v1::RunResult& result = output.result;
  result.set_artifact_size(fs::file_size(output.artifact_path));
  result.set_artifact_sha256(sha256_file_hex(output.artifact_path));
  result.set_worker(options_.name);

  // A worker asked to stop keeps trying for kStoppingUploadBudget from the moment it noticed.
  std::optional<Clock::time_point> stop_deadline;
  const auto note_stop = [&] {
    if (!stop_.load() || stop_deadline) return;
    stop_deadline = Clock::now() + kStoppingUploadBudget;
    spdlog::info("run {}: the worker is stopping; it tries to store the result for another {} s", id,
                 std::chrono::duration_cast<std::chrono::seconds>(kStoppingUploadBudget).count());
  };
  const auto upload = [&](v1::CompleteResponse& response) {
    note_stop();
    auto deadline = std::chrono::duration_cast<std::chrono::milliseconds>(kStreamDeadline);
    if (stop_deadline)
      deadline = std::max<std::chrono::milliseconds>(
          1s, std::chrono::duration_cast<std::chrono::milliseconds>(*stop_deadline - Clock::now()));
    auto ctx = net::make_context(options_.endpoint, deadline);
    auto writer = stub_->Complete(ctx.get(), &response);
    v1::CompleteRequest message;
    v1::CompleteHeader& header = *message.mutable_header();
    header.set_lease_id(lease.lease_id());
    header.set_run_id(job.run_id());
    *header.mutable_result() = result;
    if (writer->Write(message) && send_chunks(*writer, message, output.artifact_path)) writer->WritesDone();
    return writer->Finish();
  };
  // The server gone longer than this (and longer than the lease) has let the lease expire.
  const auto unreachable_limit =
      std::max<Clock::duration>(options_.give_up, std::chrono::seconds(std::max(lease.lease_seconds(), 30)));

  std::chrono::milliseconds pause_for = kUploadFirstPause;
  for (int retry = 1;; ++retry) {
    v1::CompleteResponse response;
    const grpc::Status status = upload(response);
    if (status.ok() && response.accepted()) {
      spdlog::info("run {}: {} succeeded in {:.1f} s{}: {}", id, kind_name(job.kind()), result.wall_time(),
                   response.already_stored() ? " (stored by an earlier upload of this lease)" : "",
                   finish_line(job, result));
      return;
    }
    if (status.ok()) {
      spdlog::warn("run {}: the server did not accept the result", id);
      return;
    }
    if (lease_gone(status)) {
      keeper.mark_lost();
      spdlog::warn("run {}: the lease was lost before the result was stored ({}); result dropped", id,
                   describe(status));
      return;
    }
    if (!upload_retryable(status.error_code())) {
      spdlog::error("run {}: the server refused the result ({})", id, describe(status));
      fail(lease, keeper, fmt::format("the server refused the result: {}", describe(status)), true);
      return;
    }
    // The server could not take it now: keep the file and the lease (the keeper goes on
    // heartbeating) and try again, unless the lease ended meanwhile.
    if (keeper.lease_lost()) {
      spdlog::warn("run {}: the lease was lost while the result waited to be stored ({}); result dropped", id,
                   describe(status));
      return;
    }
    if (keeper.cancel_requested()) {
      release(lease);
      spdlog::info("run {}: cancelled on the server while the result waited to be stored; lease released", id);
      return;
    }
    if (keeper.since_contact() > unreachable_limit) {
      spdlog::error("run {}: the server {} has not answered for {:.0f} s, its lease has expired ({}); result dropped",
                    id, options_.endpoint.address, seconds(keeper.since_contact()), describe(status));
      return;
    }
    note_stop();
    std::chrono::milliseconds wait = pause_for;
    if (stop_deadline) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(*stop_deadline - Clock::now());
      if (left <= 0ms) {
        release(lease);
        spdlog::warn("run {}: the worker is stopping and the server could not store the result within {} s ({}); "
                     "lease released, the run will be done again",
                     id, std::chrono::duration_cast<std::chrono::seconds>(kStoppingUploadBudget).count(),
                     describe(status));
        return;
      }
      wait = std::min(wait, left);
    }
    spdlog::warn("run {}: the server could not take the result ({}); keeping it and the lease, upload retry {} in "
                 "{:.1f} s",
                 id, describe(status), retry, seconds(wait));
    // Naps, so that a lost lease, a cancellation or a stop request is seen within 0.1 s. A lease
    // lost meanwhile still gets one more upload: a stored result (the earlier upload committed
    // before the connection dropped, and the heartbeat then found the lease finished) answers
    // already_stored; an expired lease answers ABORTED and the result is dropped.
    const auto until = Clock::now() + wait;
    while (Clock::now() < until && !keeper.lease_lost() && !keeper.cancel_requested()) {
      if (stop_.load() && !stop_deadline) break;  // stopping: try once more now, then within the budget
      std::this_thread::sleep_for(std::min<Clock::duration>(100ms, until - Clock::now()));
    }
    pause_for = std::min<std::chrono::milliseconds>(pause_for * 2, kUploadLongestPause);
  }
}

void Worker::fail(const v1::LeaseResponse& lease, const LeaseKeeper& keeper, const std::string& error,
                  bool retryable) {
  const std::string id = short_id(lease.job().run_id());
  if (keeper.lease_lost()) {
    spdlog::warn("run {}: failed ({}), but the lease was lost meanwhile; nothing sent", id, error);
    return;
  }
  v1::FailRequest request;
  request.set_lease_id(lease.lease_id());
  request.set_run_id(lease.job().run_id());
  // Escaped (valid UTF-8, no control bytes) and clipped to what the server keeps.
  request.set_error(net::clip_utf8(net::printable(error), kMaxErrorBytes));
  request.set_retryable(retryable);
  v1::FailResponse response;
  const grpc::Status status = with_retries(
      [&] {
        auto ctx = net::make_context(options_.endpoint);
        return stub_->Fail(ctx.get(), request, &response);
      },
      std::chrono::seconds(60), Retry::even_when_stopping);
  if (!status.ok()) {
    spdlog::error("run {}: failed ({}), and reporting it failed too ({})", id, error, describe(status));
    return;
  }
  spdlog::error("run {}: failed{}: {} (now {})", id, retryable ? "" : " for good", error,
                v1::RunState_Name(response.state()));
}

void Worker::release(const v1::LeaseResponse& lease) {
  v1::ReleaseRequest request;
  request.set_lease_id(lease.lease_id());
  request.set_run_id(lease.job().run_id());
  v1::ReleaseResponse response;
  // Short: a worker asked to stop should stop; an unreleased lease just expires.
  const grpc::Status status = with_retries(
      [&] {
        auto ctx = net::make_context(options_.endpoint, std::chrono::seconds(5));
        return stub_->Release(ctx.get(), request, &response);
      },
      std::chrono::seconds(10), Retry::even_when_stopping);
  if (!status.ok() && !lease_gone(status))
    spdlog::warn("run {}: releasing the lease failed ({}); it will expire on the server",
                 short_id(lease.job().run_id()), describe(status));
}

}  // namespace rubble::worker
