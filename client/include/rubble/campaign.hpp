#pragma once
// Campaign files (docs/client.md): one TOML file that expands into the configurations of a
// CampaignSpec. A campaign has defaults shaped like a run file, and study sets whose
// configurations are the cartesian product of lists of values ([set.vary]) or explicit cases
// ([[set.cases]]); every configuration is then defaults <- set defaults <- its own values, each
// layer parsed by rubble::wire::from_toml_text and laid over the previous with wire::merge.
//
// Expansion checks everything the server would, before anything is sent: unknown keys and
// field paths, empty lists, duplicate names, duplicate parameter sets, and every configuration
// through wire::to_engine (the engine's own range checks). Messages name the file, the key and
// the line in the campaign file.
#include <cstddef>
#include <string>
#include <string_view>
#include <vector>

#include "rubble/v1/rubble.pb.h"

namespace rubble::client {

struct CampaignSetInfo {
  std::string name;
  std::size_t configurations = 0;
};

struct ExpandedCampaign {
  v1::CampaignSpec spec;
  std::vector<CampaignSetInfo> sets;  // in file order
  std::size_t distinct_packings = 0;  // distinct (packing parameters, seed) over all runs
  std::size_t runs() const {
    return static_cast<std::size_t>(spec.configurations_size()) * static_cast<std::size_t>(spec.packing_seeds_size());
  }
};

// Expands a campaign file's text; `source` names it in messages. Throws
// rubble::Error(invalid_input).
ExpandedCampaign expand_campaign(std::string_view text, std::string_view source);
// Reads and expands a file (an unreadable file is invalid input too, naming the path).
ExpandedCampaign load_campaign(const std::string& path);

}  // namespace rubble::client
