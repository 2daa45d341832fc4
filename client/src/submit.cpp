// rubble submit FILE.toml [--dry-run [--list]]
#include <cstdio>

#include <fmt/format.h>
#include <google/protobuf/util/json_util.h>

#include "rubble/campaign.hpp"
#include "commands.hpp"
#include "output.hpp"

namespace rubble::client {
namespace {

void print_expansion(const ExpandedCampaign& c, bool list) {
  fmt::print("campaign \"{}\": {} configurations x {} packing seeds = {} shear runs, from {} distinct packings\n",
             printable(c.spec.name()), c.spec.configurations_size(), c.spec.packing_seeds_size(), c.runs(), c.distinct_packings);
  for (const auto& s : c.sets) fmt::print("  set {:<14} {:>4} configurations\n", printable(s.name), s.configurations);
  if (!list) return;
  for (const auto& conf : c.spec.configurations()) fmt::print("  {}\n", printable(conf.name()));
}

}  // namespace

int submit_command(Session* session, const std::string& file, bool dry_run, bool list) {
  const ExpandedCampaign campaign = load_campaign(file);
  if (dry_run || session == nullptr) {
    print_expansion(campaign, list);
    return exit_ok;
  }
  v1::SubmitCampaignRequest request;
  *request.mutable_spec() = campaign.spec;
  const v1::SubmitCampaignResponse r =
      session->call(&v1::CampaignService::Stub::SubmitCampaign, session->campaigns(), request);
  const v1::Campaign& c = r.campaign();
  fmt::print("campaign {} \"{}\": {}\n", printable(c.id()), printable(c.name()),
             r.created() ? "created" : "already present (nothing changed)");
  fmt::print("  {} configurations x {} packing seeds = {} shear runs + {} packings; {} new runs stored\n",
             c.configuration_count(), c.packing_seed_count(), c.shear_runs().total(), c.packings().total(),
             r.new_runs());
  return exit_ok;
}

int submit_spec_json(const std::string& file) {
  const ExpandedCampaign campaign = load_campaign(file);
  std::string json;
  google::protobuf::util::JsonPrintOptions options;
  options.preserve_proto_field_names = true;
  const auto status = google::protobuf::util::MessageToJsonString(campaign.spec, &json, options);
  if (!status.ok()) {
    fmt::print(stderr, "rubble: cannot print the campaign as JSON: {}\n", status.ToString());
    return exit_other;
  }
  fmt::print("{}\n", json);
  return exit_ok;
}

}  // namespace rubble::client
