#pragma once
// Between the wire contract (rubble.v1.ShearParameters) and the engine (ShearRunParams).
//
// The parameter messages mirror the run file of rubble-sim table for table and key for key, so
// the conversion goes through the run file's TOML text and the engine's own parser: one set of
// validation rules and messages for files, the CLI, the server and the workers. An error names
// the field path as the proto and the run file both spell it ("loading.pressure = -5 Pa is
// outside the allowed range [0, 100000000] Pa").
#include <cstdint>
#include <string>
#include <string_view>

#include "rubble/shear_box.hpp"
#include "rubble/v1/rubble.pb.h"

namespace rubble::wire {

// The run-file text of `p` (only the fields that are set), plus [packing] seed.
std::string to_run_toml(const v1::ShearParameters& p, std::uint64_t packing_seed);

// Validated engine parameters of one run. Throws Error(invalid_input) naming `context` (e.g.
// the configuration's name), the field, the value, its unit and the allowed range.
ShearRunParams to_engine(const v1::ShearParameters& p, std::uint64_t packing_seed, std::string_view context);

// Parses run-file-shaped TOML (e.g. one configuration of a campaign file) into the message.
// Unknown tables and keys, wrong types and keys that a campaign sets elsewhere ([packing] seed,
// [run]) are errors naming `source` and the key. Values are not range-checked here (to_engine
// does that).
v1::ShearParameters from_toml_text(std::string_view toml, std::string_view source);

// Merges `overlay` into `base` field by field (set fields of overlay win): a campaign's
// defaults, then a set's, then one configuration's.
void merge(v1::ShearParameters& base, const v1::ShearParameters& overlay);

}  // namespace rubble::wire
