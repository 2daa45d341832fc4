// rubble: the command-line client of a rubble-server (docs/client.md).
//
//   rubble [--server HOST:PORT] [--token-file F] [--tls-ca F] COMMAND ...
//     submit FILE.toml [--dry-run [--list]]
//     status [CAMPAIGN] [--watch]
//     runs [--campaign ID] [--state S] [--kind K] [--configuration NAME] [--format F] [--limit N]
//     fetch RUN [-o FILE] [--force]
//     cancel (--run ID | --campaign ID)
//     retry (--run ID | --campaign ID)
//     analysis CAMPAIGN [--format F] [--part P]
//     report CAMPAIGN -o DIR [--no-records] [--csv-only] [--python PATH]
//
// Errors go to stderr as "rubble: <status>: <message>"; exit statuses in session.hpp.
#include <string>

#include <CLI/CLI.hpp>
#include <fmt/format.h>

#include "commands.hpp"
#include "output.hpp"
#include "rubble/error.hpp"

namespace {

using namespace rubble::client;
using rubble::ExitStatus;
using enum rubble::ExitStatus;

struct Global {
  std::string server = "127.0.0.1:50051", token_file, tls_ca;
};

// The message may quote the server (its errors, names): escaped like everything else printed.
int report(const std::string& status, const std::string& message, int code) {
  fmt::print(stderr, "rubble: {}: {}\n", status, printable(message));
  return code;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"rubble: submit, follow and query DEM campaigns on a rubble-server (see docs/client.md)"};
  app.require_subcommand(1);
  app.fallthrough();  // global flags may follow the subcommand too
  Global g;
  app.add_option("--server", g.server, "server address HOST:PORT")->envname("RUBBLE_SERVER")->capture_default_str();
  app.add_option("--token-file", g.token_file, "file holding the client token (sent as a bearer token)")
      ->envname("RUBBLE_TOKEN_FILE");
  app.add_option("--tls-ca", g.tls_ca, "PEM root certificates: connect with TLS, verifying the server against them")
      ->envname("RUBBLE_TLS_CA");

  std::string file, campaign, run, output, format = "table", part = "configurations";
  bool dry_run = false, list = false, spec_json = false, watch = false, force = false, estimate = false;
  std::string calibration;
  int workers = 1;
  RunsQuery query;

  CLI::App* submit = app.add_subcommand("submit", "expand a campaign file and submit it (idempotent)");
  submit->add_option("FILE.toml", file, "campaign file")->required();
  submit->add_flag("--dry-run", dry_run, "check and expand the file only; print the counts; no server needed");
  submit->add_flag("--list", list, "with --dry-run: print every configuration's name");
  submit->add_flag("--spec-json", spec_json,
                   "with --dry-run: print the expanded campaign (CampaignSpec) as protobuf JSON, nothing else "
                   "(what the Python package submits)");
  submit->add_flag("--estimate", estimate,
                   "with --dry-run: the predicted particle-steps and core-hours per set and in total, and the wall "
                   "time on --workers workers (docs/performance.md, \"Knowing the cost\")");
  submit->add_option("--workers", workers, "with --estimate: workers (one core each) for the wall time")
      ->capture_default_str();
  submit->add_option("--calibration", calibration,
                     "with --estimate: the rates to price with (default: cost-calibration.json beside this "
                     "executable, written by rubble-sim calibrate; else the built-in one)");

  CLI::App* status = app.add_subcommand("status", "counts by state, throughput and ETA; campaigns without an id");
  status->add_option("CAMPAIGN", campaign, "campaign id");
  status->add_flag("--watch", watch, "follow the campaign until it is done");
  status->add_option("--calibration", calibration, "the cost model's rates (as for submit --estimate)");

  CLI::App* runs = app.add_subcommand("runs", "list runs with their results");
  runs->add_option("--campaign", query.campaign_id, "campaign id");
  runs->add_option("--state", query.state, "waiting, queued, running, succeeded, failed or cancelled");
  runs->add_option("--kind", query.kind, "packing or shear");
  runs->add_option("--configuration", query.configuration, "configuration name");
  runs->add_option("--format", query.format, "table, csv or json")->capture_default_str();
  runs->add_option("--limit", query.limit, "at most this many runs (0: all)")->capture_default_str();

  CLI::App* fetch = app.add_subcommand("fetch", "download a run's HDF5 file (SHA-256 verified, written atomically)");
  fetch->add_option("RUN", run, "run id or a unique prefix")->required();
  fetch->add_option("-o,--output", output, "file to write (default: RUN_ID.h5); an existing one only with --force");
  fetch->add_flag("--force", force,
                  "replace an existing regular file (never a directory, symbolic link, device, FIFO or socket)");

  CLI::App* cancel = app.add_subcommand("cancel", "cancel a run or a whole campaign");
  auto* cancel_run = cancel->add_option("--run", run, "run id or a unique prefix");
  auto* cancel_campaign = cancel->add_option("--campaign", campaign, "campaign id");
  cancel_run->excludes(cancel_campaign);
  cancel->require_option(1);

  // Both or neither of --run and --campaign: retry_command says so (exit 2).
  CLI::App* retry = app.add_subcommand("retry", "requeue a FAILED or CANCELLED run, or all of a campaign's");
  retry->add_option("--run", run, "run id or a unique prefix");
  retry->add_option("--campaign", campaign, "campaign id: all its failed and cancelled runs (it is active again)");

  CLI::App* analysis = app.add_subcommand("analysis", "per-configuration statistics and fits (docs/model.md, \"Analysis\")");
  analysis->add_option("CAMPAIGN", campaign, "campaign id")->required();
  analysis->add_option("--format", format, "table, csv or json")->capture_default_str();
  analysis->add_option("--part", part, "with --format csv: configurations, mohr_coulomb, strength_effect or box_length_effect")
      ->capture_default_str();

  ReportOptions report_options;
  bool no_records = false, csv_only = false;
  std::string listen = "127.0.0.1:8080", assets = RUBBLE_DASHBOARD_ASSETS_DEFAULT, port_file;
  CLI::App* dashboard = app.add_subcommand("dashboard", "serve live campaign pages to a browser (the token stays here)");
  dashboard->add_option("--listen", listen, "HOST:PORT to serve on (port 0: any free port)")->capture_default_str();
  dashboard->add_option("--assets", assets, "the page's files and node_modules (client/dashboard)")->capture_default_str();
  dashboard->add_option("--port-file", port_file, "write the port served on to this file");

  CLI::App* report_cmd = app.add_subcommand("report", "figures (PNG, SVG) and CSVs of a campaign's results and fits");
  report_cmd->add_option("CAMPAIGN", report_options.campaign_id, "campaign id")->required();
  report_cmd->add_option("-o,--output", report_options.output_dir, "directory to write (created if missing)")
      ->required();
  report_cmd->add_flag("--no-records", no_records,
                       "do not fetch HDF5 files: no S–δ records and no cumulative breakage figures");
  report_cmd->add_flag("--csv-only", csv_only, "write the CSVs only (no Python, no figures)");
  report_cmd->add_option("--python", report_options.python, "Python 3 with matplotlib that draws the figures")
      ->envname("RUBBLE_PYTHON")
      ->capture_default_str();

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int code = app.exit(e);
    return code == 0 ? exit_ok : exit_invalid_input;
  }

  try {
    if (*submit && spec_json && !dry_run) {
      fmt::print(stderr, "rubble: --spec-json needs --dry-run\n");
      return exit_invalid_input;
    }
    if (*submit && (estimate || calibration.size() > 0 || workers != 1) && !dry_run) {
      fmt::print(stderr, "rubble: --estimate, --workers and --calibration need --dry-run\n");
      return exit_invalid_input;
    }
    if (*submit && dry_run && estimate) return estimate_command(file, calibration, workers);
    if (*submit && dry_run) return spec_json ? submit_spec_json(file) : submit_command(nullptr, file, true, list);
    Session session(rubble::net::make_endpoint(g.server, g.token_file, g.tls_ca));
    if (*submit) return submit_command(&session, file, false, list);
    if (*status) return status_command(session, campaign, watch, calibration);
    if (*runs) return runs_command(session, query);
    if (*fetch) return fetch_command(session, run, output, force);
    if (*cancel) return cancel_command(session, run, campaign);
    if (*retry) return retry_command(session, run, campaign);
    if (*analysis) return analysis_command(session, campaign, format, part);
    if (*dashboard) return dashboard_command(session, listen, assets, port_file);
    if (*report_cmd) {
      report_options.records = !no_records;
      report_options.figures = !csv_only;
      return report_command(session, report_options);
    }
  } catch (const RpcError& e) {
    return report(rubble::net::status_name(e.status().error_code()), e.what(), exit_status_of(e.status().error_code()));
  } catch (const rubble::Error& e) {
    return report(rubble::to_string(e.code()), e.what(),
                  e.code() == rubble::ErrorCode::invalid_input ? exit_invalid_input : exit_other);
  } catch (const std::exception& e) {
    return report("error", e.what(), exit_other);
  }
  return exit_other;
}
