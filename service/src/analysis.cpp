#include "analysis.hpp"

#include <algorithm>
#include <cmath>
#include <map>
#include <set>
#include <unordered_map>
#include <unordered_set>

#include <nlohmann/json.hpp>

#include "rubble/analysis.hpp"
#include "rubble/error.hpp"

namespace rubble::service {

namespace {

using nlohmann::json;

constexpr const char* kPressurePath = "confining_pressure";
constexpr const char* kCohesionPath = "breakage.internal_cohesion";
constexpr const char* kBoxLengthPath = "packing.box_length";

void set_statistic(v1::Statistic* s, const std::vector<double>& x) {
  s->set_n(static_cast<int>(x.size()));
  if (x.empty()) return;
  double mean = 0.0;
  for (double v : x) mean += v;
  mean /= static_cast<double>(x.size());
  double ss = 0.0;
  for (double v : x) ss += (v - mean) * (v - mean);
  s->set_mean(mean);
  s->set_sd(x.size() > 1 ? std::sqrt(ss / static_cast<double>(x.size() - 1)) : 0.0);
}

void flatten(const json& j, const std::string& prefix, std::map<std::string, std::string>& out) {
  if (j.is_object()) {
    for (auto it = j.begin(); it != j.end(); ++it)
      flatten(it.value(), prefix.empty() ? it.key() : prefix + "." + it.key(), out);
  } else if (j.is_string()) {
    out[prefix] = j.get<std::string>();
  } else {
    out[prefix] = j.dump();
  }
}

// Engine JSON paths as the wire contract spells them, where they differ.
std::string display_path(const std::string& p) {
  static const std::unordered_map<std::string, std::string> names = {
      {"packing.box_length", "box.length"},
      {"packing.box_height", "box.height"},
      {"packing.block.thickness", "box.thickness"},
      {"packing.size_class", "particles.size"},
      {"packing.block.width", "particles.width"},
      {"packing.block.height", "particles.height"},
      {"packing.target_porosity", "packing.porosity"},
      {"confining_pressure", "loading.pressure"},
      {"breakage.internal_cohesion", "breakage.cohesion"},
      {"breakage.internal_friction", "breakage.friction"},
      {"load_mode", "loading.mode"},
      {"lid_rotation", "loading.lid_rotation"},
      {"lid_mass", "loading.lid_mass"},
      {"lid_thickness", "loading.lid_thickness"},
      {"consolidation_ramp_time", "loading.load_ramp_time"},
      {"consolidation_time_limit", "loading.consolidation_time_limit"},
      {"analysis_window", "analysis.window"},
      {"snapshot_interval", "output.snapshot_interval"},
  };
  auto it = names.find(p);
  if (it != names.end()) return it->second;
  if (p.rfind("engine.", 0) == 0) return "material." + p.substr(7);
  return p;
}

// Label order: the study variables first.
int label_rank(const std::string& path) {
  static const char* order[] = {"packing.size_class", "packing.box_length", "confining_pressure",
                                "breakage.internal_cohesion"};
  for (int k = 0; k < 4; ++k)
    if (path == order[k]) return k;
  return 4;
}

struct Group {
  std::string label;
  std::vector<std::size_t> members;  // configuration indices
};

// Groups of configurations equal in everything but `free_paths`, in the order of their first
// member; members in campaign order. The campaign's set names do not separate configurations
// (docs/model.md, "Campaign": the box-length set's fits include the L = 0.6 m runs of the strength and
// confinement sets, and those two sets together give four pressures at L = 0.6 m): a group's
// label starts with the names of the sets its members come from ("strength+confinement: ...").
std::vector<Group> group_by(const std::vector<AnalysisConfiguration>& cfgs,
                            const std::vector<std::map<std::string, std::string>>& flat,
                            const std::set<std::string>& varying, const std::set<std::string>& free_paths) {
  std::vector<Group> groups;
  std::vector<std::vector<std::string>> set_names;
  std::unordered_map<std::string, std::size_t> index;
  for (std::size_t i = 0; i < cfgs.size(); ++i) {
    std::string key;
    std::vector<std::pair<int, std::string>> shown;
    const auto size_it = flat[i].find("packing.size_class");
    const bool named_size = size_it != flat[i].end() && size_it->second != "custom";
    for (const auto& [path, value] : flat[i]) {
      if (free_paths.count(path)) continue;
      key += path + '=' + value + '\x1f';
      if (!varying.count(path)) continue;
      // Derived values add nothing to the label: block dimensions of a named size class, the
      // packing's copy of the material.
      if (named_size && path.rfind("packing.block.", 0) == 0 && path != "packing.block.thickness") continue;
      if (path.rfind("packing.engine.", 0) == 0) continue;
      std::string item = display_path(path) + "=" + value;
      if (std::find_if(shown.begin(), shown.end(), [&](const auto& e) { return e.second == item; }) == shown.end())
        shown.emplace_back(label_rank(path), std::move(item));
    }
    std::stable_sort(shown.begin(), shown.end(), [](const auto& x, const auto& y) { return x.first < y.first; });
    auto it = index.find(key);
    std::size_t g = 0;
    if (it == index.end()) {
      std::string joined;
      for (const auto& s : shown) joined += (joined.empty() ? "" : ", ") + s.second;
      g = groups.size();
      index.emplace(key, g);
      groups.push_back(Group{joined, {i}});
      set_names.emplace_back();
    } else {
      g = it->second;
      groups[g].members.push_back(i);
    }
    auto& names = set_names[g];
    if (std::find(names.begin(), names.end(), cfgs[i].group) == names.end()) names.push_back(cfgs[i].group);
  }
  for (std::size_t g = 0; g < groups.size(); ++g) {
    std::string prefix;
    for (const std::string& n : set_names[g])
      if (!n.empty()) prefix += (prefix.empty() ? "" : "+") + n;
    std::string& label = groups[g].label;
    if (!prefix.empty()) label = label.empty() ? prefix : prefix + ": " + label;
    if (label.empty()) label = "all";
  }
  return groups;
}

double quantity(const v1::RunResult& r, const std::string& name) {
  return name == "mean_shear_resistance" ? r.window().mean_shear_resistance() : r.window().max_shear_strength();
}

// The block width w of a configuration (packing.block.width, m); NaN when absent.
double block_width(const json& parameters) {
  const json* node = &parameters;
  for (const char* key : {"packing", "block", "width"}) {
    if (!node->is_object() || !node->contains(key)) return std::nan("");
    node = &(*node)[key];
  }
  return node->is_number() ? node->get<double>() : std::nan("");
}

// A fit the engine refused: reported with the engine's reason (never dropped silently).
void report_failed_fit(v1::CampaignAnalysis& out, const char* kind, const std::string& key, const std::string& quantity,
                       const rubble::Error& e) {
  v1::FailedFit* f = out.add_failed_fits();
  f->set_kind(kind);
  f->set_key(key);
  f->set_quantity(quantity);
  f->set_reason(e.what());
}

// One Mohr-Coulomb group's fit of one quantity, kept for the box-length study.
struct MohrRecord {
  std::string key;
  double box_length = 0.0;   // m
  double block_width = 0.0;  // m
  MohrCoulombFit fit;
};

// The parameters of every configuration flattened to path -> value, its block width (NaN when
// unknown), and the paths that vary across the campaign.
struct CampaignParameters {
  std::vector<std::map<std::string, std::string>> flat;
  std::vector<double> width;
  std::set<std::string> varying;
};
using MohrRecords = std::map<std::pair<std::vector<std::size_t>, std::string>, MohrRecord>;
const std::vector<std::string> kQuantities = {"mean_shear_resistance", "max_shear_strength"};

// Per configuration: the statistics of its succeeded runs.
void summarise_configurations(v1::CampaignAnalysis& out, const std::vector<AnalysisConfiguration>& cfgs) {
  for (const AnalysisConfiguration& c : cfgs) {
    v1::ConfigurationSummary* s = out.add_configurations();
    s->set_configuration(c.name);
    s->set_group(c.group);
    s->set_size(c.size);
    s->set_box_length(c.box_length);
    s->set_pressure(c.pressure);
    s->set_cohesion(c.cohesion);
    std::vector<double> sf, mf, msr, mss, be, before, during;
    for (const auto& [id, r] : c.results) {
      sf.push_back(r.window().mean_shear_force());
      mf.push_back(r.window().max_shear_force());
      msr.push_back(r.window().mean_shear_resistance());
      mss.push_back(r.window().max_shear_strength());
      be.push_back(static_cast<double>(r.breakage_events()));
      // Results stored before the split existed may not have it (their n is smaller).
      if (r.has_breakage_events_before_shearing() && r.has_breakage_events_during_shearing()) {
        before.push_back(static_cast<double>(r.breakage_events_before_shearing()));
        during.push_back(static_cast<double>(r.breakage_events_during_shearing()));
      }
    }
    set_statistic(s->mutable_mean_shear_force(), sf);
    set_statistic(s->mutable_max_shear_force(), mf);
    set_statistic(s->mutable_mean_shear_resistance(), msr);
    set_statistic(s->mutable_max_shear_strength(), mss);
    set_statistic(s->mutable_breakage_events(), be);
    set_statistic(s->mutable_breakage_events_before_shearing(), before);
    set_statistic(s->mutable_breakage_events_during_shearing(), during);
    s->set_succeeded(static_cast<int>(c.results.size()));
  }

}

CampaignParameters parameters_of(const std::vector<AnalysisConfiguration>& cfgs) {
  CampaignParameters out;
  std::vector<std::map<std::string, std::string>>& flat = out.flat;
  flat.resize(cfgs.size());
  std::vector<double>& width = out.width;
  width.assign(cfgs.size(), std::nan(""));
  for (std::size_t i = 0; i < cfgs.size(); ++i) {
    try {
      const json parameters = json::parse(cfgs[i].parameters_json);
      flatten(parameters, "", flat[i]);
      width[i] = block_width(parameters);
    } catch (const json::exception&) {
      flat[i].clear();
    }
  }
  std::set<std::string>& varying = out.varying;
  for (std::size_t i = 1; i < cfgs.size(); ++i) {
    for (const auto& [path, value] : flat[i]) {
      auto it = flat[0].find(path);
      if (it == flat[0].end() || it->second != value) varying.insert(path);
    }
  }
  return out;
}

// Mohr-Coulomb: τ = c_R + P tan φ_R over every succeeded run of the group. The fits are returned by
// (members, quantity) for the box-length study.
MohrRecords fit_mohr_coulomb_groups(v1::CampaignAnalysis& out, const std::vector<AnalysisConfiguration>& cfgs,
                                    const CampaignParameters& cp) {
  const auto& [flat, width, varying] = cp;
  const std::vector<std::string>& quantities = kQuantities;
  MohrRecords mohr_records;
  for (const Group& g : group_by(cfgs, flat, varying, {kPressurePath})) {
    for (const std::string& qn : quantities) {
      std::vector<double> p, tau;
      std::unordered_set<std::string> seen;
      std::set<double> pressures;
      for (std::size_t i : g.members) {
        for (const auto& [id, r] : cfgs[i].results) {
          if (!seen.insert(id).second) continue;
          const double y = quantity(r, qn);
          if (!std::isfinite(y)) continue;
          // A pressure that is not finite (the submission refuses one) is not dropped here:
          // the fit refuses it, and the refusal is reported in failed_fits.
          p.push_back(cfgs[i].pressure);
          tau.push_back(y);
          pressures.insert(cfgs[i].pressure);
        }
      }
      if (p.size() < 3 || pressures.size() < 2) continue;
      try {
        const MohrCoulombFit f = fit_mohr_coulomb(p, tau);
        v1::MohrCoulombFit* m = out.add_mohr_coulomb();
        m->set_key(g.label);
        m->set_quantity(qn);
        m->set_points(static_cast<int>(f.point_count));
        m->set_cohesion(f.cohesion);
        m->set_cohesion_se(f.cohesion_se);
        m->set_friction_angle(f.friction_angle);
        m->set_friction_angle_se(f.friction_angle_se);
        m->set_r_squared(f.r_squared);
        for (std::size_t i : g.members) m->add_configurations(cfgs[i].name);
        mohr_records[{g.members, qn}] = MohrRecord{g.label, cfgs[g.members.front()].box_length,
                                                   width[g.members.front()], f};
      } catch (const rubble::Error& e) {
        report_failed_fit(out, "mohr_coulomb", g.label, qn, e);
      }
    }
  }
  return mohr_records;
}

// Strength effect: y(c) = a − (a − b) exp(−c / c0), a = the c = ∞ mean.
void fit_strength_groups(v1::CampaignAnalysis& out, const std::vector<AnalysisConfiguration>& cfgs,
                         const CampaignParameters& cp) {
  const auto& [flat, width, varying] = cp;
  const std::vector<std::string>& quantities = kQuantities;
  for (const Group& g : group_by(cfgs, flat, varying, {kCohesionPath})) {
    for (const std::string& qn : quantities) {
      std::vector<double> inf_values, c, y;
      std::unordered_set<std::string> seen;
      std::set<double> cohesions;
      for (std::size_t i : g.members) {
        const double ci = cfgs[i].cohesion;
        for (const auto& [id, r] : cfgs[i].results) {
          if (!seen.insert(id).second) continue;
          const double v = quantity(r, qn);
          if (!std::isfinite(v)) continue;
          if (std::isinf(ci) && ci > 0) {
            inf_values.push_back(v);
          } else if (std::isfinite(ci) && ci > 0) {
            c.push_back(ci);
            y.push_back(v);
            cohesions.insert(ci);
          }
        }
      }
      if (inf_values.empty() || c.size() < 3 || cohesions.size() < 2) continue;
      double a = 0.0;
      for (double v : inf_values) a += v;
      a /= static_cast<double>(inf_values.size());
      if (!std::isfinite(a) || a == 0.0) continue;
      try {
        const StrengthEffectFit f = fit_strength_effect(c, y, a);
        v1::StrengthEffectFit* s = out.add_strength_effect();
        s->set_key(g.label);
        s->set_quantity(qn);
        s->set_points(static_cast<int>(f.point_count));
        s->set_a(f.a);
        s->set_b(f.b);
        s->set_b_se(f.b_se);
        s->set_c0(f.c0);
        s->set_c0_se(f.c0_se);
        s->set_converged(f.converged);
        for (std::size_t k = 0; k < c.size(); ++k) {
          s->add_cohesion(c[k]);
          s->add_normalised(y[k] / a);
        }
        for (std::size_t i : g.members) s->add_configurations(cfgs[i].name);
      } catch (const rubble::Error& e) {
        report_failed_fit(out, "strength_effect", g.label, qn, e);
      }
    }
  }
}

// Box length: c_R(x) = a − (a − b) exp(−k x) and φ_R(x) = intercept + slope x, x = L / w, over
// the Mohr-Coulomb fits of the configurations that differ only in L (and P).
void fit_box_length_families(v1::CampaignAnalysis& out, const std::vector<AnalysisConfiguration>& cfgs,
                             const CampaignParameters& cp, const MohrRecords& mohr_records) {
  const auto& [flat, width, varying] = cp;
  const std::vector<std::string>& quantities = kQuantities;
  for (const Group& family : group_by(cfgs, flat, varying, {kPressurePath, kBoxLengthPath})) {
    // The family's Mohr-Coulomb groups: its members split by box length, in campaign order.
    std::map<double, std::vector<std::size_t>> by_length;
    for (std::size_t i : family.members) by_length[cfgs[i].box_length].push_back(i);
    if (by_length.size() < 2) continue;
    for (const std::string& qn : quantities) {
      std::vector<const MohrRecord*> points;  // ascending L
      for (const auto& [length, members] : by_length) {
        const auto it = mohr_records.find({members, qn});
        if (it != mohr_records.end()) points.push_back(&it->second);
      }
      if (points.size() < 2) continue;
      const double w = points.front()->block_width;
      if (!(std::isfinite(w) && w > 0.0)) continue;
      std::vector<double> x, cohesion, friction;
      v1::BoxLengthFit* b = out.add_box_length_effect();
      b->set_key(family.label);
      b->set_quantity(qn);
      b->set_points(static_cast<int>(points.size()));
      b->set_block_width(w);
      for (const MohrRecord* m : points) {
        x.push_back(m->box_length / w);
        cohesion.push_back(m->fit.cohesion);
        friction.push_back(m->fit.friction_angle);
        b->add_box_length(m->box_length);
        b->add_x(x.back());
        b->add_cohesion(m->fit.cohesion);
        b->add_cohesion_se(m->fit.cohesion_se);
        b->add_friction_angle(m->fit.friction_angle);
        b->add_friction_angle_se(m->fit.friction_angle_se);
        b->add_mohr_coulomb_key(m->key);
      }
      if (points.size() >= 3) {
        try {
          const LineFit l = fit_line(x, friction);
          v1::BoxLengthFit::FrictionFit* f = b->mutable_friction_fit();
          f->set_intercept(l.intercept);
          f->set_intercept_se(l.intercept_se);
          f->set_slope(l.slope);
          f->set_slope_se(l.slope_se);
          f->set_r_squared(l.r_squared);
        } catch (const rubble::Error& e) {
          report_failed_fit(out, "box_length_friction", family.label, qn, e);
        }
      }
      if (points.size() >= 4) {
        try {
          const BoxLengthEffectFit e = fit_box_length_effect(x, cohesion);
          v1::BoxLengthFit::CohesionFit* f = b->mutable_cohesion_fit();
          f->set_a(e.a);
          f->set_a_se(e.a_se);
          f->set_b(e.b);
          f->set_b_se(e.b_se);
          f->set_k(e.k);
          f->set_k_se(e.k_se);
          f->set_residual_sd(e.residual_sd);
          f->set_converged(e.converged);
        } catch (const rubble::Error& e) {
          report_failed_fit(out, "box_length_cohesion", family.label, qn, e);
        }
      }
    }
  }
}

}  // namespace

v1::CampaignAnalysis analyse(const std::string& campaign_id, const std::vector<AnalysisConfiguration>& cfgs) {
  v1::CampaignAnalysis out;
  out.set_campaign_id(campaign_id);
  summarise_configurations(out, cfgs);
  const CampaignParameters cp = parameters_of(cfgs);
  const MohrRecords mohr = fit_mohr_coulomb_groups(out, cfgs, cp);
  fit_strength_groups(out, cfgs, cp);
  fit_box_length_families(out, cfgs, cp, mohr);
  return out;
}

}  // namespace rubble::service
