// The wire layer: proto ShearParameters <-> run-file TOML <-> engine parameters.
#include <cmath>
#include <cstring>
#include <limits>

#include <gtest/gtest.h>

#include "rubble/config.hpp"
#include "rubble/error.hpp"
#include "rubble/wire.hpp"
#include "expect_error.hpp"

namespace {

using namespace rubble;

using checks::error_of;

TEST(Wire, EmptyMessageIsTheRunFileDefaultsWithTheSeed) {
  const v1::ShearParameters p;
  const ShearRunParams r = wire::to_engine(p, 7, "cfg");
  ShearRunParams expected = parse_run_toml("", "x");
  expected.packing.seed = 7;
  EXPECT_EQ(to_canonical_json(r), to_canonical_json(expected));
}

TEST(Wire, EverySetFieldReachesTheEngineExactly) {
  v1::ShearParameters p;
  p.mutable_box()->set_length(1.2);
  p.mutable_particles()->set_size("large");
  p.mutable_packing()->set_porosity(0.1 + 0.2);  // 0.30000000000000004: must survive bit for bit
  p.mutable_material()->set_youngs_modulus(10e9);
  p.mutable_material()->set_friction_particle(0.25);
  p.mutable_breakage()->set_cohesion(std::numeric_limits<double>::infinity());
  p.mutable_breakage()->set_generation_limit(2);
  p.mutable_loading()->set_pressure(16450);
  p.mutable_loading()->set_mode("constant");
  p.mutable_loading()->set_lid_rotation("fixed");
  p.mutable_fidelity()->set_preset("smoke");
  p.mutable_fidelity()->set_shear_rate(0.1);
  p.mutable_output()->set_snapshot_interval(0.01);
  const ShearRunParams r = wire::to_engine(p, 3, "cfg");
  EXPECT_EQ(r.packing.box_length, 1.2);
  EXPECT_EQ(r.packing.block.width, 0.06);
  EXPECT_EQ(r.packing.seed, 3u);
  const double porosity = 0.1 + 0.2;
  EXPECT_EQ(std::memcmp(&r.packing.target_porosity, &porosity, sizeof porosity), 0);
  EXPECT_EQ(r.engine.youngs_modulus, 10e9);
  EXPECT_EQ(r.engine.friction_particle, 0.25);
  EXPECT_TRUE(std::isinf(r.breakage.internal_cohesion));
  EXPECT_EQ(r.breakage.generation_limit, 2);
  EXPECT_EQ(r.confining_pressure, 16450.0);
  EXPECT_EQ(r.load_mode, LoadMode::constant);
  EXPECT_EQ(r.lid_rotation, LidRotation::fixed);
  EXPECT_EQ(r.fidelity.preset, "smoke+custom");
  EXPECT_EQ(r.fidelity.shear_rate, 0.1);
  EXPECT_EQ(r.snapshot_interval, 0.01);
}

TEST(Wire, TomlTextRoundTripsThroughTheMessage) {
  const std::string text = R"([box]
length = 2.4
[particles]
size = "small"
[breakage]
cohesion = 250e3
[loading]
pressure = 22060
[fidelity]
preset = "fast"
)";
  const v1::ShearParameters p = wire::from_toml_text(text, "campaign.toml");
  EXPECT_TRUE(p.box().has_length());
  EXPECT_FALSE(p.box().has_height());
  EXPECT_EQ(p.loading().pressure(), 22060.0);  // a TOML integer where a number is expected
  ShearRunParams direct = parse_run_toml(text + "[packing]\nseed = 5\n", "x");
  EXPECT_EQ(to_canonical_json(wire::to_engine(p, 5, "c")), to_canonical_json(direct));
}

TEST(Wire, ErrorsNameTheFieldValueAndUnit) {
  v1::ShearParameters p;
  p.mutable_loading()->set_pressure(-5.0);
  std::string m = error_of([&] { wire::to_engine(p, 1, "strength/small"); });
  EXPECT_NE(m.find("strength/small"), std::string::npos) << m;
  EXPECT_NE(m.find("loading.pressure = -5 Pa"), std::string::npos) << m;
  EXPECT_EQ(m.find("(line"), std::string::npos) << m;  // lines of a text nobody wrote
  try {
    wire::to_engine(p, 1, "strength/small");
  } catch (const Error& e) {  // the data survive the wire layer; the line does not
    EXPECT_EQ(e.field(), "loading.pressure");
    EXPECT_EQ(e.unit(), "Pa");
    EXPECT_EQ(e.line(), 0u);
  }

  v1::ShearParameters q;
  q.mutable_loading()->set_pressure(std::nan(""));
  m = error_of([&] { wire::to_engine(q, 1, "c"); });
  EXPECT_NE(m.find("loading.pressure"), std::string::npos) << m;

  v1::ShearParameters s;
  s.mutable_particles()->set_size("huge");
  m = error_of([&] { wire::to_engine(s, 1, "c"); });
  EXPECT_NE(m.find("huge"), std::string::npos) << m;

  m = error_of([&] { wire::to_engine(v1::ShearParameters{}, std::uint64_t{1} << 63, "c"); });
  EXPECT_NE(m.find("packing seed = 9223372036854775808"), std::string::npos) << m;

  v1::ShearParameters t;
  t.mutable_fidelity()->set_preset("paper\"\n[run]\nthreads = 9");  // quoting cannot inject keys
  m = error_of([&] { wire::to_engine(t, 1, "c"); });
  EXPECT_NE(m.find("preset"), std::string::npos) << m;
}

TEST(Wire, CampaignTomlRejectsWhatAConfigurationMayNotSet) {
  EXPECT_NE(error_of([] { wire::from_toml_text("[loading]\npresure = 1.0\n", "f.toml"); }).find("loading.presure"),
            std::string::npos);
  EXPECT_NE(error_of([] { wire::from_toml_text("[lid]\nmass = 1.0\n", "f.toml"); }).find("[lid]"), std::string::npos);
  EXPECT_NE(error_of([] { wire::from_toml_text("[packing]\nseed = 3\n", "f.toml"); }).find("packing.seed"),
            std::string::npos);
  EXPECT_NE(error_of([] { wire::from_toml_text("[run]\nthreads = 3\n", "f.toml"); }).find("[run]"), std::string::npos);
  EXPECT_NE(error_of([] { wire::from_toml_text("[loading]\npressure = \"high\"\n", "f.toml"); }).find("a number"),
            std::string::npos);
  EXPECT_NE(error_of([] { wire::from_toml_text("[breakage]\ngeneration_limit = 2.5\n", "f.toml"); })
                .find("an integer"),
            std::string::npos);
  EXPECT_NE(error_of([] { wire::from_toml_text("[box\n", "f.toml"); }).find("syntax"), std::string::npos);
}

TEST(Wire, MergeLetsSetFieldsOfTheOverlayWin) {
  v1::ShearParameters base = wire::from_toml_text("[loading]\npressure = 5750\nlid_mass = 2.0\n[particles]\nsize = \"small\"\n", "a");
  const v1::ShearParameters over = wire::from_toml_text("[loading]\npressure = 11030\n[particles]\nsize = \"large\"\n", "b");
  wire::merge(base, over);
  EXPECT_EQ(base.loading().pressure(), 11030.0);
  EXPECT_EQ(base.loading().lid_mass(), 2.0);  // unset in the overlay: kept
  EXPECT_EQ(base.particles().size(), "large");
}

}  // namespace
