// rubble analysis CAMPAIGN [--format table|csv|json] [--part ...]
#include <fmt/format.h>

#include "commands.hpp"
#include "output.hpp"
#include "rubble/net/printable.hpp"
#include "rubble/error.hpp"

namespace rubble::client {
namespace {

std::string mean_sd(const v1::Statistic& s, const char* f) {
  if (s.n() == 0) return "-";
  return fmt::format(fmt::runtime(f), s.mean()) + " ± " + fmt::format(fmt::runtime(f), s.sd());
}

void print_configurations(const v1::CampaignAnalysis& a) {
  Table t({"configuration", "n", "S̄ (N)", "Sᵐ (N)", "τ̄_R (Pa)", "τ_Rᵐ (Pa)", "breakage", "events before",
           "events during"},
          {false, true, true, true, true, true, true, true, true});
  for (const auto& c : a.configurations())
    t.add({c.configuration(), fmt::format("{}", c.succeeded()), mean_sd(c.mean_shear_force(), "{:.2f}"),
           mean_sd(c.max_shear_force(), "{:.2f}"), mean_sd(c.mean_shear_resistance(), "{:.0f}"),
           mean_sd(c.max_shear_strength(), "{:.0f}"), mean_sd(c.breakage_events(), "{:.1f}"),
           mean_sd(c.breakage_events_before_shearing(), "{:.1f}"),
           mean_sd(c.breakage_events_during_shearing(), "{:.1f}")});
  t.print();
}

void print_mohr_coulomb(const v1::CampaignAnalysis& a) {
  Table t({"Mohr–Coulomb fit", "quantity", "points", "c_R (kPa)", "φ_R (°)", "R²"},
          {false, false, true, true, true, true});
  for (const auto& f : a.mohr_coulomb())
    t.add({f.key(), f.quantity(), fmt::format("{}", f.points()),
           fmt::format("{:.3f} ± {:.3f}", f.cohesion() / 1e3, f.cohesion_se() / 1e3),
           fmt::format("{:.2f} ± {:.2f}", f.friction_angle(), f.friction_angle_se()),
           fmt::format("{:.4f}", f.r_squared())});
  t.print();
}

void print_strength_effect(const v1::CampaignAnalysis& a) {
  Table t({"strength-effect fit", "quantity", "points", "a", "b", "c0 (kPa)", "converged"},
          {false, false, true, true, true, true, false});
  for (const auto& f : a.strength_effect())
    t.add({f.key(), f.quantity(), fmt::format("{}", f.points()), fmt::format("{:.4g}", f.a()),
           fmt::format("{:.4g} ± {:.2g}", f.b(), f.b_se()),
           fmt::format("{:.4g} ± {:.2g}", f.c0() / 1e3, f.c0_se() / 1e3), f.converged() ? "yes" : "no"});
  t.print();
}

// One row per box-length fit: c_R(x) = a − (a − b) e^(−k x) and φ_R(x) = intercept + slope x,
// x = L / w; "-" where there were too few box lengths for the fit.
void print_box_length(const v1::CampaignAnalysis& a) {
  Table t({"box-length fit", "quantity", "L / w", "c_R: a (kPa)", "b (kPa)", "k", "converged", "φ_R: intercept (°)",
           "slope (°)", "R²"},
          {false, false, false, true, true, true, false, true, true, true});
  for (const auto& f : a.box_length_effect()) {
    std::string xs;
    for (double x : f.x()) {
      if (!xs.empty()) xs += ',';
      xs += fmt::format("{:g}", x);
    }
    std::vector<std::string> row = {f.key(), f.quantity(), xs};
    if (f.has_cohesion_fit()) {
      const auto& c = f.cohesion_fit();
      row.insert(row.end(), {fmt::format("{:.4g} ± {:.2g}", c.a() / 1e3, c.a_se() / 1e3),
                             fmt::format("{:.4g} ± {:.2g}", c.b() / 1e3, c.b_se() / 1e3),
                             fmt::format("{:.4g} ± {:.2g}", c.k(), c.k_se()), c.converged() ? "yes" : "no"});
    } else {
      row.insert(row.end(), 4, "-");
    }
    if (f.has_friction_fit()) {
      const auto& l = f.friction_fit();
      row.insert(row.end(), {fmt::format("{:.2f} ± {:.2f}", l.intercept(), l.intercept_se()),
                             fmt::format("{:.4f} ± {:.4f}", l.slope(), l.slope_se()),
                             fmt::format("{:.4f}", l.r_squared())});
    } else {
      row.insert(row.end(), 3, "-");
    }
    t.add(row);
  }
  t.print();
}

void csv_configurations(const v1::CampaignAnalysis& a) {
  std::vector<std::string> header = {"configuration", "group", "size", "box_length", "pressure", "cohesion", "succeeded"};
  for (const char* q : {"mean_shear_force", "max_shear_force", "mean_shear_resistance", "max_shear_strength",
                        "breakage_events", "breakage_events_before_shearing", "breakage_events_during_shearing"})
    for (const char* s : {"_mean", "_sd", "_n"}) header.push_back(std::string(q) + s);
  fmt::print("{}", csv_line(header));
  for (const auto& c : a.configurations()) {
    std::vector<std::string> row = {c.configuration(), c.group(), c.size(), exact(c.box_length()),
                                    exact(c.pressure()), exact(c.cohesion()), fmt::format("{}", c.succeeded())};
    for (const v1::Statistic* s : {&c.mean_shear_force(), &c.max_shear_force(), &c.mean_shear_resistance(),
                                   &c.max_shear_strength(), &c.breakage_events(),
                                   &c.breakage_events_before_shearing(), &c.breakage_events_during_shearing()}) {
      row.push_back(exact(s->mean()));
      row.push_back(exact(s->sd()));
      row.push_back(fmt::format("{}", s->n()));
    }
    fmt::print("{}", csv_line(row));
  }
}

void csv_mohr_coulomb(const v1::CampaignAnalysis& a) {
  fmt::print("{}", csv_line({"key", "quantity", "points", "cohesion", "cohesion_se", "friction_angle",
                             "friction_angle_se", "r_squared"}));
  for (const auto& f : a.mohr_coulomb())
    fmt::print("{}", csv_line({f.key(), f.quantity(), fmt::format("{}", f.points()), exact(f.cohesion()),
                               exact(f.cohesion_se()), exact(f.friction_angle()), exact(f.friction_angle_se()),
                               exact(f.r_squared())}));
}

void csv_strength_effect(const v1::CampaignAnalysis& a) {
  fmt::print("{}", csv_line({"key", "quantity", "points", "a", "b", "b_se", "c0", "c0_se", "converged"}));
  for (const auto& f : a.strength_effect())
    fmt::print("{}", csv_line({f.key(), f.quantity(), fmt::format("{}", f.points()), exact(f.a()), exact(f.b()),
                               exact(f.b_se()), exact(f.c0()), exact(f.c0_se()), f.converged() ? "true" : "false"}));
}

// Empty cells where a fit is absent; the points (one per box length) are ';'-separated lists.
void csv_box_length(const v1::CampaignAnalysis& a) {
  fmt::print("{}", csv_line({"key", "quantity", "points", "block_width", "box_length", "x", "cohesion", "cohesion_se",
                             "friction_angle", "friction_angle_se", "a", "a_se", "b", "b_se", "k", "k_se",
                             "residual_sd", "converged", "friction_intercept", "friction_intercept_se",
                             "friction_slope", "friction_slope_se", "friction_r_squared"}));
  const auto list = [](const google::protobuf::RepeatedField<double>& v) {
    std::string s;
    for (double x : v) {
      if (!s.empty()) s += ';';
      s += exact(x);
    }
    return s;
  };
  for (const auto& f : a.box_length_effect()) {
    std::vector<std::string> row = {f.key(), f.quantity(), fmt::format("{}", f.points()), exact(f.block_width()),
                                    list(f.box_length()), list(f.x()), list(f.cohesion()), list(f.cohesion_se()),
                                    list(f.friction_angle()), list(f.friction_angle_se())};
    const std::vector<std::string> fits = box_length_fit_cells(f);
    row.insert(row.end(), fits.begin(), fits.end());
    fmt::print("{}", csv_line(row));
  }
}

}  // namespace

int analysis_command(Session& s, const std::string& campaign_id, const std::string& format_name,
                     const std::string& part) {
  const Format format = parse_format(format_name);
  if (part != "configurations" && part != "mohr_coulomb" && part != "strength_effect" && part != "box_length_effect")
    throw Error(ErrorCode::invalid_input,
                fmt::format("--part {} is not one of: configurations, mohr_coulomb, strength_effect, box_length_effect",
                            part));
  v1::GetAnalysisRequest request;
  request.set_id(campaign_id);
  const v1::CampaignAnalysis a = s.call(&v1::CampaignService::Stub::GetAnalysis, s.campaigns(), request);
  switch (format) {
    case Format::json: fmt::print("{}\n", to_json(a)); break;
    case Format::csv:
      if (part == "configurations") csv_configurations(a);
      if (part == "mohr_coulomb") csv_mohr_coulomb(a);
      if (part == "strength_effect") csv_strength_effect(a);
      if (part == "box_length_effect") csv_box_length(a);
      break;
    case Format::table:
      print_configurations(a);
      if (a.mohr_coulomb_size() > 0) {
        fmt::print("\n");
        print_mohr_coulomb(a);
      }
      if (a.strength_effect_size() > 0) {
        fmt::print("\n");
        print_strength_effect(a);
      }
      if (a.box_length_effect_size() > 0) {
        fmt::print("\n");
        print_box_length(a);
      }
      if (a.failed_fits_size() > 0) {
        fmt::print("\nfits not made (the points were there, the fit refused them):\n");
        for (const v1::FailedFit& f : a.failed_fits())
          fmt::print("  {} {} [{}]: {}\n", net::printable(f.kind()), net::printable(f.quantity()), net::printable(f.key()),
                     net::printable(f.reason()));
      }
      break;
  }
  return exit_ok;
}

}  // namespace rubble::client
