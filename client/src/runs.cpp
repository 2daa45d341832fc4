// rubble runs / fetch / cancel / retry
#include <filesystem>

#include <fmt/format.h>

#include "commands.hpp"
#include "output.hpp"
#include "rubble/error.hpp"

namespace rubble::client {
namespace {

constexpr std::size_t kShortId = 12;

// "running 45%" while shearing, "running (vibration)" while packing: the state column of a table.
std::string state_cell(const v1::Run& r) {
  std::string s = run_state_name(r.state());
  if (r.state() != v1::RUN_STATE_RUNNING) return s;
  const v1::Progress& p = r.progress();
  if (p.phase() == "shearing" && p.max_shear_displacement() > 0.0)
    return fmt::format("{} {:.0f}%", s, 100.0 * p.shear_displacement() / p.max_shear_displacement());
  return p.phase().empty() ? s : fmt::format("{} ({})", s, p.phase());
}

bool has_result(const v1::Run& r) { return r.state() == v1::RUN_STATE_SUCCEEDED; }

// The events before and during shearing: empty for packings and for results stored without
// the split (docs/service.md, schema version 2).
std::string split_cell(const v1::RunResult& x, bool before) {
  if (!(x.has_breakage_events_before_shearing() && x.has_breakage_events_during_shearing())) return {};
  return fmt::format("{}", before ? x.breakage_events_before_shearing() : x.breakage_events_during_shearing());
}

// The latest checkpoint of an unfinished run: "δ 0.0123 m, step 46738".
std::string checkpoint_cell(const v1::Run& r) {
  if (!r.has_checkpoint()) return "-";
  return fmt::format("δ {:.4f} m, step {}", r.checkpoint().shear_displacement(), r.checkpoint().steps());
}

std::vector<std::string> table_row(const v1::Run& r) {
  const v1::WindowStatistics& w = r.result().window();
  const bool shear = r.kind() == v1::JOB_KIND_SHEAR && has_result(r);
  const auto value = [&](double x, const char* f) { return shear ? fmt::format(fmt::runtime(f), x) : std::string("-"); };
  return {r.id().substr(0, kShortId),
          r.kind() == v1::JOB_KIND_PACKING ? "(packing)" : r.configuration(),
          fmt::format("{}", r.packing_seed()),
          state_cell(r),
          fmt::format("{}/{}", r.attempts(), r.max_attempts()),
          value(w.mean_shear_force(), "{:.2f}"),
          value(w.max_shear_force(), "{:.2f}"),
          value(w.mean_shear_resistance(), "{:.0f}"),
          value(w.max_shear_strength(), "{:.0f}"),
          shear ? fmt::format("{}", r.result().breakage_events()) : "-",
          shear && !split_cell(r.result(), true).empty() ? split_cell(r.result(), true) : "-",
          shear && !split_cell(r.result(), false).empty() ? split_cell(r.result(), false) : "-",
          has_result(r) ? fmt::format("{:.1f}", r.result().wall_time()) : "-",
          checkpoint_cell(r),
          r.resumed_steps() > 0 || r.lost_steps() > 0 ? fmt::format("{} / {}", r.resumed_steps(), r.lost_steps()) : "-"};
}

const std::vector<std::string> kCsvHeader = {
    "run_id", "campaign_id", "configuration", "group", "kind", "packing_seed", "packing_id", "state", "attempts",
    "max_attempts", "mean_shear_force", "max_shear_force", "mean_shear_resistance", "max_shear_strength",
    "breakage_events", "breakage_events_before_shearing", "breakage_events_during_shearing", "initial_particles", "final_particles", "porosity", "porosity_consolidated", "dilation",
    "wall_time", "preset", "worker", "error", "checkpoint_steps", "checkpoint_shear_displacement", "resumed_steps",
    "lost_steps"};

std::vector<std::string> csv_row(const v1::Run& r) {
  const v1::RunResult& x = r.result();
  const v1::WindowStatistics& w = x.window();
  return {r.id(), r.campaign_id(), r.configuration(), r.group(), job_kind_name(r.kind()),
          fmt::format("{}", r.packing_seed()), r.packing_id(), run_state_name(r.state()),
          fmt::format("{}", r.attempts()), fmt::format("{}", r.max_attempts()), exact(w.mean_shear_force()),
          exact(w.max_shear_force()), exact(w.mean_shear_resistance()), exact(w.max_shear_strength()),
          fmt::format("{}", x.breakage_events()), split_cell(x, true), split_cell(x, false),
          fmt::format("{}", x.initial_particles()),
          fmt::format("{}", x.final_particles()), exact(x.porosity()), exact(x.porosity_consolidated()),
          exact(x.dilation()), exact(x.wall_time()), x.preset(), x.worker(), r.error(),
          r.has_checkpoint() ? fmt::format("{}", r.checkpoint().steps()) : "",
          r.has_checkpoint() ? exact(r.checkpoint().shear_displacement()) : "", fmt::format("{}", r.resumed_steps()),
          fmt::format("{}", r.lost_steps())};
}

}  // namespace

int runs_command(Session& s, const RunsQuery& q) {
  const Format format = parse_format(q.format);
  if (q.limit < 0) throw Error(ErrorCode::invalid_input, "--limit must be >= 0");
  v1::ListRunsRequest request;
  request.set_campaign_id(q.campaign_id);
  if (!q.state.empty()) request.set_state(parse_run_state(q.state));
  if (!q.kind.empty()) request.set_kind(parse_job_kind(q.kind));
  request.set_configuration(q.configuration);

  std::vector<v1::Run> runs;
  std::int64_t total = 0;
  do {
    const std::int64_t want = q.limit > 0 ? q.limit - static_cast<std::int64_t>(runs.size()) : 1000;
    request.set_page_size(static_cast<std::int32_t>(std::min<std::int64_t>(want, 1000)));
    v1::ListRunsResponse r = s.call(&v1::RunService::Stub::ListRuns, s.runs(), request);
    total = r.total_size();
    for (auto& run : *r.mutable_runs()) runs.push_back(std::move(run));
    request.set_page_token(r.next_page_token());
  } while (!request.page_token().empty() && (q.limit == 0 || static_cast<std::int64_t>(runs.size()) < q.limit));
  if (q.limit > 0 && static_cast<std::int64_t>(runs.size()) > q.limit) runs.resize(static_cast<std::size_t>(q.limit));

  switch (format) {
    case Format::json: {
      std::string out = "[";
      for (std::size_t i = 0; i < runs.size(); ++i) out += (i ? ",\n" : "\n") + to_json(runs[i]);
      fmt::print("{}\n]\n", out);
      break;
    }
    case Format::csv:
      fmt::print("{}", csv_line(kCsvHeader));
      for (const auto& r : runs) fmt::print("{}", csv_line(csv_row(r)));
      break;
    case Format::table: {
      Table t({"run", "configuration", "seed", "state", "attempts", "S̄ (N)", "Sᵐ (N)", "τ̄_R (Pa)", "τ_Rᵐ (Pa)",
               "breakage", "events before", "events during", "wall (s)", "checkpoint", "resumed / lost steps"},
              {false, false, true, false, true, true, true, true, true, true, true, true, true, false, true});
      for (const auto& r : runs) t.add(table_row(r));
      t.print();
      fmt::print(stderr, "{} of {} runs\n", runs.size(), total);
      break;
    }
  }
  return exit_ok;
}

std::string resolve_run_id(Session& s, const std::string& id) {
  if (id.empty()) throw Error(ErrorCode::invalid_input, "the run id is empty");
  v1::GetRunRequest get;
  get.set_id(id);
  v1::Run run;
  auto ctx = s.context();
  const grpc::Status status = s.runs().GetRun(ctx.get(), get, &run);
  if (status.ok()) return run.id();
  if (status.error_code() != grpc::StatusCode::NOT_FOUND) s.raise(status);
  // Not a whole id: perhaps a prefix, as `rubble runs` prints them.
  std::vector<std::string> matches;
  v1::ListRunsRequest list;
  list.set_page_size(1000);
  do {
    const v1::ListRunsResponse r = s.call(&v1::RunService::Stub::ListRuns, s.runs(), list);
    for (const auto& candidate : r.runs())
      if (candidate.id().compare(0, id.size(), id) == 0) matches.push_back(candidate.id());
    list.set_page_token(r.next_page_token());
  } while (!list.page_token().empty());
  if (matches.size() == 1) return matches.front();
  if (matches.empty()) s.raise(status);
  throw Error(ErrorCode::invalid_input, fmt::format("run id {} is ambiguous: {} runs start with it", id, matches.size()));
}

int fetch_command(Session& s, const std::string& run, std::string output, bool force) {
  // The target is looked at before anything is asked of the server, and again (by
  // download_to_file) when the verified download is put in place: renamed over a regular file
  // with --force, linked exclusively without it (a file created meanwhile is not replaced).
  if (!output.empty()) net::check_download_target(output, force);
  const std::string id = resolve_run_id(s, run);
  if (output.empty()) {
    output = id + ".h5";
    net::check_download_target(output, force);
  }
  v1::DownloadArtifactRequest request;
  request.set_run_id(id);
  auto ctx = s.context(std::chrono::minutes(30));
  auto reader = s.runs().DownloadArtifact(ctx.get(), request);
  s.check(net::download_to_file(*ctx, *reader, output, {},
                                force ? net::Placement::replace : net::Placement::exclusive));
  std::error_code ec;
  const auto size = std::filesystem::file_size(output, ec);
  fmt::print("{}: {} bytes, SHA-256 verified\n", printable(output), ec ? 0 : size);
  return exit_ok;
}

int cancel_command(Session& s, const std::string& run, const std::string& campaign_id) {
  if (!run.empty()) {
    v1::CancelRunRequest request;
    request.set_id(resolve_run_id(s, run));
    const v1::Run r = s.call(&v1::RunService::Stub::CancelRun, s.runs(), request);
    fmt::print("run {}: {}\n", printable(r.id()), run_state_name(r.state()));
    return exit_ok;
  }
  v1::CancelCampaignRequest request;
  request.set_id(campaign_id);
  const v1::Campaign c = s.call(&v1::CampaignService::Stub::CancelCampaign, s.campaigns(), request);
  fmt::print("campaign {} \"{}\": {}; shear runs: {} succeeded, {} cancelled, {} still running (they stop at their "
             "next heartbeat)\n",
             printable(c.id()), printable(c.name()), campaign_state_name(c.state()), c.shear_runs().succeeded(),
             c.shear_runs().cancelled(), c.shear_runs().running());
  return exit_ok;
}

int retry_command(Session& s, const std::string& run, const std::string& campaign_id) {
  if (run.empty() == campaign_id.empty())
    throw Error(ErrorCode::invalid_input,
                run.empty() ? "rubble retry: give --run ID or --campaign ID (neither was given)"
                            : "rubble retry: give --run ID or --campaign ID, not both");
  v1::RetryRunsRequest request;
  if (!run.empty())
    request.set_run_id(resolve_run_id(s, run));
  else
    request.set_campaign_id(campaign_id);
  const v1::RetryRunsResponse r = s.call(&v1::RunService::Stub::RetryRuns, s.runs(), request);
  fmt::print("requeued {} runs\n", r.requeued());
  constexpr int kShown = 20;
  const int listed = r.run_ids_size();
  for (int i = 0; i < listed && i < kShown; ++i) fmt::print("  {}\n", printable(r.run_ids(i)));
  const int more = std::max(r.requeued(), listed) - std::min(listed, kShown);
  if (more > 0) fmt::print("  ... and {} more\n", more);
  return exit_ok;
}

}  // namespace rubble::client
