#include "lease_keeper.hpp"

#include <spdlog/spdlog.h>

#include "rubble/net/printable.hpp"

namespace {
std::string short_id(const std::string& id) { return id.substr(0, 12); }
}  // namespace

namespace rubble::worker {

LeaseKeeper::LeaseKeeper(v1::WorkerService::Stub& stub, const net::Endpoint& endpoint, std::string lease_id,
                         std::string run_id, std::chrono::milliseconds interval)
    : stub_(stub),
      endpoint_(endpoint),
      lease_id_(std::move(lease_id)),
      run_id_(std::move(run_id)),
      interval_(interval),
      thread_([this] { loop(); }) {}

LeaseKeeper::~LeaseKeeper() {
  {
    std::lock_guard lock(mutex_);
    stopping_ = true;
  }
  wake_.notify_all();
  thread_.join();
}

void LeaseKeeper::report(const Progress& p) {
  std::lock_guard lock(mutex_);
  latest_.set_phase(p.phase);
  latest_.set_shear_displacement(p.shear_displacement);
  latest_.set_max_shear_displacement(p.max_shear_displacement);
  latest_.set_steps(p.steps);
  latest_.set_particles(p.particles);
  latest_.set_breakage_events(p.breakage_events);
  latest_.set_porosity(p.porosity);
}

void LeaseKeeper::loop() {
  std::unique_lock lock(mutex_);
  while (!stopping_) {
    if (wake_.wait_for(lock, interval_, [this] { return stopping_; })) break;
    lock.unlock();
    send_heartbeat();
    lock.lock();
    // Once the lease is gone there is nothing left to keep alive.
    if (lease_lost_.load()) break;
  }
}

void LeaseKeeper::send_heartbeat() {
  v1::HeartbeatRequest request;
  request.set_lease_id(lease_id_);
  request.set_run_id(run_id_);
  {
    std::lock_guard lock(mutex_);
    *request.mutable_progress() = latest_;
    if (!checkpoint_refused_.empty()) request.set_checkpoint_refused(net::clip_utf8(net::printable(checkpoint_refused_), 4000));
  }
  v1::HeartbeatResponse response;
  // A heartbeat older than the interval is useless; do not let one hang past the next.
  auto ctx = net::make_context(endpoint_, std::max(interval_, std::chrono::milliseconds(1000)));
  const grpc::Status status = stub_.Heartbeat(ctx.get(), request, &response);
  if (status.ok()) {
    last_contact_.store(std::chrono::steady_clock::now().time_since_epoch().count());
    if (!request.checkpoint_refused().empty()) {
      std::lock_guard lock(mutex_);
      checkpoint_refused_.clear();
    }
    if (response.cancel_requested() && !cancel_requested_.exchange(true))
      spdlog::info("run {}: the server asked to cancel it", short_id(run_id_));
    return;
  }
  if (status.error_code() == grpc::StatusCode::ABORTED || status.error_code() == grpc::StatusCode::NOT_FOUND) {
    spdlog::warn("run {}: lease lost ({}: {}); the result will be dropped", short_id(run_id_),
                 net::status_name(status.error_code()), net::printable(status.error_message()));
    lease_lost_.store(true);
    return;
  }
  spdlog::warn("run {}: heartbeat failed ({}: {}); the run continues", short_id(run_id_),
               net::status_name(status.error_code()), net::printable(status.error_message()));
}

}  // namespace rubble::worker
