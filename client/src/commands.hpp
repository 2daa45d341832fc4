#pragma once
// The subcommands of `rubble` (docs/client.md). Each returns the process's exit status, throws
// RpcError for a failed call and rubble::Error for bad input; main() reports both.
#include <cstdint>
#include <string>

#include "session.hpp"

#ifndef RUBBLE_REPORT_PYTHON_DEFAULT
#define RUBBLE_REPORT_PYTHON_DEFAULT "/usr/bin/python3"
#endif

namespace rubble::client {

// Expands and checks the campaign file; --dry-run prints the expansion without a server.
int submit_command(Session* session, const std::string& file, bool dry_run, bool list);
// The predicted cost of FILE's campaign per set, class and in total, and its wall time on
// `workers` workers (rubble submit --dry-run --estimate; estimate.cpp).
int estimate_command(const std::string& file, const std::string& calibration, int workers);
// The expanded campaign of FILE as protobuf JSON on stdout (rubble submit --dry-run --spec-json).
int submit_spec_json(const std::string& file);
// rubble dashboard --listen HOST:PORT: the live campaign pages (dashboard.cpp).
int dashboard_command(Session& session, const std::string& listen, const std::string& assets,
                      const std::string& port_file);

// One campaign's counts, throughput and ETA, optionally followed live; all campaigns without an id.
// The remaining core-hours and an ETA from the cost model (estimate.cpp), priced with the
// calibration at `calibration` (or the default one).
int status_command(Session& session, const std::string& campaign_id, bool watch, const std::string& calibration);

struct RunsQuery {
  std::string campaign_id, state, kind, configuration, format = "table";
  std::int64_t limit = 0;  // 0: all
};
int runs_command(Session& session, const RunsQuery& query);

// Refuses an existing output unless `force`, and anything but a regular file even then.
int fetch_command(Session& session, const std::string& run, std::string output, bool force);
int cancel_command(Session& session, const std::string& run, const std::string& campaign_id);
// Requeues a FAILED or CANCELLED run, or every such run of a campaign (exactly one of the two).
int retry_command(Session& session, const std::string& run, const std::string& campaign_id);
int analysis_command(Session& session, const std::string& campaign_id, const std::string& format,
                     const std::string& part);

// Figures (PNG, SVG) and CSVs of a campaign's results and fits into `output_dir`; nothing is
// written when it fails.
struct ReportOptions {
  std::string campaign_id, output_dir;
  std::string python = RUBBLE_REPORT_PYTHON_DEFAULT;  // runs client/report/figures.py
  bool records = true;   // fetch HDF5 files: the S–δ records and the cumulative breakage
  bool figures = true;   // false: CSVs only, no Python needed
};
int report_command(Session& session, const ReportOptions& options);

// A full run id from an id or a unique prefix of one (as the tables print them).
std::string resolve_run_id(Session& session, const std::string& id_or_prefix);

}  // namespace rubble::client
