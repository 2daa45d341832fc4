// rubble status [CAMPAIGN] [--watch]
#include <algorithm>
#include <chrono>
#include <optional>
#include <thread>

#include <unistd.h>

#include <fmt/format.h>

#include "commands.hpp"
#include "estimate.hpp"
#include "output.hpp"

namespace rubble::client {
namespace {

using Clock = std::chrono::steady_clock;

bool finished(const v1::Campaign& c) {
  return c.state() == v1::CAMPAIGN_STATE_DONE || c.state() == v1::CAMPAIGN_STATE_CANCELLED;
}

std::int64_t ended(const v1::RunCounts& n) { return n.succeeded() + n.failed() + n.cancelled(); }

std::string rate_line(const v1::CampaignProgress& p) {
  if (p.runs_per_hour() <= 0.0) return "throughput not measured yet";
  const std::string eta = p.eta_seconds() < 0.0 ? "unknown" : format_duration(p.eta_seconds());
  return fmt::format("{:.1f} runs/h, ETA {}", p.runs_per_hour(), eta);
}

void print_campaign(const v1::Campaign& c, const std::optional<v1::CampaignProgress>& progress) {
  fmt::print("campaign {} \"{}\": {}, priority {}\n", printable(c.id()), printable(c.name()),
             campaign_state_name(c.state()), c.priority());
  fmt::print("  {} configurations x {} packing seeds; created {}, finished {}\n", c.configuration_count(),
             c.packing_seed_count(), format_time(c.created()), format_time(c.finished()));
  Table t({"", "waiting", "queued", "running", "succeeded", "failed", "cancelled", "total"},
          {false, true, true, true, true, true, true, true});
  const auto row = [&](const char* label, const v1::RunCounts& n) {
    t.add({label, fmt::format("{}", n.waiting()), fmt::format("{}", n.queued()), fmt::format("{}", n.running()),
           fmt::format("{}", n.succeeded()), fmt::format("{}", n.failed()), fmt::format("{}", n.cancelled()),
           fmt::format("{}", n.total())});
  };
  row("shear runs", c.shear_runs());
  row("packings", c.packings());
  t.print();
  // Checkpoints (docs/service.md, "Checkpoints"): what interruptions cost.
  fmt::print("  work lost to interruptions: {} steps computed twice; {} steps resumed from checkpoints\n",
             c.lost_steps(), c.resumed_steps());
  if (progress) fmt::print("  {}\n", rate_line(*progress));
}

// The server's throughput figures come with WatchCampaign only: take its first update.
std::optional<v1::CampaignProgress> first_progress(Session& s, const std::string& id) {
  v1::WatchCampaignRequest request;
  request.set_id(id);
  auto ctx = s.context(std::chrono::seconds(10));
  auto reader = s.campaigns().WatchCampaign(ctx.get(), request);
  v1::CampaignProgress p;
  const bool got = reader->Read(&p);
  ctx->TryCancel();
  reader->Finish();
  if (!got) return std::nullopt;
  return p;
}

int list_campaigns(Session& s) {
  Table t({"campaign", "name", "state", "shear runs", "failed", "packings", "created"},
          {false, false, false, true, true, true, false});
  v1::ListCampaignsRequest request;
  request.set_page_size(1000);
  do {
    const v1::ListCampaignsResponse r = s.call(&v1::CampaignService::Stub::ListCampaigns, s.campaigns(), request);
    for (const v1::Campaign& c : r.campaigns())
      t.add({c.id(), c.name(), campaign_state_name(c.state()),
             fmt::format("{}/{}", c.shear_runs().succeeded(), c.shear_runs().total()),
             fmt::format("{}", c.shear_runs().failed() + c.packings().failed()),
             fmt::format("{}/{}", c.packings().succeeded(), c.packings().total()), format_time(c.created())});
    request.set_page_token(r.next_page_token());
  } while (!request.page_token().empty());
  if (t.empty()) {
    fmt::print("no campaigns\n");
    return exit_ok;
  }
  t.print();
  return exit_ok;
}

// One line of live progress: a bar over all runs (packings included), then the counts.
std::string progress_line(const v1::CampaignProgress& p, bool bar) {
  const v1::Campaign& c = p.campaign();
  const std::int64_t total = c.shear_runs().total() + c.packings().total();
  const std::int64_t done = ended(c.shear_runs()) + ended(c.packings());
  std::string line;
  if (bar) {
    constexpr int width = 24;
    const int filled = total > 0 ? static_cast<int>(width * done / total) : 0;
    line = fmt::format("[{}{}] ", std::string(static_cast<std::size_t>(filled), '#'),
                       std::string(static_cast<std::size_t>(width - filled), '.'));
  }
  line += fmt::format("shear runs {}/{}, packings {}/{}, running {}, failed {}; {}", ended(c.shear_runs()),
                      c.shear_runs().total(), ended(c.packings()), c.packings().total(),
                      c.shear_runs().running() + c.packings().running(), c.shear_runs().failed() + c.packings().failed(),
                      rate_line(p));
  return printable(line);
}

// Follows the campaign until it is done: redraws one line on a terminal, prints a line per
// change otherwise. A broken stream is reopened for up to a minute.
int watch_campaign(Session& s, const std::string& id) {
  const bool tty = isatty(STDOUT_FILENO) != 0;
  v1::WatchCampaignRequest request;
  request.set_id(id);
  request.set_interval_ms(1000);
  std::optional<v1::CampaignProgress> last;
  std::string last_line;
  auto failing_since = Clock::time_point{};
  for (;;) {
    auto ctx = s.context(std::chrono::milliseconds(0));
    auto reader = s.campaigns().WatchCampaign(ctx.get(), request);
    v1::CampaignProgress p;
    while (reader->Read(&p)) {
      failing_since = {};
      last = p;
      const std::string line = progress_line(p, tty);
      if (tty) {
        fmt::print("\r\033[K{}", line);
        std::fflush(stdout);
      } else if (line != last_line) {
        fmt::print("{}\n", line);
        std::fflush(stdout);
      }
      last_line = line;
      if (finished(p.campaign())) break;
    }
    if (last && finished(last->campaign())) {
      ctx->TryCancel();
      reader->Finish();
      break;
    }
    const grpc::Status status = reader->Finish();
    if (!status.ok() && exit_status_of(status.error_code()) != exit_unavailable) s.raise(status);
    // The stream ended early (server restart, or it ends streams on its own): look again.
    const auto now = Clock::now();
    if (failing_since == Clock::time_point{}) failing_since = now;
    if (now - failing_since > std::chrono::minutes(1))
      s.raise(status.ok() ? grpc::Status(grpc::StatusCode::UNAVAILABLE, "the progress stream keeps ending") : status);
    std::this_thread::sleep_for(std::chrono::seconds(1));
  }
  if (tty) fmt::print("\n");
  print_campaign(last->campaign(), last);
  return exit_ok;
}

}  // namespace

// The cost model's view of what is left (estimate.cpp): every run not ended, priced from its
// parameters, a running one by the share of δ_max still to shear.
void print_model_line(Session& s, const std::string& campaign_id, const std::string& calibration) {
  try {
    const CostCalibration cal = load_calibration(calibration);
    v1::ListRunsRequest request;
    request.set_campaign_id(campaign_id);
    request.set_page_size(1000);
    double remaining = 0.0, longest = 0.0;
    std::int64_t open = 0, running = 0;
    do {
      const v1::ListRunsResponse r = s.call(&v1::RunService::Stub::ListRuns, s.runs(), request);
      for (const v1::Run& run : r.runs()) {
        const v1::RunState st = run.state();
        if (st != v1::RUN_STATE_WAITING && st != v1::RUN_STATE_QUEUED && st != v1::RUN_STATE_RUNNING) continue;
        const double left = run_cost_seconds(run, cal) * remaining_fraction(run);
        remaining += left;
        longest = std::max(longest, left);
        ++open;
        if (st == v1::RUN_STATE_RUNNING) ++running;
      }
      request.set_page_token(r.next_page_token());
    } while (!request.page_token().empty());
    if (open == 0) {
      fmt::print("  cost model: nothing left to run\n");
      return;
    }
    const std::string eta =
        running > 0 ? format_duration(std::max(remaining / static_cast<double>(running), longest)) : "unknown";
    fmt::print("  cost model: {:.4g} core-hours remaining in {} runs not ended; ETA {} at the {} run{} running now "
               "(longest remaining run {})\n",
               remaining / 3600.0, open, eta, running, running == 1 ? "" : "s", format_duration(longest));
    fmt::print("  cost model rates: {}\n", printable(describe(cal)));
  } catch (const Error& e) {
    fmt::print("  cost model: unavailable: {}\n", printable(e.what()));
  }
}

int status_command(Session& s, const std::string& campaign_id, bool watch, const std::string& calibration) {
  if (campaign_id.empty()) return list_campaigns(s);
  if (watch) return watch_campaign(s, campaign_id);
  v1::GetCampaignRequest request;
  request.set_id(campaign_id);
  const v1::Campaign c = s.call(&v1::CampaignService::Stub::GetCampaign, s.campaigns(), request);
  print_campaign(c, first_progress(s, campaign_id));
  print_model_line(s, campaign_id, calibration);
  return exit_ok;
}

}  // namespace rubble::client
