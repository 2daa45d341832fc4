#include "submission.hpp"

#include <google/protobuf/descriptor.h>
#include <google/protobuf/unknown_field_set.h>

#include <unordered_map>
#include <unordered_set>

#include <fmt/format.h>
#include <google/protobuf/io/coded_stream.h>
#include <google/protobuf/io/zero_copy_stream_impl_lite.h>

#include "rubble/config.hpp"
#include "rubble/error.hpp"
#include "rubble/version.hpp"
#include "rubble/wire.hpp"
#include "rubble/sha256.hpp"
#include "status.hpp"

namespace rubble::service {

using grpc::StatusCode;

namespace {

std::string id_of(std::string_view kind, const std::string& text) {
  Sha256 h;
  h.update(kind);
  h.update("\n");
  h.update(text);
  h.update("\n");
  h.update(engine_version());
  return h.hex_digest().substr(0, 32);
}

[[noreturn]] void invalid(const std::string& message) { throw ServiceError(StatusCode::INVALID_ARGUMENT, message); }

std::string deterministic_bytes(const google::protobuf::Message& m) {
  std::string out;
  {
    google::protobuf::io::StringOutputStream raw(&out);
    google::protobuf::io::CodedOutputStream coded(&raw);
    coded.SetSerializationDeterministic(true);
    m.SerializeToCodedStream(&coded);
  }
  return out;
}

// The wire layer's message names the context; make sure the configuration is named even if not.
std::string with_context(const std::string& message, const std::string& name, std::size_t index) {
  if (message.rfind(name + ":", 0) == 0 || message.find("'" + name + "'") != std::string::npos ||
      message.find("\"" + name + "\"") != std::string::npos)
    return message;
  return fmt::format("configuration '{}' (configurations[{}]): {}", name, index, message);
}

}  // namespace

std::string shear_run_id(const std::string& canonical_json) { return id_of("shear", canonical_json); }
std::string packing_id(const std::string& canonical_json) { return id_of("packing", canonical_json); }

// Fields this server does not know (a client built from a newer contract, or a typo'd field
// number) would be dropped silently, and a run would quietly use a default instead: refused,
// naming where they are.
void reject_unknown_fields(const google::protobuf::Message& m, const std::string& path) {
  const google::protobuf::Reflection& r = *m.GetReflection();
  const google::protobuf::UnknownFieldSet& unknown = r.GetUnknownFields(m);
  if (!unknown.empty())
    invalid(fmt::format("{} has a field this server does not know (field number {}); nothing was stored",
                        path.empty() ? std::string("the request") : path, unknown.field(0).number()));
  std::vector<const google::protobuf::FieldDescriptor*> fields;
  r.ListFields(m, &fields);
  for (const auto* f : fields) {
    if (f->cpp_type() != google::protobuf::FieldDescriptor::CPPTYPE_MESSAGE) continue;
    const std::string sub = path.empty() ? std::string(f->name()) : path + "." + std::string(f->name());
    if (f->is_repeated()) {
      for (int i = 0; i < r.FieldSize(m, f); ++i)
        reject_unknown_fields(r.GetRepeatedMessage(m, f, i), fmt::format("{}[{}]", sub, i));
    } else {
      reject_unknown_fields(r.GetMessage(m, f), sub);
    }
  }
}

NewCampaign prepare_campaign(const v1::CampaignSpec& spec_in, int default_max_attempts, const Limits& limits) {
  reject_unknown_fields(spec_in, "spec");
  const auto n_cfg = static_cast<std::size_t>(spec_in.configurations_size());
  const auto n_seed = static_cast<std::size_t>(spec_in.packing_seeds_size());

  if (spec_in.name().empty()) invalid("spec.name is empty: give the campaign a name (1 to 200 bytes)");
  if (spec_in.name().size() > static_cast<std::size_t>(limits.max_name_length))
    invalid(fmt::format("spec.name is {} bytes long, more than the limit of {}", spec_in.name().size(),
                        limits.max_name_length));
  if (n_cfg == 0) invalid(fmt::format("spec.configurations is empty: a campaign needs 1 to {} configurations", limits.max_configurations));
  if (n_cfg > static_cast<std::size_t>(limits.max_configurations))
    invalid(fmt::format("spec.configurations has {} entries, more than the limit of {}", n_cfg, limits.max_configurations));
  if (n_seed == 0) invalid(fmt::format("spec.packing_seeds is empty: give 1 to {} packing seeds", limits.max_packing_seeds));
  if (n_seed > static_cast<std::size_t>(limits.max_packing_seeds))
    invalid(fmt::format("spec.packing_seeds has {} entries, more than the limit of {}", n_seed, limits.max_packing_seeds));
  {
    std::unordered_map<std::uint64_t, int> seen;
    for (int i = 0; i < spec_in.packing_seeds_size(); ++i) {
      auto [it, fresh] = seen.emplace(spec_in.packing_seeds(i), i);
      if (!fresh)
        invalid(fmt::format("spec.packing_seeds[{}] = {} repeats spec.packing_seeds[{}]; seeds must be distinct", i,
                            spec_in.packing_seeds(i), it->second));
    }
  }
  if (spec_in.max_attempts() < 0 || spec_in.max_attempts() > limits.max_attempts)
    invalid(fmt::format("spec.max_attempts = {} is outside the allowed range [1, {}] (0 = the server's default, {})",
                        spec_in.max_attempts(), limits.max_attempts, default_max_attempts));
  if (spec_in.priority() < -limits.max_priority || spec_in.priority() > limits.max_priority)
    invalid(fmt::format("spec.priority = {} is outside the allowed range [{}, {}]", spec_in.priority(),
                        -limits.max_priority, limits.max_priority));
  if (n_cfg * n_seed > static_cast<std::size_t>(limits.max_runs_per_campaign))
    throw ServiceError(StatusCode::RESOURCE_EXHAUSTED,
                       fmt::format("the campaign expands to {} configurations x {} seeds = {} shear runs, more than "
                                   "the server's limit of {} per campaign; split it",
                                   n_cfg, n_seed, n_cfg * n_seed, limits.max_runs_per_campaign));
  {
    std::unordered_map<std::string, std::size_t> names;
    for (std::size_t i = 0; i < n_cfg; ++i) {
      const v1::Configuration& c = spec_in.configurations(static_cast<int>(i));
      if (c.name().empty()) invalid(fmt::format("configurations[{}].name is empty: every configuration needs a unique name", i));
      if (c.name().size() > static_cast<std::size_t>(limits.max_name_length))
        invalid(fmt::format("configurations[{}].name is {} bytes long, more than the limit of {}", i, c.name().size(),
                            limits.max_name_length));
      if (c.group().size() > static_cast<std::size_t>(limits.max_name_length))
        invalid(fmt::format("configurations[{}].group ('{}') is {} bytes long, more than the limit of {}", i,
                            c.name(), c.group().size(), limits.max_name_length));
      auto [it, fresh] = names.emplace(c.name(), i);
      if (!fresh)
        invalid(fmt::format("configurations[{}].name '{}' repeats configurations[{}]; names must be unique", i, c.name(),
                            it->second));
    }
  }

  NewCampaign nc;
  v1::CampaignSpec spec = spec_in;
  nc.max_attempts = spec.max_attempts() == 0 ? default_max_attempts : spec.max_attempts();
  spec.set_max_attempts(nc.max_attempts);
  nc.name = spec.name();
  nc.priority = spec.priority();
  nc.packing_seed_count = static_cast<int>(n_seed);
  nc.spec_pb = deterministic_bytes(spec);
  {
    Sha256 h;
    h.update("campaign\n");
    h.update(nc.spec_pb);
    h.update("\n");
    h.update(engine_version());
    nc.spec_sha = h.hex_digest();
    nc.id = nc.spec_sha.substr(0, 32);
  }

  const std::uint64_t first_seed = spec.packing_seeds(0);
  // Seeds are checked through the wire layer with the first configuration (their validity does
  // not depend on the configuration); each configuration once with the first seed. The other
  // (configuration, seed) pairs differ from a validated one only in packing.seed.
  for (std::size_t k = 1; k < n_seed; ++k) {
    const v1::Configuration& c0 = spec.configurations(0);
    try {
      (void)wire::to_engine(c0.parameters(), spec.packing_seeds(static_cast<int>(k)), c0.name());
    } catch (const rubble::Error& e) {
      invalid(fmt::format("spec.packing_seeds[{}] = {}: {}", k, spec.packing_seeds(static_cast<int>(k)), e.what()));
    }
  }
  std::unordered_set<std::string> packings_seen;
  nc.configurations.reserve(n_cfg);
  nc.shear_runs.reserve(n_cfg * n_seed);
  for (std::size_t i = 0; i < n_cfg; ++i) {
    const v1::Configuration& c = spec.configurations(static_cast<int>(i));
    ShearRunParams p;
    try {
      p = wire::to_engine(c.parameters(), first_seed, c.name());
    } catch (const rubble::Error& e) {
      invalid(with_context(e.what(), c.name(), i));
    }
    NewConfiguration cfg;
    cfg.name = c.name();
    cfg.group = c.group();
    cfg.parameters_pb = deterministic_bytes(c.parameters());
    cfg.size = p.packing.size_class;
    cfg.box_length = p.packing.box_length;
    cfg.pressure = p.confining_pressure;
    cfg.cohesion = p.breakage.internal_cohesion;
    {
      ShearRunParams seedless = p;
      seedless.packing.seed = 0;
      cfg.parameters_json = to_canonical_json(seedless);
    }
    nc.configurations.push_back(std::move(cfg));
    for (std::size_t k = 0; k < n_seed; ++k) {
      p.packing.seed = spec.packing_seeds(static_cast<int>(k));
      NewRun r;
      r.kind = v1::JOB_KIND_SHEAR;
      r.parameters_json = to_canonical_json(p);
      r.id = shear_run_id(r.parameters_json);
      r.packing_seed = p.packing.seed;
      std::string pj = to_canonical_json(p.packing);
      r.packing_id = packing_id(pj);
      r.configuration = static_cast<int>(i);
      if (packings_seen.insert(r.packing_id).second) {
        NewRun pk;
        pk.kind = v1::JOB_KIND_PACKING;
        pk.id = r.packing_id;
        pk.parameters_json = std::move(pj);
        pk.packing_seed = p.packing.seed;
        nc.packings.push_back(std::move(pk));
      }
      nc.shear_runs.push_back(std::move(r));
    }
  }
  return nc;
}

}  // namespace rubble::service
