#pragma once
// CampaignSpec -> validated NewCampaign: limits, names, seeds, every configuration through the
// wire layer (rubble::wire::to_engine), run and packing identities.
#include <string>

#include "rubble/scene_params.hpp"
#include "rubble/v1/rubble.pb.h"
#include "store.hpp"

namespace rubble::service {

struct Limits {
  int max_name_length = 200;
  int max_configurations = 10000;
  int max_packing_seeds = 100;
  int max_runs_per_campaign = 100000;
  int max_attempts = 20;
  int max_priority = 1000;
  std::size_t max_parameter_string = 256;  // bytes of any string inside a configuration's parameters
  // Estimated cost of one run (particles x steps, estimate_particle_steps) above which a
  // configuration is refused (--max-run-particle-steps); the reference campaign's longest run
  // is about 4e10.
  double max_run_particle_steps = 1e12;
};

// The particle-steps of one shear run, estimated from the box, the block size, the time step
// and the simulated time (release, consolidation, shearing): an upper bound within a factor of
// about 2 for the study's scenes.
double estimate_particle_steps(const ShearRunParams& p);

// Throws ServiceError(INVALID_ARGUMENT or RESOURCE_EXHAUSTED) naming the configuration, field,
// value, unit and allowed range.
NewCampaign prepare_campaign(const v1::CampaignSpec& spec, int default_max_attempts, const Limits& limits = {});

// INVALID_ARGUMENT when `m` or any message inside it carries fields this server does not know
// (they would be dropped silently); `path` names `m` in the message ("" = the request).
void reject_unknown_fields(const google::protobuf::Message& m, const std::string& path);

// Identities: the first 128 bits of SHA-256, hex.
std::string shear_run_id(const std::string& canonical_json);
std::string packing_id(const std::string& canonical_json);

}  // namespace rubble::service
