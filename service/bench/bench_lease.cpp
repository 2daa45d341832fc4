// rubble-server-bench: lease -> complete round trips per second against a running rubble-server,
// with trivial jobs (64-byte artifacts), from T client threads. Not a test; run by hand:
//
//   rubble-server --listen 127.0.0.1:50051 --data-dir /tmp/bench &
//   rubble-server-bench --address 127.0.0.1:50051 --jobs 2000 --threads 4
//
// Submits its own campaign (N configurations x 1 seed, sharing one packing), completes the
// packing, then times the shear runs. Prints `bench ...` lines.
#include <atomic>
#include <chrono>
#include <cstdio>
#include <string>
#include <thread>
#include <vector>

#include <CLI/CLI.hpp>
#include <grpcpp/grpcpp.h>

#include "rubble/v1/rubble.grpc.pb.h"
#include "rubble/sha256.hpp"

namespace v1 = rubble::v1;

namespace {

std::string g_client_token, g_worker_token;

void auth(grpc::ClientContext& ctx, const std::string& token) {
  if (!token.empty()) ctx.AddMetadata("authorization", "Bearer " + token);
}

bool lease_and_complete(v1::WorkerService::Stub& stub, v1::JobKind kind, const std::string& worker) {
  v1::LeaseRequest lr;
  lr.set_worker(worker);
  lr.add_kinds(kind);
  v1::LeaseResponse lease;
  {
    grpc::ClientContext ctx;
    auth(ctx, g_worker_token);
    const grpc::Status s = stub.Lease(&ctx, lr, &lease);
    if (!s.ok()) throw std::runtime_error("Lease: " + s.error_message());
  }
  if (!lease.granted()) return false;
  const std::string data(64, 'x');
  grpc::ClientContext ctx;
  auth(ctx, g_worker_token);
  v1::CompleteResponse resp;
  auto writer = stub.Complete(&ctx, &resp);
  v1::CompleteRequest msg;
  auto* h = msg.mutable_header();
  h->set_lease_id(lease.lease_id());
  h->set_run_id(lease.job().run_id());
  h->mutable_result()->set_artifact_size(data.size());
  h->mutable_result()->set_artifact_sha256(rubble::sha256_hex(data));
  writer->Write(msg);
  msg.Clear();
  msg.set_chunk(data);
  writer->Write(msg);
  writer->WritesDone();
  const grpc::Status s = writer->Finish();
  if (!s.ok()) throw std::runtime_error("Complete: " + s.error_message());
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"rubble-server-bench: lease -> complete round trips per second"};
  std::string address = "127.0.0.1:50051";
  int jobs = 2000, threads = 4;
  std::string client_token_file, worker_token_file;
  app.add_option("--address", address);
  app.add_option("--jobs", jobs)->check(CLI::Range(1, 100000));
  app.add_option("--threads", threads)->check(CLI::Range(1, 64));
  app.add_option("--client-token", g_client_token);
  app.add_option("--worker-token", g_worker_token);
  CLI11_PARSE(app, argc, argv);

  try {
    auto channel = grpc::CreateChannel(address, grpc::InsecureChannelCredentials());
    auto campaigns = v1::CampaignService::NewStub(channel);
    auto workers = v1::WorkerService::NewStub(channel);

    // Unique pressures per invocation, so every run is new.
    const double offset = static_cast<double>(std::chrono::system_clock::now().time_since_epoch().count() % 1000000) * 1e-3;
    v1::SubmitCampaignRequest req;
    auto* spec = req.mutable_spec();
    spec->set_name("bench " + std::to_string(offset));
    spec->add_packing_seeds(1);
    for (int i = 0; i < jobs; ++i) {
      auto* c = spec->add_configurations();
      c->set_name("bench/" + std::to_string(i));
      c->mutable_parameters()->mutable_particles()->set_size("large");
      c->mutable_parameters()->mutable_fidelity()->set_preset("smoke");
      c->mutable_parameters()->mutable_loading()->set_pressure(1000.0 + offset + i);
    }
    v1::SubmitCampaignResponse sub;
    {
      grpc::ClientContext ctx;
      auth(ctx, g_client_token);
      const auto t0 = std::chrono::steady_clock::now();
      const grpc::Status s = campaigns->SubmitCampaign(&ctx, req, &sub);
      if (!s.ok()) throw std::runtime_error("SubmitCampaign: " + s.error_message());
      std::printf("bench submit_runs=%d seconds %.3f\n", jobs,
                  std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    }
    while (lease_and_complete(*workers, v1::JOB_KIND_PACKING, "bench")) {
    }
    std::atomic<int> done{0};
    std::vector<std::thread> pool;
    const auto t0 = std::chrono::steady_clock::now();
    for (int t = 0; t < threads; ++t) {
      pool.emplace_back([&, t] {
        auto stub = v1::WorkerService::NewStub(grpc::CreateCustomChannel(
            address, grpc::InsecureChannelCredentials(), [t] {
              grpc::ChannelArguments a;
              a.SetInt("bench-channel", t);  // one connection per thread
              return a;
            }()));
        while (lease_and_complete(*stub, v1::JOB_KIND_SHEAR, "bench" + std::to_string(t))) ++done;
      });
    }
    for (auto& th : pool) th.join();
    const double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    std::printf("bench lease_complete_per_s threads=%d %.0f (%d jobs in %.2f s)\n", threads, done.load() / dt,
                done.load(), dt);
    return done.load() == jobs ? 0 : 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "rubble-server-bench: %s\n", e.what());
    return 1;
  }
}
