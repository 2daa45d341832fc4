#pragma once
// How the client prints: aligned tables for people, CSV and JSON for scripts, and the few value
// formats (durations, times, enum names) the commands share.
#include <cstdio>
#include <string>
#include <string_view>
#include <vector>

#include <google/protobuf/message.h>
#include <google/protobuf/timestamp.pb.h>

#include "rubble/net/printable.hpp"
#include "rubble/v1/rubble.pb.h"

namespace rubble::client {

// Everything printed that came from the server (names, ids, errors, progress phases) goes
// through this one function: control bytes, C1 controls and bytes that are not UTF-8 become
// \xNN (worker/src/printable.hpp, shared with the worker's log lines). Table and csv_line
// apply it to every cell; other output calls it where it prints such text.
using net::printable;

enum class Format { table, csv, json };
Format parse_format(const std::string& name);  // Error(invalid_input) for anything else

// Columns padded to the widest cell (counted in characters as a terminal shows them, so S̄ and
// τ_Rᵐ line up); columns marked numeric are right-aligned.
class Table {
 public:
  explicit Table(std::vector<std::string> header, std::vector<bool> numeric = {});
  void add(std::vector<std::string> row) { rows_.push_back(std::move(row)); }
  bool empty() const { return rows_.empty(); }
  void print(std::FILE* out = stdout) const;

 private:
  std::vector<std::string> header_;
  std::vector<bool> numeric_;
  std::vector<std::vector<std::string>> rows_;
};

std::size_t display_width(std::string_view utf8);

// One CSV line (RFC 4180 quoting), with the newline.
std::string csv_line(const std::vector<std::string>& cells);

// The message as JSON with the .proto field names (docs/client.md: 64-bit integers are strings,
// infinity is "Infinity", as protobuf's JSON mapping has it).
std::string to_json(const google::protobuf::Message& m);

std::string format_duration(double seconds);        // 00:42, 1:02:03, "--:--" when unknown
std::string format_time(const google::protobuf::Timestamp& t);  // 2024-05-01 12:00:00Z, "-" when unset
std::string run_state_name(v1::RunState s);         // "succeeded"
std::string campaign_state_name(v1::CampaignState s);
std::string job_kind_name(v1::JobKind k);           // "packing", "shear"
v1::RunState parse_run_state(const std::string& name);
v1::JobKind parse_job_kind(const std::string& name);

// Shortest text that reads back to the same double ("inf" for infinity): CSV cells.
std::string exact(double x);

// The CSV cells of a box-length fit's two fits: a, a_se, b, b_se, k, k_se, residual_sd,
// converged of c_R(x), then intercept, intercept_se, slope, slope_se, r_squared of φ_R(x);
// empty cells for a fit there were too few box lengths for.
std::vector<std::string> box_length_fit_cells(const v1::BoxLengthFit& f);

}  // namespace rubble::client
