// rubble-worker: leases runs from a rubble-server, runs the engine, sends the results back.
//
//   rubble-worker [--server HOST:PORT] [--token-file F] [--tls-ca F] [--threads N|auto]
//                 [--until-drained] [--poll-seconds S] [--work-dir DIR] [--name NAME]
//                 [--checkpoint-minutes M]
//
// SIGTERM / SIGINT stop the running job, give its lease back (the run is requeued at once,
// without counting an attempt) and exit 0; a shear run first writes and uploads a checkpoint,
// which the next worker resumes from. Checkpoints also go up every M minutes of wall time
// (default 10; 0: no checkpoints at all). Exit statuses: docs/client.md.
#include <charconv>
#include <atomic>
#include <csignal>
#include <cstdlib>
#include <filesystem>
#include <optional>
#include <string>

#include <unistd.h>

#include <CLI/CLI.hpp>
#include <fmt/format.h>
#include <spdlog/sinks/stdout_sinks.h>
#include <spdlog/spdlog.h>

#include "rubble/error.hpp"
#include "rubble/net/printable.hpp"
#include "rubble/h5io.hpp"
#include "worker.hpp"

namespace {

constexpr std::size_t kMaxNameBytes = 200;  // what the server accepts (LeaseRequest.worker)

std::atomic<bool> g_stop{false};
static_assert(std::atomic<bool>::is_always_lock_free, "set from a signal handler");
extern "C" void on_signal(int) { g_stop.store(true); }

// A fresh directory under /tmp, removed again when the worker exits.
class TempDir {
 public:
  TempDir() {
    std::string pattern = (std::filesystem::temp_directory_path() / "rubble-worker-XXXXXX").string();
    if (mkdtemp(pattern.data()) == nullptr)
      throw rubble::Error(rubble::ErrorCode::io, "cannot create a work directory under /tmp");
    path_ = pattern;
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

void setup_logging() {
  auto logger = spdlog::stderr_logger_mt("rubble-worker");
  logger->set_pattern("%Y-%m-%d %H:%M:%S.%e rubble-worker %l: %v");
  spdlog::set_default_logger(logger);
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"rubble-worker: run shear-box jobs leased from a rubble-server (see docs/client.md)"};
  std::string server = "127.0.0.1:50051", token_file, tls_ca, work_dir, name;
  std::string threads = "1";
  double poll_seconds = 2.0, give_up_seconds = 300.0, checkpoint_minutes = 10.0;
  bool until_drained = false;
  app.add_option("--server", server, "server address HOST:PORT")->envname("RUBBLE_SERVER")->capture_default_str();
  app.add_option("--token-file", token_file, "file holding the worker token (sent as a bearer token)")
      ->envname("RUBBLE_WORKER_TOKEN_FILE");
  app.add_option("--tls-ca", tls_ca, "PEM root certificates: connect with TLS, verifying the server against them")
      ->envname("RUBBLE_TLS_CA");
  app.add_option("--threads", threads,
                 "engine threads per run, 1 to 256, or auto: one per 700 blocks of the run, up to the cores this "
                 "process may use (results do not depend on it)")
      ->capture_default_str();
  app.add_flag("--until-drained", until_drained, "exit once the queue is drained: nothing to lease and nothing left unfinished, twice in a row");
  app.add_option("--poll-seconds", poll_seconds, "pause between Lease calls when nothing is runnable")
      ->check(CLI::Range(0.05, 3600.0))
      ->capture_default_str();
  app.add_option("--give-up-seconds", give_up_seconds, "exit (status 5) after the server has been unreachable this long")
      ->check(CLI::Range(1.0, 1e6))
      ->capture_default_str();
  app.add_option("--checkpoint-minutes", checkpoint_minutes,
                 "wall time between the checkpoints of a shear run, uploaded to the server (0: none, not even on SIGTERM)")
      ->check(CLI::Range(0.0, 1e6))
      ->capture_default_str();
  app.add_option("--work-dir", work_dir, "directory for temporary files (default: a new one under /tmp)");
  app.add_option("--name", name, "worker name in logs and results (default: HOST:PID)");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int status = app.exit(e);
    return status == 0 ? 0 : rubble::exit_invalid_input;
  }

  setup_logging();
  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);
  try {
    rubble::worker::Options options;
    options.endpoint = rubble::net::make_endpoint(server, token_file, tls_ca);
    options.name = name.empty() ? fmt::format("{}:{}", rubble::host_name(), getpid()) : name;
    // The name goes with every lease and result and into the server's log: checked here, so
    // that a bad one stops the worker at once rather than every Lease being refused.
    if (options.name.empty() || options.name.size() > kMaxNameBytes ||
        rubble::net::printable(options.name) != options.name)
      throw rubble::Error(rubble::ErrorCode::invalid_input,
                          fmt::format("--name {}: a worker name is 1 to {} bytes of printable UTF-8 without control "
                                      "characters (this one is {} bytes{})",
                                      rubble::net::clip_utf8(rubble::net::printable(options.name), 80), kMaxNameBytes,
                                      options.name.size(),
                                      rubble::net::printable(options.name) != options.name
                                          ? ", with control characters or bytes that are not UTF-8"
                                          : ""));
    if (threads == "auto") {
      options.threads = 0;
    } else {
      int n = 0;
      const auto [end, ec] = std::from_chars(threads.data(), threads.data() + threads.size(), n);
      if (ec != std::errc() || end != threads.data() + threads.size() || n < 1 || n > 256)
        throw rubble::Error(rubble::ErrorCode::invalid_input,
                            fmt::format("--threads {}: threads per run are a whole number from 1 to 256, or auto",
                                        rubble::net::clip_utf8(rubble::net::printable(threads), 40)),
                            rubble::ErrorSubject{"--threads", threads, "threads"});
      options.threads = n;
    }
    options.until_drained = until_drained;
    options.checkpoint_seconds = checkpoint_minutes * 60.0;
    options.poll = std::chrono::milliseconds(static_cast<long>(poll_seconds * 1000.0));
    options.give_up = std::chrono::seconds(static_cast<long>(give_up_seconds));
    std::optional<TempDir> temp;
    if (work_dir.empty()) {
      temp.emplace();
      options.work_dir = temp->path();
    } else {
      std::filesystem::create_directories(work_dir);
      options.work_dir = work_dir;
    }
    rubble::worker::Worker worker(std::move(options), g_stop);
    return worker.run();
  } catch (const rubble::Error& e) {
    spdlog::error("{}: {}", rubble::to_string(e.code()), e.what());
    return e.code() == rubble::ErrorCode::invalid_input ? rubble::exit_invalid_input
                                                        : rubble::exit_other;
  } catch (const std::exception& e) {
    spdlog::error("{}", e.what());
    return rubble::exit_other;
  }
}
