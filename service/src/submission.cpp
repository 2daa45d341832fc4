#include "submission.hpp"

#include <google/protobuf/descriptor.h>
#include <google/protobuf/unknown_field_set.h>

#include <unordered_map>
#include <unordered_set>

#include <fmt/format.h>
#include <google/protobuf/io/coded_stream.h>
#include <google/protobuf/io/zero_copy_stream_impl_lite.h>

#include "result_check.hpp"
#include "rubble/config.hpp"
#include "rubble/contact_law.hpp"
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

// Every string inside `m` at most `max_bytes` long, checked before anything parses it (a 10 MB
// string would otherwise be copied into messages and logs); `path` names `m`.
void bound_strings(const google::protobuf::Message& m, const std::string& path, std::size_t max_bytes) {
  const google::protobuf::Reflection& r = *m.GetReflection();
  std::vector<const google::protobuf::FieldDescriptor*> fields;
  r.ListFields(m, &fields);
  for (const auto* f : fields) {
    const std::string sub = path + "." + std::string(f->name());
    if (f->cpp_type() == google::protobuf::FieldDescriptor::CPPTYPE_STRING) {
      const auto check = [&](const std::string& v, const std::string& where) {
        if (v.size() > max_bytes)
          invalid(fmt::format("{} is {} bytes long, more than the limit of {} bytes ('{}')", where, v.size(), max_bytes,
                              quote(v)));
      };
      if (f->is_repeated()) {
        for (int i = 0; i < r.FieldSize(m, f); ++i) check(r.GetRepeatedString(m, f, i), fmt::format("{}[{}]", sub, i));
      } else {
        check(r.GetString(m, f), sub);
      }
    } else if (f->cpp_type() == google::protobuf::FieldDescriptor::CPPTYPE_MESSAGE) {
      if (f->is_repeated()) {
        for (int i = 0; i < r.FieldSize(m, f); ++i)
          bound_strings(r.GetRepeatedMessage(m, f, i), fmt::format("{}[{}]", sub, i), max_bytes);
      } else {
        bound_strings(r.GetMessage(m, f), sub, max_bytes);
      }
    }
  }
}

// -0.0 becomes +0.0 everywhere in `m`: the two are the same parameter and must give the same
// identities (the deterministic bytes and the canonical JSON would differ in the sign).
void normalise_zeros(google::protobuf::Message* m) {
  const google::protobuf::Reflection& r = *m->GetReflection();
  std::vector<const google::protobuf::FieldDescriptor*> fields;
  r.ListFields(*m, &fields);
  for (const auto* f : fields) {
    using FD = google::protobuf::FieldDescriptor;
    if (f->cpp_type() == FD::CPPTYPE_DOUBLE) {
      if (f->is_repeated()) {
        for (int i = 0; i < r.FieldSize(*m, f); ++i)
          if (r.GetRepeatedDouble(*m, f, i) == 0.0) r.SetRepeatedDouble(m, f, i, 0.0);
      } else if (r.GetDouble(*m, f) == 0.0) {
        r.SetDouble(m, f, 0.0);
      }
    } else if (f->cpp_type() == FD::CPPTYPE_FLOAT) {
      if (f->is_repeated()) {
        for (int i = 0; i < r.FieldSize(*m, f); ++i)
          if (r.GetRepeatedFloat(*m, f, i) == 0.0f) r.SetRepeatedFloat(m, f, i, 0.0f);
      } else if (r.GetFloat(*m, f) == 0.0f) {
        r.SetFloat(m, f, 0.0f);
      }
    } else if (f->cpp_type() == FD::CPPTYPE_MESSAGE) {
      if (f->is_repeated()) {
        for (int i = 0; i < r.FieldSize(*m, f); ++i) normalise_zeros(r.MutableRepeatedMessage(m, f, i));
      } else {
        normalise_zeros(r.MutableMessage(m, f));
      }
    }
  }
}

void check_text(const std::string& field, const std::string& value) {
  const std::string why = text_problem(value);
  if (!why.empty())
    invalid(fmt::format("{} = '{}' is not printable text: {}; names may not hold control characters or invalid "
                        "UTF-8",
                        field, quote(value), why));
}

}  // namespace

double estimate_particle_steps(const ShearRunParams& p) {
  const BlockSpec& b = p.packing.block;
  // The box filled to H at a porosity of about 0.2, plus the lid's headroom and fragments:
  // 1.25 L H / (w h) blocks is an upper bound of what the study's packings hold.
  const double particles = 1.25 * p.packing.box_length * p.packing.box_height / (b.width * b.height);
  double dt = p.fidelity.time_step;
  if (p.fidelity.time_step_fraction > 0.0) {
    const double area = b.width * b.height;
    dt = p.fidelity.time_step_fraction *
         critical_time_step(p.engine.youngs_modulus, p.engine.damping_ratio, area,
                            std::max(b.width, b.height) * b.thickness, p.engine.density * b.thickness * area);
  }
  const double simulated = 1.0 /* release, at most */ + p.consolidation_ramp_time + p.consolidation_time_limit +
                           p.fidelity.max_shear_displacement / p.fidelity.shear_rate;
  return dt > 0.0 ? particles * simulated / dt : std::numeric_limits<double>::infinity();
}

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

NewCampaign prepare_campaign(const v1::CampaignSpec& spec_raw, int default_max_attempts, const Limits& limits) {
  // Lengths first, before any message quotes a value.
  if (spec_raw.name().size() > static_cast<std::size_t>(limits.max_name_length))
    invalid(fmt::format("spec.name is {} bytes long, more than the limit of {} ('{}')", spec_raw.name().size(),
                        limits.max_name_length, quote(spec_raw.name())));
  for (int i = 0; i < spec_raw.configurations_size(); ++i) {
    const v1::Configuration& c = spec_raw.configurations(i);
    if (c.name().size() > static_cast<std::size_t>(limits.max_name_length))
      invalid(fmt::format("configurations[{}].name is {} bytes long, more than the limit of {} ('{}')", i,
                          c.name().size(), limits.max_name_length, quote(c.name())));
    if (c.group().size() > static_cast<std::size_t>(limits.max_name_length))
      invalid(fmt::format("configurations[{}].group is {} bytes long, more than the limit of {} ('{}')", i,
                          c.group().size(), limits.max_name_length, quote(c.group())));
    bound_strings(c.parameters(), fmt::format("configurations[{}].parameters", i), limits.max_parameter_string);
  }
  check_text("spec.name", spec_raw.name());
  for (int i = 0; i < spec_raw.configurations_size(); ++i) {
    check_text(fmt::format("configurations[{}].name", i), spec_raw.configurations(i).name());
    check_text(fmt::format("configurations[{}].group", i), spec_raw.configurations(i).group());
  }
  v1::CampaignSpec spec_in = spec_raw;
  normalise_zeros(&spec_in);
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
    {
      const double cost = estimate_particle_steps(p);
      if (!(cost <= limits.max_run_particle_steps))
        invalid(fmt::format("configuration '{}' (configurations[{}]): a run is estimated at {:.3g} particle-steps, "
                            "more than the server's ceiling of {:.3g} (--max-run-particle-steps); check the time "
                            "step, the shear rate and the box, or ask the operator to raise the ceiling",
                            c.name(), i, cost, limits.max_run_particle_steps));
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
