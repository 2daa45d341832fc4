// rubble-server: the gRPC job-queue service over SQLite (docs/service.md).
#include <pthread.h>
#include <signal.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <mutex>
#include <sstream>
#include <string>
#include <thread>

#include <CLI/CLI.hpp>
#include <fmt/format.h>
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include "auth.hpp"
#include "rubble/version.hpp"
#include "services.hpp"
#include "rubble/sha256.hpp"
#include "store.hpp"

namespace fs = std::filesystem;
using namespace rubble::service;

namespace {

std::string read_file(const fs::path& path, const char* what) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error(fmt::format("cannot read {} {}", what, path.string()));
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

void write_port_file(const fs::path& path, int port) {
  const fs::path tmp = path.string() + ".tmp";
  {
    std::ofstream out(tmp);
    out << port << "\n";
    if (!out) throw std::runtime_error(fmt::format("cannot write port file {}", tmp.string()));
  }
  fs::rename(tmp, path);
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"rubble-server: the gRPC job-queue service of the rubble DEM shear-box simulations"};
  std::string listen = "127.0.0.1:50051";
  std::string data_dir;
  std::string client_token_file, worker_token_file, tls_cert, tls_key, port_file;
  int lease_seconds = 60;
  int max_attempts = 3;
  app.add_option("--listen", listen, "address to listen on, HOST:PORT (port 0: pick a free port)")->capture_default_str();
  app.add_option("--data-dir", data_dir, "directory of the database (rubble.sqlite3) and artifacts/; created if missing")
      ->required();
  app.add_option("--client-token-file", client_token_file, "file holding the bearer token of clients (CampaignService, RunService)");
  app.add_option("--worker-token-file", worker_token_file, "file holding the bearer token of workers (WorkerService)");
  app.add_option("--tls-cert", tls_cert, "PEM certificate chain: serve TLS (with --tls-key)");
  app.add_option("--tls-key", tls_key, "PEM private key of --tls-cert");
  app.add_option("--lease-seconds", lease_seconds, "lease duration; workers heartbeat well within it")
      ->check(CLI::Range(1, 86400))
      ->capture_default_str();
  app.add_option("--max-attempts", max_attempts, "attempts per run when a campaign does not say")
      ->check(CLI::Range(1, 20))
      ->capture_default_str();
  app.add_option("--port-file", port_file, "write the bound port to this file once listening");
  app.set_version_flag("--version", std::string("rubble-server ") + rubble::engine_version() + " (" +
                                        rubble::git_revision() + ")");
  CLI11_PARSE(app, argc, argv);

  auto logger = spdlog::stderr_color_mt("rubble-server");
  spdlog::set_default_logger(logger);
  spdlog::set_pattern("%Y-%m-%dT%H:%M:%S.%e %^%l%$ %v");

  try {
    // FIPS 180-2's first test vector: identities depend on this hash being right.
    if (rubble::sha256_hex("abc") != "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad")
      throw std::runtime_error("SHA-256 self test failed (miscompiled build?)");
    if (client_token_file.empty() != worker_token_file.empty())
      throw std::runtime_error("--client-token-file and --worker-token-file go together: give both, or neither (auth off)");
    if (tls_cert.empty() != tls_key.empty()) throw std::runtime_error("--tls-cert and --tls-key go together");

    Auth auth;
    if (!client_token_file.empty()) {
      const std::string ct = read_token_file(client_token_file);
      const std::string wt = read_token_file(worker_token_file);
      auth = Auth(ct, wt);
      if (ct == wt) spdlog::warn("the client and worker tokens are the same: workers can act as clients and vice versa");
    } else {
      spdlog::warn("authentication is OFF (no --client-token-file / --worker-token-file): anyone who can reach {} may submit and lease",
                   listen);
    }

    // SIGTERM / SIGINT are handled by one thread (sigwait); every other thread blocks them.
    sigset_t signals;
    sigemptyset(&signals);
    sigaddset(&signals, SIGTERM);
    sigaddset(&signals, SIGINT);
    pthread_sigmask(SIG_BLOCK, &signals, nullptr);

    StoreOptions so;
    so.data_dir = data_dir;
    so.lease_seconds = lease_seconds;
    so.default_max_attempts = max_attempts;
    Store store(so);

    std::atomic<bool> shutting_down{false};
    ServiceContext sc{store, auth, shutting_down, Limits{}};
    CampaignServiceImpl campaigns(sc);
    RunServiceImpl runs(sc);
    WorkerServiceImpl workers(sc);

    std::shared_ptr<grpc::ServerCredentials> creds;
    if (!tls_cert.empty()) {
      grpc::SslServerCredentialsOptions opts;
      opts.pem_key_cert_pairs.push_back({read_file(tls_key, "TLS key"), read_file(tls_cert, "TLS certificate")});
      creds = grpc::SslServerCredentials(opts);
    } else {
      creds = grpc::InsecureServerCredentials();
      if (auth.enabled()) spdlog::warn("TLS is off: bearer tokens travel in clear text (give --tls-cert/--tls-key)");
    }

    grpc::EnableDefaultHealthCheckService(true);
    grpc::reflection::InitProtoReflectionServerBuilderPlugin();
    grpc::ServerBuilder builder;
    int port = 0;
    builder.AddListeningPort(listen, creds, &port);
    builder.SetMaxReceiveMessageSize(16 << 20);
    builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
    builder.AddChannelArgument(GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_WITHOUT_DATA_MS, 10000);
    builder.AddChannelArgument(GRPC_ARG_HTTP2_MAX_PING_STRIKES, 0);
    grpc::ResourceQuota quota("rubble-server");
    quota.SetMaxThreads(512);
    builder.SetResourceQuota(quota);
    builder.RegisterService(&campaigns);
    builder.RegisterService(&runs);
    builder.RegisterService(&workers);
    std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
    if (!server || port == 0) throw std::runtime_error(fmt::format("cannot listen on {}", listen));
    server->GetHealthCheckService()->SetServingStatus(true);

    const std::string host = listen.substr(0, listen.rfind(':'));
    if (!port_file.empty()) {
      try {
        write_port_file(port_file, port);
      } catch (...) {
        server->Shutdown();
        throw;
      }
    }
    std::cout << "rubble-server listening on " << host << ":" << port << std::endl;
    spdlog::info("rubble-server (engine {}, {}) listening on {}:{}, data {}, lease {} s, max attempts {}, TLS {}, auth {}",
                 rubble::engine_version(), rubble::git_revision(), host, port, data_dir, lease_seconds, max_attempts,
                 tls_cert.empty() ? "off" : "on", auth.enabled() ? "on" : "off");

    // Expired leases are requeued every second (and at each Lease).
    std::mutex m;
    std::condition_variable cv;
    bool stop = false;
    std::thread sweeper([&] {
      std::unique_lock lock(m);
      while (!stop) {
        cv.wait_for(lock, std::chrono::seconds(1));
        if (stop) break;
        lock.unlock();
        try {
          store.sweep_expired();
        } catch (const std::exception& e) {
          spdlog::error("lease sweep failed: {}", e.what());
        }
        lock.lock();
      }
    });

    std::thread signal_thread([&] {
      int sig = 0;
      sigwait(&signals, &sig);
      spdlog::info("signal {} received: shutting down", sig == SIGTERM ? "SIGTERM" : "SIGINT");
      shutting_down = true;
      server->GetHealthCheckService()->SetServingStatus(false);
      server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(5));
    });

    server->Wait();
    signal_thread.join();
    {
      std::lock_guard lock(m);
      stop = true;
    }
    cv.notify_all();
    sweeper.join();
    server.reset();
    spdlog::info("rubble-server stopped");
    return 0;
  } catch (const std::exception& e) {
    spdlog::error("{}", e.what());
    return 1;
  }
}
