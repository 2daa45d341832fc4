// Campaign files (client/src/campaign.cpp): the reference campaign expands to
// docs/model.md, "Campaign" exactly, the demo stays small, and malformed files are refused with
// messages that name the key and the line.
#include <cmath>
#include <fstream>
#include <initializer_list>
#include <map>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "rubble/campaign.hpp"
#include "rubble/config.hpp"
#include "rubble/error.hpp"
#include "rubble/wire.hpp"
#include "rubble/world.hpp"
#include "../unit/expect_error.hpp"

namespace {

using rubble::client::ExpandedCampaign;
using rubble::client::expand_campaign;
using rubble::client::load_campaign;

const std::string kCampaigns = RUBBLE_CAMPAIGNS_DIR;

const rubble::v1::Configuration* find(const ExpandedCampaign& c, const std::string& name) {
  for (const auto& conf : c.spec.configurations())
    if (conf.name() == name) return &conf;
  return nullptr;
}

rubble::ShearRunParams engine_of(const rubble::v1::Configuration& c, std::uint64_t seed = 1) {
  return rubble::wire::to_engine(c.parameters(), seed, c.name());
}

class Reference : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { campaign_ = new ExpandedCampaign(load_campaign(kCampaigns + "/prasanna2023.toml")); }
  static void TearDownTestSuite() { delete campaign_; }
  static const ExpandedCampaign& campaign() { return *campaign_; }

 private:
  static ExpandedCampaign* campaign_;
};
ExpandedCampaign* Reference::campaign_ = nullptr;

TEST_F(Reference, HasTheSizeOfSpecSection8) {
  const auto& c = campaign();
  EXPECT_EQ(c.spec.name(), "prasanna2023");
  EXPECT_EQ(c.spec.configurations_size(), 79);
  ASSERT_EQ(c.spec.packing_seeds_size(), 5);
  for (int i = 0; i < 5; ++i) EXPECT_EQ(c.spec.packing_seeds(i), static_cast<std::uint64_t>(i + 1));
  EXPECT_EQ(c.runs(), 395u);
  ASSERT_EQ(c.sets.size(), 4u);
  const std::map<std::string, std::size_t> expected = {{"strength", 36}, {"confinement", 8}, {"box_length", 32},
                                                       {"material", 3}};
  for (const auto& s : c.sets) EXPECT_EQ(s.configurations, expected.at(s.name)) << s.name;
  std::map<std::string, int> per_group;
  for (const auto& conf : c.spec.configurations()) ++per_group[conf.group()];
  for (const auto& [group, n] : expected) EXPECT_EQ(per_group[group], static_cast<int>(n)) << group;
}

TEST_F(Reference, ConfigurationsAreDistinctAndValid) {
  std::set<std::string> names, parameters;
  for (const auto& conf : campaign().spec.configurations()) {
    EXPECT_TRUE(names.insert(conf.name()).second) << "duplicate name " << conf.name();
    rubble::ShearRunParams p;
    ASSERT_NO_THROW(p = engine_of(conf)) << conf.name();
    EXPECT_TRUE(parameters.insert(rubble::to_canonical_json(p)).second) << "duplicate parameters " << conf.name();
    // The paper preset everywhere; the stiff material alone at a smaller Δt (see the file).
    if (p.engine.youngs_modulus > 1e9) {
      EXPECT_EQ(p.fidelity.preset, "paper+custom") << conf.name();
      EXPECT_EQ(p.fidelity.time_step, 4e-6) << conf.name();
    } else {
      EXPECT_EQ(p.fidelity.preset, "paper") << conf.name();
    }
    // Every configuration's Δt passes the engine's limit for its intact blocks.
    rubble::EngineParams e = p.engine;
    e.time_step = p.fidelity.time_step;
    rubble::PrismWorld probe(e);
    probe.add_particle(rubble::ConvexPolygon::box(0.0, 0.0, p.packing.block.width, p.packing.block.height),
                       p.packing.block.thickness);
    EXPECT_LE(p.fidelity.time_step, e.time_step_safety * probe.critical_time_step()) << conf.name();
  }
}

// The runs share packings: one per (size, L) and seed; the material study's own E and μ do not
// make new packings (a packing is made with the study's material).
TEST_F(Reference, SharesThirtyPackings) {
  std::set<std::string> packings, packing_kinds;
  for (const auto& conf : campaign().spec.configurations()) {
    for (std::uint64_t seed : campaign().spec.packing_seeds()) {
      const rubble::ShearRunParams p = engine_of(conf, seed);
      packings.insert(rubble::to_canonical_json(p.packing));
      packing_kinds.insert(p.packing.size_class + "/" + std::to_string(p.packing.box_length));
    }
  }
  EXPECT_EQ(packings.size(), 30u);
  EXPECT_EQ(campaign().distinct_packings, 30u);
  EXPECT_EQ(packing_kinds, (std::set<std::string>{"small/0.600000", "large/0.600000", "small/1.200000",
                                                  "small/1.800000", "small/2.400000", "small/3.000000"}));
}

TEST_F(Reference, SpotChecks) {
  const double inf = std::numeric_limits<double>::infinity();
  const auto* box = find(campaign(), "box_length/length=2.4/pressure=16450/cohesion=250000");
  ASSERT_NE(box, nullptr);
  EXPECT_EQ(box->group(), "box_length");
  const rubble::ShearRunParams b = engine_of(*box);
  EXPECT_EQ(b.packing.box_length, 2.4);
  EXPECT_EQ(b.packing.box_height, 0.4);
  EXPECT_EQ(b.confining_pressure, 16450.0);
  EXPECT_EQ(b.breakage.internal_cohesion, 250e3);
  EXPECT_EQ(b.packing.size_class, "small");
  EXPECT_EQ(b.packing.block.width, 0.030);

  const auto* strength = find(campaign(), "strength/size=large/pressure=11030/cohesion=inf");
  ASSERT_NE(strength, nullptr);
  const rubble::ShearRunParams s = engine_of(*strength);
  EXPECT_EQ(s.packing.size_class, "large");
  EXPECT_EQ(s.packing.box_length, 0.6);
  EXPECT_EQ(s.confining_pressure, 11030.0);
  EXPECT_EQ(s.breakage.internal_cohesion, inf);
  EXPECT_EQ(s.engine.friction_particle, 0.3);
  EXPECT_EQ(s.breakage.internal_friction, 0.75);

  const auto* confinement = find(campaign(), "confinement/size=small/pressure=22060/cohesion=250000");
  ASSERT_NE(confinement, nullptr);
  EXPECT_EQ(engine_of(*confinement).confining_pressure, 22060.0);

  const auto* stiff = find(campaign(), "material/youngs_modulus=10000000000/time_step=4e-06");
  ASSERT_NE(stiff, nullptr);
  const rubble::ShearRunParams e = engine_of(*stiff);
  EXPECT_EQ(e.engine.youngs_modulus, 10e9);
  EXPECT_EQ(e.engine.friction_particle, 0.3);
  EXPECT_EQ(e.confining_pressure, 5750.0);
  EXPECT_EQ(e.breakage.internal_cohesion, 250e3);
  EXPECT_EQ(e.packing.size_class, "small");

  const auto* weak = find(campaign(), "material/friction=0.25");
  ASSERT_NE(weak, nullptr);
  const rubble::ShearRunParams f = engine_of(*weak);
  EXPECT_EQ(f.breakage.internal_friction, 0.25);
  EXPECT_EQ(f.engine.friction_particle, 0.3);
  EXPECT_EQ(f.engine.friction_wall, 0.3);
  EXPECT_EQ(f.engine.youngs_modulus, 1e9);
  ASSERT_NE(find(campaign(), "material/friction=0.5"), nullptr);
}

// The engine parameters of a configuration as (JSON pointer, value) pairs of its canonical JSON.
std::map<std::string, nlohmann::json> flat_parameters(const rubble::v1::Configuration& c) {
  const nlohmann::json flat = nlohmann::json::parse(rubble::to_canonical_json(engine_of(c))).flatten();
  std::map<std::string, nlohmann::json> out;
  for (auto it = flat.begin(); it != flat.end(); ++it) out.emplace(it.key(), it.value());
  return out;
}

// The fields (JSON pointers) in which two configurations' engine parameters differ.
std::set<std::string> differing_fields(const rubble::v1::Configuration& a, const rubble::v1::Configuration& b) {
  const auto x = flat_parameters(a), y = flat_parameters(b);
  std::set<std::string> out;
  for (const auto& [k, v] : x)
    if (!y.count(k) || y.at(k) != v) out.insert(k);
  for (const auto& [k, v] : y)
    if (!x.count(k)) out.insert(k);
  return out;
}

// The material set of docs/model.md, "Campaign": the reference configuration (small,
// P = 5.75 kPa, c = 250 kPa, of the strength set) with one change each, the internal friction μ of
// the breakage criterion (docs/model.md, "Mohr-Coulomb criterion") at 0.25 and 0.50, and
// E = 10 GPa (with its own Δt); the contact friction μ_c stays 0.3 in all three.
TEST_F(Reference, MaterialSetChangesOneFieldOfTheReference) {
  const auto& c = campaign();
  EXPECT_EQ(c.spec.configurations_size(), 79);
  EXPECT_EQ(c.spec.packing_seeds_size(), 5);
  EXPECT_EQ(c.runs(), 395u);
  EXPECT_EQ(static_cast<std::size_t>(c.spec.configurations_size()) * static_cast<std::size_t>(c.spec.packing_seeds_size()),
            c.runs());

  const auto* reference = find(c, "strength/size=small/pressure=5750/cohesion=250000");
  ASSERT_NE(reference, nullptr);
  const rubble::ShearRunParams ref = engine_of(*reference);
  ASSERT_EQ(ref.packing.size_class, "small");
  ASSERT_EQ(ref.confining_pressure, 5750.0);
  ASSERT_EQ(ref.breakage.internal_cohesion, 250e3);

  std::vector<const rubble::v1::Configuration*> material;
  for (const auto& conf : c.spec.configurations())
    if (conf.group() == "material") material.push_back(&conf);
  ASSERT_EQ(material.size(), 3u);

  std::multiset<std::string> changes;  // "field=value" of each configuration's one change
  for (const auto* m : material) {
    const rubble::ShearRunParams p = engine_of(*m);
    EXPECT_EQ(p.packing.size_class, "small") << m->name();
    EXPECT_EQ(p.confining_pressure, 5750.0) << m->name();
    EXPECT_EQ(p.breakage.internal_cohesion, 250e3) << m->name();
    // μ_c, particle-particle and particle-wall, is the reference's (and that of
    // docs/model.md, "Parameters of the study").
    EXPECT_EQ(p.engine.friction_particle, ref.engine.friction_particle) << m->name();
    EXPECT_EQ(p.engine.friction_wall, ref.engine.friction_wall) << m->name();
    EXPECT_EQ(p.engine.friction_particle, 0.3) << m->name();
    EXPECT_EQ(p.engine.friction_wall, 0.3) << m->name();
    // Packings are shared with the reference (a packing is made with the study's material).
    EXPECT_EQ(rubble::to_canonical_json(p.packing), rubble::to_canonical_json(ref.packing)) << m->name();

    std::set<std::string> fields = differing_fields(*reference, *m);
    // The E case's own time step (and the preset label it makes custom) come with its one change.
    const bool stiff = fields.count("/engine/youngs_modulus") > 0;
    if (stiff) {
      EXPECT_EQ(p.fidelity.time_step, 4e-6) << m->name();
      EXPECT_EQ(p.fidelity.preset, "paper+custom") << m->name();
      for (auto it = fields.begin(); it != fields.end();) {
        const bool time_step = it->size() >= 10 && it->compare(it->size() - 10, 10, "/time_step") == 0;
        it = time_step || *it == "/fidelity/preset" ? fields.erase(it) : std::next(it);
      }
    }
    ASSERT_EQ(fields.size(), 1u) << m->name() << " differs from " << reference->name() << " in "
                                 << ::testing::PrintToString(fields);
    const std::string field = *fields.begin();
    const nlohmann::json value = flat_parameters(*m).at(field);
    changes.insert(field + "=" + value.dump());
    if (field == "/breakage/internal_friction") {
      EXPECT_EQ(p.breakage.internal_friction, value.get<double>()) << m->name();
    }
  }
  const std::multiset<std::string> expected = {"/breakage/internal_friction=0.25", "/breakage/internal_friction=0.5",
                                               "/engine/youngs_modulus=10000000000.0"};
  EXPECT_EQ(changes, expected) << ::testing::PrintToString(changes);
}

TEST(Demo, IsSmall) {
  const ExpandedCampaign c = load_campaign(kCampaigns + "/demo.toml");
  EXPECT_EQ(c.spec.configurations_size(), 4);
  EXPECT_EQ(c.runs(), 8u);
  EXPECT_EQ(c.distinct_packings, 2u);
  for (const auto& conf : c.spec.configurations()) {
    const rubble::ShearRunParams p = engine_of(conf);
    EXPECT_EQ(p.packing.size_class, "large");
    EXPECT_EQ(p.fidelity.preset, "smoke+custom");  // the preset with δ_max = 10 cm
    EXPECT_EQ(p.fidelity.max_shear_displacement, 0.1);
  }
}

// ---- refused files -------------------------------------------------------------------------

const char* kHeader = "name = \"bad\"\npacking_seeds = [1]\n";

void expect_error(const std::string& text, std::initializer_list<std::string_view> parts) {
  rubble::checks::expect_error([&] { expand_campaign(text, "bad.toml"); }, rubble::ErrorCode::invalid_input, parts);
}

TEST(BadCampaign, UnknownTopLevelKey) {
  expect_error(std::string(kHeader) + "priorty = 3\n[[set]]\nname = \"a\"\n[set.vary]\n\"loading.pressure\" = [1e3]\n",
               {"bad.toml", "unknown key priorty", "(line 3)"});
}

TEST(BadCampaign, UnknownKeyInSet) {
  expect_error(std::string(kHeader) + "[[set]]\nname = \"a\"\nvaries = 1\n", {"unknown key varies", "(line 5)"});
}

TEST(BadCampaign, UnknownKeyInDefaults) {
  expect_error(std::string(kHeader) + "[defaults.loading]\npresure = 5e3\n[[set]]\nname = \"a\"\n[set.vary]\n"
                                      "\"loading.pressure\" = [1e3]\n",
               {"unknown key loading.presure", "(line 4)"});
}

TEST(BadCampaign, UnknownFieldPathInVary) {
  expect_error(std::string(kHeader) + "[[set]]\nname = \"a\"\n[set.vary]\n\"loading.presure\" = [1e3, 2e3]\n",
               {"unknown key loading.presure", "(line 6)"});
  expect_error(std::string(kHeader) + "[[set]]\nname = \"a\"\n[set.vary]\n\"loads.pressure\" = [1e3]\n",
               {"unknown table [loads]", "(line 6)"});
  expect_error(std::string(kHeader) + "[[set]]\nname = \"a\"\n[set.vary]\npressure = [1e3]\n",
               {"vary key \"pressure\"", "table.key", "(line 6)"});
}

TEST(BadCampaign, EmptyVaryList) {
  expect_error(std::string(kHeader) + "[[set]]\nname = \"a\"\n[set.vary]\n\"loading.pressure\" = []\n",
               {"loading.pressure", "empty list", "(line 6)"});
}

TEST(BadCampaign, DuplicateNames) {
  const std::string set = "[[set]]\nname = \"a\"\n[set.vary]\n\"loading.pressure\" = [1e3]\n";
  expect_error(std::string(kHeader) + set + set, {"two sets are named \"a\"", "(line 8)"});
  expect_error(std::string(kHeader) + "[[set]]\nname = \"m\"\n[[set.cases]]\nname = \"x\"\nmaterial.friction_wall = 0.2\n"
                                      "[[set.cases]]\nname = \"x\"\nmaterial.friction_wall = 0.4\n",
               {"two configurations are named \"m/x\""});
  expect_error(std::string(kHeader) + "packing_seeds = [1]\n", {"TOML syntax error"});
  expect_error("name = \"bad\"\npacking_seeds = [1, 2, 1]\n", {"packing seed 1 is listed twice", "(line 2)"});
}

TEST(BadCampaign, OneFieldSpelledTwice) {
  expect_error(std::string(kHeader) + "[[set]]\nname = \"a\"\n[set.vary]\n\"loading.pressure\" = [1e3]\n"
                                      "loading.pressure = [2e3]\n",
               {"sets loading.pressure twice (also on line 6)", "(line 7)"});
  expect_error(std::string(kHeader) + "[defaults]\n\"box.length\" = 1.0\nbox.length = 2.0\n[[set]]\nname = \"a\"\n"
                                      "[set.vary]\n\"loading.pressure\" = [1e3]\n",
               {"[defaults] sets box.length twice", "(line 5)"});
}

TEST(BadCampaign, DuplicateParameters) {
  expect_error(std::string(kHeader) +
                   "[[set]]\nname = \"a\"\n[set.vary]\n\"loading.pressure\" = [1e3]\n"
                   "[[set]]\nname = \"b\"\n[set.vary]\n\"loading.pressure\" = [1000]\n",
               {"\"a/pressure=1000\" and \"b/pressure=1000\" have the same parameters"});
}

TEST(BadCampaign, OutOfRangeValueNamesTheCampaignLine) {
  expect_error(std::string(kHeader) + "[[set]]\nname = \"a\"\n[set.vary]\n\"loading.pressure\" = [1e3, -5]\n",
               {"configuration a/pressure=-5", "loading.pressure = -5 Pa", "(line 6)"});
}

TEST(BadCampaign, StructuralMistakes) {
  expect_error(std::string(kHeader) + "[[set]]\nname = \"a\"\n", {"exactly one of [set.vary]", "[[set.cases]]"});
  expect_error(std::string(kHeader), {"no [[set]]"});
  expect_error("packing_seeds = [1]\n[[set]]\nname = \"a\"\n[set.vary]\n\"loading.pressure\" = [1e3]\n",
               {"the campaign has no name"});
  expect_error("name = \"x\"\n[[set]]\nname = \"a\"\n[set.vary]\n\"loading.pressure\" = [1e3]\n",
               {"no packing_seeds"});
  expect_error(std::string(kHeader) + "[defaults.packing]\nseed = 4\n[[set]]\nname = \"a\"\n[set.vary]\n"
                                      "\"loading.pressure\" = [1e3]\n",
               {"packing.seed", "packing_seeds", "(line 4)"});
  expect_error(std::string(kHeader) + "[defaults.run]\nthreads = 4\n[[set]]\nname = \"a\"\n[set.vary]\n"
                                      "\"loading.pressure\" = [1e3]\n",
               {"[run]"});
  expect_error(std::string(kHeader) + "max_attempts = 0\n", {"max_attempts must be an integer in [1, 20]", "(line 3)"});
  expect_error(std::string(kHeader) + "priority = \"high\"\n", {"priority must be an integer", "(line 3)"});
  expect_error(std::string(kHeader) + "[defaults.loading]\npressure = [1e3]\n[[set]]\nname = \"a\"\n[set.vary]\n"
                                      "\"loading.pressure\" = [1e3]\n",
               {"loading.pressure in [defaults] is a list", "(line 4)"});
}

// Quoted and dotted spellings of a field path are the same field; products run in file order.
TEST(GoodCampaign, SpellingsAndOrder) {
  const ExpandedCampaign c = expand_campaign(std::string(kHeader) + "priority = 7\nmax_attempts = 5\n" +
                                                 "[[set]]\nname = \"s\"\n[set.vary]\n"
                                                 "loading.pressure = [1e3, 2e3]\n"
                                                 "\"breakage.cohesion\" = [inf, 1e5]\n",
                                             "good.toml");
  ASSERT_EQ(c.spec.configurations_size(), 4);
  EXPECT_EQ(c.spec.configurations(0).name(), "s/pressure=1000/cohesion=inf");
  EXPECT_EQ(c.spec.configurations(1).name(), "s/pressure=1000/cohesion=100000");
  EXPECT_EQ(c.spec.configurations(2).name(), "s/pressure=2000/cohesion=inf");
  EXPECT_EQ(c.spec.configurations(3).name(), "s/pressure=2000/cohesion=100000");
  EXPECT_EQ(c.distinct_packings, 1u);
  EXPECT_EQ(c.spec.priority(), 7);
  EXPECT_EQ(c.spec.max_attempts(), 5);
  EXPECT_EQ(c.spec.configurations(0).group(), "s");
}

}  // namespace
