// rubble-server: the gRPC job-queue service over SQLite (docs/service.md).
#include <arpa/inet.h>
#include <dlfcn.h>
#include <netinet/in.h>
#include <pthread.h>
#include <signal.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cctype>
#include <cerrno>
#include <cstring>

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
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <grpcpp/support/server_interceptor.h>
#include <google/protobuf/stubs/logging.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include "auth.hpp"
#include "rubble/exit_status.hpp"
#include "rubble/read_file.hpp"
#include "rubble/version.hpp"
#include "services.hpp"
#include "rubble/sha256.hpp"
#include "rubble/net/token_file.hpp"
#include "store.hpp"
#include "stream_slots.hpp"

namespace fs = std::filesystem;
using namespace rubble::service;

namespace {

// A setting that cannot work: exit status 2 (systemd does not restart the server for it).
struct SettingsError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

struct ListenAddress {
  std::string host;  // as given ("[::1]" keeps its brackets)
  int port = 0;
  bool loopback = false;
};

// HOST:PORT, checked before anything else happens: gRPC itself would listen on 34463 for
// 127.0.0.1:99999 and on 443 for a bare host.
ListenAddress parse_listen(const std::string& listen) {
  const auto bad = [&](const std::string& why) {
    return SettingsError(fmt::format("--listen = '{:.100}': {}; give HOST:PORT, e.g. 127.0.0.1:50051 (port 0 picks a "
                                     "free port)",
                                     listen, why));
  };
  const auto colon = listen.rfind(':');
  if (colon == std::string::npos) throw bad("no port");
  ListenAddress a;
  a.host = listen.substr(0, colon);
  const std::string port = listen.substr(colon + 1);
  if (a.host.empty()) throw bad("no host (0.0.0.0 for every interface, 127.0.0.1 for this machine only)");
  if (port.empty() || port.size() > 5 || port.find_first_not_of("0123456789") != std::string::npos)
    throw bad(fmt::format("port '{:.20}' is not a number in 0..65535", port));
  a.port = std::stoi(port);
  if (a.port > 65535) throw bad(fmt::format("port {} is outside 0..65535", a.port));
  std::string bare = a.host;
  if (bare.front() == '[') {
    if (bare.back() != ']') throw bad("an IPv6 host goes in brackets, [::1]:50051");
    bare = bare.substr(1, bare.size() - 2);
    in6_addr v6{};
    if (inet_pton(AF_INET6, bare.c_str(), &v6) != 1) throw bad(fmt::format("'{}' is not an IPv6 address", bare));
    a.loopback = IN6_IS_ADDR_LOOPBACK(&v6);
    return a;
  }
  if (bare.find(':') != std::string::npos) throw bad("an IPv6 host goes in brackets, [::1]:50051");
  if (bare.find_first_not_of("0123456789.") == std::string::npos) {
    in_addr v4{};
    if (inet_pton(AF_INET, bare.c_str(), &v4) != 1) throw bad(fmt::format("'{}' is not an IPv4 address", bare));
    a.loopback = (ntohl(v4.s_addr) >> 24) == 127;
    return a;
  }
  for (char ch : bare)
    if (!(std::isalnum(static_cast<unsigned char>(ch)) || ch == '-' || ch == '.'))
      throw bad(fmt::format("'{:.100}' is not a host name", bare));
  a.loopback = bare == "localhost";
  return a;
}

// Why binding `a` fails, asked of the kernel directly (gRPC only says that it could not); ""
// when it can be bound.
std::string bind_problem(const ListenAddress& a, bool* in_use = nullptr) {
  if (in_use) *in_use = false;
  std::string bare = a.host;
  if (!bare.empty() && bare.front() == '[') bare = bare.substr(1, bare.size() - 2);
  if (bare == "localhost") bare = "127.0.0.1";
  sockaddr_storage ss{};
  socklen_t len = 0;
  int family = AF_INET;
  if (inet_pton(AF_INET, bare.c_str(), &reinterpret_cast<sockaddr_in*>(&ss)->sin_addr) == 1) {
    auto* sin = reinterpret_cast<sockaddr_in*>(&ss);
    sin->sin_family = AF_INET;
    sin->sin_port = htons(static_cast<std::uint16_t>(a.port));
    len = sizeof(sockaddr_in);
  } else if (inet_pton(AF_INET6, bare.c_str(), &reinterpret_cast<sockaddr_in6*>(&ss)->sin6_addr) == 1) {
    auto* sin6 = reinterpret_cast<sockaddr_in6*>(&ss);
    sin6->sin6_family = AF_INET6;
    sin6->sin6_port = htons(static_cast<std::uint16_t>(a.port));
    family = AF_INET6;
    len = sizeof(sockaddr_in6);
  } else {
    return "the host name does not resolve to an address of this machine";
  }
  const int fd = ::socket(family, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) return std::strerror(errno);
  // As gRPC does: a port whose old connections linger in TIME_WAIT is free; one that another
  // socket listens on is not (Linux refuses that even with SO_REUSEADDR).
  const int one = 1;
  ::setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
  std::string why;
  if (::bind(fd, reinterpret_cast<sockaddr*>(&ss), len) != 0) {
    if (in_use) *in_use = errno == EADDRINUSE;
    why = errno == EADDRINUSE ? "the address is already in use (another rubble-server, or another program, listens there)"
                              : std::strerror(errno);
  }
  ::close(fd);
  return why;
}

// protobuf logs every unparsable request (invalid UTF-8 ...): at most 10 lines a minute here.
void rate_limited_protobuf_log(google::protobuf::LogLevel level, const char* file, int line, const std::string& message) {
  static std::mutex m;
  static auto window = std::chrono::steady_clock::now();
  static int lines = 0;
  static long dropped = 0;
  std::lock_guard lock(m);
  const auto now = std::chrono::steady_clock::now();
  if (now - window >= std::chrono::minutes(1)) {
    if (dropped > 0) spdlog::warn("protobuf: {} more messages in the last minute were not logged", dropped);
    window = now;
    lines = 0;
    dropped = 0;
  }
  if (++lines > 10) {
    ++dropped;
    return;
  }
  const std::string text = message.size() > 300 ? message.substr(0, 300) + "…" : message;
  if (level >= google::protobuf::LOGLEVEL_ERROR) spdlog::warn("protobuf ({}:{}): {}", file, line, text);
  else spdlog::info("protobuf ({}:{}): {}", file, line, text);
}

// The sync server answers a request it cannot parse (malformed protobuf, invalid UTF-8 in a
// string field) with INTERNAL and no message before any handler runs; every status our
// handlers send has a message, so an empty INTERNAL is that case, and the caller is told so.
class ParseFailureInterceptor final : public grpc::experimental::Interceptor {
 public:
  void Intercept(grpc::experimental::InterceptorBatchMethods* methods) override {
    if (methods->QueryInterceptionHookPoint(grpc::experimental::InterceptionHookPoints::PRE_SEND_STATUS)) {
      const grpc::Status s = methods->GetSendStatus();
      if (s.error_code() == grpc::StatusCode::INTERNAL && s.error_message().empty())
        methods->ModifySendStatus(grpc::Status(
            grpc::StatusCode::INVALID_ARGUMENT,
            "the request could not be parsed as the method's rubble.v1 message (malformed protobuf, or a string "
            "field that is not valid UTF-8); nothing was done"));
    }
    methods->Proceed();
  }
};
class ParseFailureInterceptorFactory final : public grpc::experimental::ServerInterceptorFactoryInterface {
 public:
  grpc::experimental::Interceptor* CreateServerInterceptor(grpc::experimental::ServerRpcInfo*) override {
    return new ParseFailureInterceptor;
  }
};

void write_port_file(const fs::path& path, int port) {
  const fs::path tmp = path.string() + ".tmp";
  {
    std::ofstream out(tmp);
    out << port << "\n";
    if (!out) throw std::runtime_error(fmt::format("cannot write port file {}", tmp.string()));
  }
  fs::rename(tmp, path);
}

// ---- settings ------------------------------------------------------------------------------

// Every flag of rubble-server, with its default.
struct Settings {
  std::string listen = "127.0.0.1:50051";
  std::string data_dir;
  std::string client_token_file, worker_token_file, tls_cert, tls_key, port_file;
  int lease_seconds = 60;
  int max_attempts = 3;
  bool insecure = false, reflection = false;
  StreamLimits stream_limits;
  StreamLimits query_limits{.total = 48, .per_caller = 24, .idle = std::chrono::minutes(10), .what = "queries",
                            .total_flag = "--max-queries", .per_caller_flag = "--max-queries / 2"};
  int stream_idle_seconds = 30;
  Limits limits;
};

void add_flags(CLI::App& app, Settings& s) {
  app.add_option("--listen", s.listen, "address to listen on, HOST:PORT (port 0: pick a free port)")->capture_default_str();
  app.add_option("--data-dir", s.data_dir, "directory of the database (rubble.sqlite3) and artifacts/; created if missing")
      ->required();
  app.add_option("--client-token-file", s.client_token_file, "file holding the bearer token of clients (CampaignService, RunService)");
  app.add_option("--worker-token-file", s.worker_token_file, "file holding the bearer token of workers (WorkerService)");
  app.add_option("--tls-cert", s.tls_cert, "PEM certificate chain: serve TLS (with --tls-key)");
  app.add_option("--tls-key", s.tls_key, "PEM private key of --tls-cert");
  app.add_flag("--insecure", s.insecure,
               "serve on a non-loopback address without TLS or without tokens (refused otherwise)");
  app.add_flag("--reflection", s.reflection,
               "serve gRPC server reflection (unauthenticated; for debugging on loopback; off by default)");
  app.add_option("--lease-seconds", s.lease_seconds, "lease duration; workers heartbeat well within it")
      ->check(CLI::Range(1, 86400))
      ->capture_default_str();
  app.add_option("--max-attempts", s.max_attempts, "attempts per run when a campaign does not say")
      ->check(CLI::Range(1, 20))
      ->capture_default_str();
  app.add_option("--max-streams", s.stream_limits.total,
                 "concurrent streams (WatchCampaign, DownloadArtifact, DownloadPacking, Complete) in total")
      ->check(CLI::Range(1, 400))
      ->capture_default_str();
  app.add_option("--max-streams-per-caller", s.stream_limits.per_caller, "concurrent streams per caller (peer IP address)")
      ->check(CLI::Range(1, 400))
      ->capture_default_str();
  app.add_option("--max-queries", s.query_limits.total,
                 "concurrent client queries (submit, get, list, analysis, cancel, retry) in total; half of it per caller")
      ->check(CLI::Range(2, 400))
      ->capture_default_str();
  app.add_option("--stream-idle-seconds", s.stream_idle_seconds,
                 "a stream that makes no progress (no upload message, a Write not taken) for this long is cancelled")
      ->check(CLI::Range(1, 3600))
      ->capture_default_str();
  app.add_option("--max-run-particle-steps", s.limits.max_run_particle_steps,
                 "ceiling of one run's estimated cost (particles x steps); larger configurations are refused")
      ->check(CLI::Range(1e3, 1e18))
      ->capture_default_str();
  app.add_option("--port-file", s.port_file, "write the bound port to this file once listening");
  app.set_version_flag("--version", std::string("rubble-server ") + rubble::engine_version() + " (" +
                                        rubble::git_revision() + ")");
}

// The settings checked before anything is created or bound: SettingsError for one that cannot
// work. Reads the token files; derives the limits that follow from the flags.
struct Checked {
  ListenAddress address;
  Auth auth;
};
Checked check_settings(Settings& s) {
  Checked c;
  c.address = parse_listen(s.listen);
  if (s.client_token_file.empty() != s.worker_token_file.empty())
    throw SettingsError("--client-token-file and --worker-token-file go together: give both, or neither (auth off)");
  if (s.tls_cert.empty() != s.tls_key.empty()) throw SettingsError("--tls-cert and --tls-key go together");
  if (s.stream_limits.per_caller > s.stream_limits.total)
    throw SettingsError(fmt::format("--max-streams-per-caller = {} is more than --max-streams = {}",
                                    s.stream_limits.per_caller, s.stream_limits.total));
  if (!s.client_token_file.empty()) {
    try {
      const std::string ct = rubble::read_token_file(s.client_token_file);
      const std::string wt = rubble::read_token_file(s.worker_token_file);
      c.auth = Auth(ct, wt);
      if (ct == wt) spdlog::warn("the client and worker tokens are the same: workers can act as clients and vice versa");
    } catch (const rubble::TokenFileError& e) {
      throw SettingsError(e.what());
    }
  }
  if (!c.address.loopback && (s.tls_cert.empty() || !c.auth.enabled())) {
    const std::string missing = s.tls_cert.empty() && !c.auth.enabled()
                                    ? "TLS (--tls-cert/--tls-key) and tokens (--client-token-file/--worker-token-file)"
                                : s.tls_cert.empty() ? "TLS (--tls-cert/--tls-key)"
                                                     : "tokens (--client-token-file/--worker-token-file)";
    if (!s.insecure)
      throw SettingsError(fmt::format("--listen = '{}' is not a loopback address, and it would be served without {}: "
                                      "anyone who reaches it could {}; give them, or --insecure to serve anyway",
                                      s.listen, missing, c.auth.enabled() ? "read the tokens off the wire" : "submit and lease"));
    spdlog::warn("--insecure: serving {} without {}", s.listen, missing);
  }
  if (!c.auth.enabled())
    spdlog::warn("authentication is OFF (no --client-token-file / --worker-token-file): anyone who can reach {} may submit and lease",
                 s.listen);
  s.stream_limits.idle = std::chrono::seconds(s.stream_idle_seconds);
  s.query_limits.per_caller = std::max(1, s.query_limits.total / 2);
  return c;
}

// ---- serving ---------------------------------------------------------------------------------

std::shared_ptr<grpc::ServerCredentials> credentials(const Settings& s, const Auth& auth) {
  if (s.tls_cert.empty()) {
    if (auth.enabled()) spdlog::warn("TLS is off: bearer tokens travel in clear text (give --tls-cert/--tls-key)");
    return grpc::InsecureServerCredentials();
  }
  grpc::SslServerCredentialsOptions opts;
  opts.pem_key_cert_pairs.push_back({rubble::read_file(s.tls_key, "TLS key"), rubble::read_file(s.tls_cert, "TLS certificate")});
  return grpc::SslServerCredentials(opts);
}

// The reflection library registers its plugin when it is loaded, so it is not linked (that would
// serve reflection, unauthenticated, always) but loaded here, on request.
void load_reflection() {
  void* lib = ::dlopen("libgrpc++_reflection.so.1.51", RTLD_NOW | RTLD_GLOBAL);
  if (!lib) lib = ::dlopen("libgrpc++_reflection.so", RTLD_NOW | RTLD_GLOBAL);
  if (!lib) throw std::runtime_error(fmt::format("--reflection: cannot load gRPC's reflection library: {}", ::dlerror()));
  spdlog::warn("--reflection: gRPC server reflection is served without authentication");
}

// The gRPC server with the three services, bound (std::runtime_error naming why it could not be).
std::unique_ptr<grpc::Server> build_server(const Settings& s, const Checked& c, const std::vector<grpc::Service*>& services,
                                           int& port) {
  grpc::EnableDefaultHealthCheckService(true);
  if (s.reflection) load_reflection();
  grpc::ServerBuilder builder;
  builder.AddListeningPort(s.listen, credentials(s, c.auth), &port);
  // One server per port: without this the kernel splits connections between two servers.
  builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
  builder.SetMaxReceiveMessageSize(16 << 20);
  builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
  builder.AddChannelArgument(GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_WITHOUT_DATA_MS, 10000);
  builder.AddChannelArgument(GRPC_ARG_HTTP2_MAX_PING_STRIKES, 0);
  builder.AddChannelArgument(GRPC_ARG_MAX_CONCURRENT_STREAMS, 2 * (s.stream_limits.total + s.query_limits.total) + 64);
  grpc::ResourceQuota quota("rubble-server");
  quota.SetMaxThreads(512);
  builder.SetResourceQuota(quota);
  std::vector<std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>> interceptors;
  interceptors.push_back(std::make_unique<ParseFailureInterceptorFactory>());
  builder.experimental().SetInterceptorCreators(std::move(interceptors));
  for (grpc::Service* service : services) builder.RegisterService(service);
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  if (!server || port == 0) {
    const std::string why = bind_problem(c.address);
    throw std::runtime_error(fmt::format("cannot listen on {}: {}", s.listen, why.empty() ? "gRPC could not bind it" : why));
  }
  return server;
}

// Opens the store, serves until SIGTERM or SIGINT (handled by one thread, sigwait; `signals` are
// blocked in every other thread), requeueing expired leases every second meanwhile.
int serve(const Settings& s, const Checked& c, const sigset_t& signals) {
  StoreOptions so;
  so.data_dir = s.data_dir;
  so.lease_seconds = s.lease_seconds;
  so.default_max_attempts = s.max_attempts;
  Store store(so);

  // Health: "" is the queue (SERVING while the server runs); "rubble.v1.Capacity" turns
  // NOT_SERVING while every stream slot is taken.
  std::atomic<grpc::Server*> live_server{nullptr};
  StreamSlots streams(s.stream_limits, [&](bool saturated) {
    if (grpc::Server* srv = live_server.load()) srv->GetHealthCheckService()->SetServingStatus("rubble.v1.Capacity", !saturated);
  });

  std::atomic<bool> shutting_down{false};
  StreamSlots queries(s.query_limits);
  ServiceContext sc{store, c.auth, shutting_down, streams, queries, s.limits};
  CampaignServiceImpl campaigns(sc);
  RunServiceImpl runs(sc);
  WorkerServiceImpl workers(sc);

  int port = 0;
  std::unique_ptr<grpc::Server> server = build_server(s, c, {&campaigns, &runs, &workers}, port);
  server->GetHealthCheckService()->SetServingStatus(true);
  server->GetHealthCheckService()->SetServingStatus("rubble.v1.Capacity", true);
  live_server = server.get();

  const std::string host = c.address.host;
  if (!s.port_file.empty()) {
    try {
      write_port_file(s.port_file, port);
    } catch (...) {
      server->Shutdown();
      throw;
    }
  }
  std::cout << "rubble-server listening on " << host << ":" << port << std::endl;
  spdlog::info("rubble-server (engine {}, {}) listening on {}:{}, data {}, lease {} s, max attempts {}, TLS {}, auth {}",
               rubble::engine_version(), rubble::git_revision(), host, port, s.data_dir, s.lease_seconds,
               s.max_attempts, s.tls_cert.empty() ? "off" : "on", c.auth.enabled() ? "on" : "off");

  // Expired leases are requeued every second (and at each Lease).
  std::mutex m;
  std::condition_variable cv;
  bool stop = false;
  std::thread sweeper([&] {
    std::unique_lock lock(m);
    int sweeps = 0;  // finished runs' checkpoint files are collected every 30 s
    while (!stop) {
      cv.wait_for(lock, std::chrono::seconds(1));
      if (stop) break;
      lock.unlock();
      try {
        store.sweep_expired();
      } catch (const std::exception& e) {
        spdlog::error("lease sweep failed: {}", e.what());
      }
      try {
        if (++sweeps % 30 == 0) store.collect_checkpoint_files();
      } catch (const std::exception& e) {
        spdlog::error("collecting checkpoint files failed: {}", e.what());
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
  live_server = nullptr;
  {
    std::lock_guard lock(m);
    stop = true;
  }
  cv.notify_all();
  sweeper.join();
  server.reset();
  spdlog::info("rubble-server stopped");
  return 0;
}

}  // namespace

// Exit statuses (rubble/exit_status.hpp): 0 stopped by a signal, 1 it could not serve (a port in
// use, a store that cannot be opened), 2 a setting that cannot work (systemd does not restart it).
int main(int argc, char** argv) {
  CLI::App app{"rubble-server: the gRPC job-queue service of the rubble DEM shear-box simulations"};
  Settings settings;
  add_flags(app, settings);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int code = app.exit(e);
    return code == 0 ? rubble::exit_ok : rubble::exit_invalid_input;
  }

  auto logger = spdlog::stderr_color_mt("rubble-server");
  spdlog::set_default_logger(logger);
  spdlog::set_pattern("%Y-%m-%dT%H:%M:%S.%e %^%l%$ %v");

  Checked checked;
  try {
    checked = check_settings(settings);
  } catch (const SettingsError& e) {
    spdlog::error("{}", e.what());
    return rubble::exit_invalid_input;
  }
  if (checked.address.port != 0) {
    // A port in use is told before the data directory is touched (gRPC would tell after).
    bool in_use = false;
    const std::string why = bind_problem(checked.address, &in_use);
    if (in_use) {
      spdlog::error("cannot listen on {}: {}", settings.listen, why);
      return rubble::exit_other;
    }
  }
  google::protobuf::SetLogHandler(&rate_limited_protobuf_log);

  try {
    // FIPS 180-2's first test vector: identities depend on this hash being right.
    if (rubble::sha256_hex("abc") != "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad")
      throw std::runtime_error("SHA-256 self test failed (miscompiled build?)");
    sigset_t signals;
    sigemptyset(&signals);
    sigaddset(&signals, SIGTERM);
    sigaddset(&signals, SIGINT);
    pthread_sigmask(SIG_BLOCK, &signals, nullptr);
    return serve(settings, checked, signals);
  } catch (const std::exception& e) {
    spdlog::error("{}", e.what());
    return rubble::exit_other;
  }
}
