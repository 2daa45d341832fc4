// rubble dashboard --listen HOST:PORT: a live campaign page in the browser (docs/client.md,
// "dashboard"). A client-side process: it talks to the rubble-server over gRPC with the client
// token, which stays here; the browser gets HTML, the page's script, the charting library (from
// client/dashboard/node_modules, installed by deploy/setup.sh) and JSON from /api/*.
//
// The page polls /api/campaign/ID every 2 s rather than holding a server-sent event stream: one
// plain GET per refresh carries counts, runs and fits together, keeps this process stateless
// (no thread parked per open tab) and survives a server restart without reconnect logic.
#include <atomic>
#include <csignal>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <sstream>
#include <string>

#include <fmt/format.h>
#include <unistd.h>
#include <google/protobuf/util/json_util.h>
#include <nlohmann/json.hpp>

#include "commands.hpp"
#include "output.hpp"
#include "rubble/error.hpp"
#include "rubble/h5io.hpp"
// Last: <resolv.h>, which httplib.h brings in, defines the macro _res, a parameter name in Eigen.
#include <httplib.h>

namespace fs = std::filesystem;
using nlohmann::json;

namespace rubble::client {
namespace {

httplib::Server* g_server = nullptr;
void stop_on_signal(int) {
  if (g_server != nullptr) g_server->stop();
}

json to_json(const google::protobuf::Message& m) {
  std::string text;
  google::protobuf::util::JsonPrintOptions options;
  options.preserve_proto_field_names = true;
  options.always_print_primitive_fields = true;
  (void)google::protobuf::util::MessageToJsonString(m, &text, options);
  return json::parse(text);
}

// An RPC that failed, as HTTP: NOT_FOUND 404, INVALID_ARGUMENT 400, UNAVAILABLE 503, the rest 502.
struct Failure {
  int http = 502;
  std::string message;
};
Failure failure_of(const grpc::Status& s, const Session& session) {
  Failure f;
  switch (s.error_code()) {
    case grpc::StatusCode::NOT_FOUND: f.http = 404; break;
    case grpc::StatusCode::INVALID_ARGUMENT: f.http = 400; break;
    case grpc::StatusCode::UNAVAILABLE:
    case grpc::StatusCode::DEADLINE_EXCEEDED: f.http = 503; break;
    default: f.http = 502;
  }
  if (f.http == 503)
    f.message = fmt::format("the rubble-server at {} is not reachable ({})", session.endpoint().address,
                            s.error_message());
  else
    f.message = s.error_message();
  return f;
}

void send_json(httplib::Response& res, int status, const json& body) {
  res.status = status;
  res.set_content(body.dump(), "application/json; charset=utf-8");
  res.set_header("Cache-Control", "no-store");
}
void send_failure(httplib::Response& res, const Failure& f) {
  send_json(res, f.http, json{{"error", f.message}, {"status", f.http}});
}

bool read_file(const fs::path& path, std::string& out) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return false;
  std::ostringstream s;
  s << in.rdbuf();
  out = s.str();
  return true;
}

class Dashboard {
 public:
  Dashboard(Session& session, fs::path assets) : session_(session), assets_(std::move(assets)) {}

  void routes(httplib::Server& svr) {
    svr.Get("/", [this](const httplib::Request&, httplib::Response& res) { page(res); });
    svr.Get(R"(/campaign/([^/]+))", [this](const httplib::Request&, httplib::Response& res) { page(res); });
    svr.Get(R"(/assets/(app\.js|style\.css))", [this](const httplib::Request& req, httplib::Response& res) {
      asset(res, assets_ / req.matches[1].str());
    });
    svr.Get("/assets/chart.umd.js", [this](const httplib::Request&, httplib::Response& res) {
      asset(res, assets_ / "node_modules" / "chart.js" / "dist" / "chart.umd.js");
    });
    svr.Get("/api/campaigns", [this](const httplib::Request&, httplib::Response& res) { campaigns(res); });
    svr.Get(R"(/api/campaign/([^/]+))",
            [this](const httplib::Request& req, httplib::Response& res) { campaign(req.matches[1].str(), res); });
    svr.Get(R"(/api/run/([0-9a-f]+)/series)",
            [this](const httplib::Request& req, httplib::Response& res) { series(req.matches[1].str(), res); });
    svr.set_error_handler([](const httplib::Request& req, httplib::Response& res) {
      if (!res.body.empty()) return;
      res.set_content(fmt::format("<!doctype html><meta charset=utf-8><title>rubble dashboard</title>"
                                  "<p>{} {}: nothing here. <a href=\"/\">The campaigns</a>.</p>",
                                  res.status, html_escape(req.path)),
                      "text/html; charset=utf-8");
    });
  }

 private:
  static std::string html_escape(const std::string& s) {
    std::string out;
    for (char c : s) {
      switch (c) {
        case '<': out += "&lt;"; break;
        case '>': out += "&gt;"; break;
        case '&': out += "&amp;"; break;
        case '"': out += "&quot;"; break;
        default: out += c;
      }
    }
    return out;
  }

  // Every page is the same document: the script reads the URL and asks /api for the data.
  void page(httplib::Response& res) { asset(res, assets_ / "index.html"); }

  void asset(httplib::Response& res, const fs::path& path) {
    std::string body;
    if (!read_file(path, body)) {
      res.status = 500;
      res.set_content(fmt::format("the dashboard's file {} is missing: run deploy/setup.sh (it installs the "
                                  "charting library with npm) or pass --assets",
                                  path.string()),
                      "text/plain; charset=utf-8");
      return;
    }
    const std::string ext = path.extension().string();
    const char* type = ext == ".html" ? "text/html; charset=utf-8"
                       : ext == ".css" ? "text/css; charset=utf-8"
                                       : "application/javascript; charset=utf-8";
    res.set_content(body, type);
  }

  void campaigns(httplib::Response& res) {
    json list = json::array();
    v1::ListCampaignsRequest request;
    request.set_page_size(1000);
    while (true) {
      v1::ListCampaignsResponse r;
      auto ctx = session_.context(std::chrono::seconds(10));
      const grpc::Status s = session_.campaigns().ListCampaigns(ctx.get(), request, &r);
      if (!s.ok()) return send_failure(res, failure_of(s, session_));
      for (const auto& c : r.campaigns()) list.push_back(to_json(c));
      if (r.next_page_token().empty()) break;
      request.set_page_token(r.next_page_token());
    }
    send_json(res, 200, json{{"server", session_.endpoint().address}, {"campaigns", list}});
  }

  void campaign(const std::string& id, httplib::Response& res) {
    // Progress with the server's throughput and ETA: the first message of the watch stream.
    v1::WatchCampaignRequest watch;
    watch.set_id(id);
    watch.set_interval_ms(100);
    v1::CampaignProgress progress;
    {
      auto ctx = session_.context(std::chrono::seconds(10));
      auto reader = session_.campaigns().WatchCampaign(ctx.get(), watch);
      if (!reader->Read(&progress)) return send_failure(res, failure_of(reader->Finish(), session_));
      ctx->TryCancel();  // one message is all this page needs
      (void)reader->Finish();
    }
    json runs = json::array();
    v1::ListRunsRequest request;
    request.set_campaign_id(id);
    request.set_page_size(1000);
    while (true) {
      v1::ListRunsResponse r;
      auto ctx = session_.context(std::chrono::seconds(10));
      const grpc::Status s = session_.runs().ListRuns(ctx.get(), request, &r);
      if (!s.ok()) return send_failure(res, failure_of(s, session_));
      for (const auto& run : r.runs()) runs.push_back(to_json(run));
      if (r.next_page_token().empty()) break;
      request.set_page_token(r.next_page_token());
    }
    json body{{"campaign", to_json(progress.campaign())},
              {"runs_per_hour", progress.runs_per_hour()},
              {"eta_seconds", progress.eta_seconds()},
              {"runs", runs},
              {"analysis", nullptr}};
    v1::GetAnalysisRequest ar;
    ar.set_id(id);
    v1::CampaignAnalysis analysis;
    auto ctx = session_.context(std::chrono::seconds(30));
    const grpc::Status s = session_.campaigns().GetAnalysis(ctx.get(), ar, &analysis);
    if (s.ok()) body["analysis"] = to_json(analysis);
    else body["analysis_error"] = s.error_message();
    send_json(res, 200, body);
  }

  // A run's δ-sampled record: fetched once (verified like `rubble fetch`), kept in memory.
  void series(const std::string& run, httplib::Response& res) {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (const auto it = series_.find(run); it != series_.end()) return send_json(res, 200, it->second);
    }
    const fs::path dir = fs::temp_directory_path() / fmt::format("rubble-dashboard-{}", ::getpid());
    fs::create_directories(dir);
    const fs::path h5 = dir / (run + ".h5");
    v1::DownloadArtifactRequest request;
    request.set_run_id(run);
    auto ctx = session_.context(std::chrono::minutes(5));
    auto reader = session_.runs().DownloadArtifact(ctx.get(), request);
    grpc::Status s;
    try {
      s = net::download_to_file(*ctx, *reader, h5.string());
    } catch (const Error& e) {
      return send_json(res, 500, json{{"error", e.what()}, {"status", 500}});
    }
    if (!s.ok()) return send_failure(res, failure_of(s, session_));
    json body;
    try {
      const RunSeries stored = read_run_series(h5.string());
      body = json{{"run", run},
                  {"shear_displacement", stored.series.shear_displacement},
                  {"shear_force", stored.series.shear_force},
                  {"breakage_count", stored.series.breakage_count},
                  {"breakage_events_before_shearing", stored.breakage_events_before_shearing}};
    } catch (const Error& e) {
      fs::remove(h5);
      return send_json(res, 500, json{{"error", e.what()}, {"status", 500}});
    }
    fs::remove(h5);
    std::lock_guard<std::mutex> lock(mutex_);
    series_[run] = body;
    send_json(res, 200, body);
  }

  Session& session_;
  fs::path assets_;
  std::mutex mutex_;
  std::map<std::string, json> series_;
};

}  // namespace

int dashboard_command(Session& session, const std::string& listen, const std::string& assets,
                      const std::string& port_file) {
  const auto colon = listen.rfind(':');
  int port = -1;
  if (colon != std::string::npos) {
    try {
      port = std::stoi(listen.substr(colon + 1));
    } catch (const std::exception&) {
      port = -1;
    }
  }
  if (colon == std::string::npos || colon == 0 || port < 0 || port > 65535)
    throw Error(ErrorCode::invalid_input, fmt::format("--listen {} is not HOST:PORT (port 0: any free port)", listen));
  const std::string host = listen.substr(0, colon);
  if (!fs::exists(fs::path(assets) / "index.html"))
    throw Error(ErrorCode::io, fmt::format("--assets {}: no index.html there", assets));
  if (!fs::exists(fs::path(assets) / "node_modules" / "chart.js" / "dist" / "chart.umd.js"))
    throw Error(ErrorCode::io, fmt::format("--assets {}: the charting library (chart.js) is not installed there: "
                                           "run deploy/setup.sh, which runs npm ci in client/dashboard",
                                           assets));
  httplib::Server svr;
  Dashboard dashboard(session, assets);
  dashboard.routes(svr);
  const int bound = port == 0 ? svr.bind_to_any_port(host) : (svr.bind_to_port(host, port) ? port : -1);
  if (bound < 0) throw Error(ErrorCode::io, fmt::format("cannot listen on {}", listen));
  if (!port_file.empty()) {
    const std::string temporary = port_file + ".tmp";
    std::ofstream(temporary) << bound << "\n";
    fs::rename(temporary, port_file);
  }
  fmt::print(stderr, "rubble dashboard: http://{}:{}/ (campaigns of {}); Ctrl-C stops it\n", host, bound,
             session.endpoint().address);
  g_server = &svr;
  std::signal(SIGINT, stop_on_signal);
  std::signal(SIGTERM, stop_on_signal);
  svr.listen_after_bind();
  g_server = nullptr;
  return exit_ok;
}

}  // namespace rubble::client
