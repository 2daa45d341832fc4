// The cost model (rubble/cost_model.hpp): particle-steps and core-seconds against the closed
// form of its own definition, the breakage check's interval, the classes, the calibration's
// JSON and its errors, and the threads of --threads auto.
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include "rubble/config.hpp"
#include "rubble/cost_model.hpp"
#include "rubble/error.hpp"

namespace rubble {
namespace {

CostRates rates(double ns_shear, double growth) {
  CostRates r;
  r.porosity = 0.2;
  r.growth_per_metre = growth;
  r.before_shearing_time = 0.5;
  r.ns_before_shearing = 100.0;
  r.ns_shearing = ns_shear;
  r.packing_steps = 2.0e5;
  r.ns_packing = 50.0;
  return r;
}

CostCalibration calibration() {
  CostCalibration c;
  c.host = "test";
  c.polyhedron_factor = 10.0;
  c.packing_length_exponent = 0.38;
  c.classes["small/breaking"] = rates(300.0, 0.5);
  c.classes["small/intact"] = rates(200.0, 0.0);
  c.classes["large/breaking"] = rates(400.0, 1.0);
  c.classes["large/intact"] = rates(250.0, 0.0);
  return c;
}

ShearRunParams run(const char* toml) { return parse_run_toml(toml, "test"); }

TEST(CostModel, ParticleStepsAndSecondsFollowTheModel) {
  const CostCalibration c = calibration();
  const ShearRunParams p = run("[breakage]\ncohesion = 250e3\n[fidelity]\npreset = \"paper\"\n");
  const RunCost r = estimate_run(p, c);
  EXPECT_EQ(r.cost_class, "small/breaking");
  // N0 = (1 - phi) L H t / (w h t) = 0.8 * 0.6 * 0.4 / (0.03 * 0.02)
  const double n0 = 0.8 * 0.6 * 0.4 / (0.03 * 0.02);
  EXPECT_NEAR(r.particles, n0, 1e-9 * n0);
  const double dt = 5e-6;
  EXPECT_NEAR(r.particle_steps_before, n0 * 0.5 / dt, 1e-6 * r.particle_steps_before);
  const double mean = n0 * (1.0 + 0.5 * 0.5 * 0.4);
  EXPECT_NEAR(r.mean_particles, mean, 1e-9 * mean);
  const double shear_steps = mean * 0.4 / (0.02 * dt);
  EXPECT_NEAR(r.particle_steps_shearing, shear_steps, 1e-6 * shear_steps);
  EXPECT_NEAR(r.core_seconds(), 1e-9 * (100.0 * n0 * 0.5 / dt + 300.0 * shear_steps), 1e-6 * r.core_seconds());
}

TEST(CostModel, LengthRateStepAndIntervalScaleTheCost) {
  const CostCalibration c = calibration();
  const RunCost base = estimate_run(run("[breakage]\ncohesion = 250e3\n"), c);
  // Twice the box: twice the blocks and the cost.
  const RunCost longer = estimate_run(run("[box]\nlength = 1.2\n[breakage]\ncohesion = 250e3\n"), c);
  EXPECT_NEAR(longer.particles / base.particles, 2.0, 1e-12);
  EXPECT_NEAR(longer.core_seconds() / base.core_seconds(), 2.0, 1e-12);
  // With a cost factor of 1.6 at 3 m: at 1.8 m, halfway, every ns is 1.3 x (both classes).
  CostCalibration grown = c;
  grown.classes["small/breaking"].factor_at_3m = 1.6;
  grown.classes["small/intact"].factor_at_3m = 1.6;
  const ShearRunParams p18 = run("[box]\nlength = 1.8\n[breakage]\ncohesion = 250e3\n");
  EXPECT_NEAR(estimate_run(p18, grown).core_seconds() / estimate_run(p18, c).core_seconds(), 1.3, 1e-12);
  // 2.5x the shearing rate: 1/2.5 of the shearing steps.
  const RunCost fast = estimate_run(run("[breakage]\ncohesion = 250e3\n[fidelity]\npreset = \"fast\"\n"), c);
  EXPECT_NEAR(base.particle_steps_shearing / fast.particle_steps_shearing, 2.5, 1e-12);
  // The breakage check every 4 steps: ns = 200 + (300 - 200) / 4 while shearing.
  const RunCost sparse =
      estimate_run(run("[breakage]\ncohesion = 250e3\n[fidelity]\nbreakage_check_interval = 4\n"), c);
  EXPECT_NEAR(sparse.seconds_shearing / sparse.particle_steps_shearing, 1e-9 * 225.0, 1e-18);
  // No breakage: the intact class, no growth.
  const RunCost intact = estimate_run(run("[box]\nlength = 0.6\n"), c);
  EXPECT_EQ(intact.cost_class, "small/intact");
  EXPECT_DOUBLE_EQ(intact.mean_particles, intact.particles);
  EXPECT_NEAR(intact.seconds_shearing / intact.particle_steps_shearing, 1e-9 * 200.0, 1e-18);
  // Large blocks: their own class; polyhedron mode at the factor.
  EXPECT_EQ(estimate_run(run("[particles]\nsize = \"large\"\n"), c).cost_class, "large/intact");
  const RunCost poly = estimate_run(run("[fidelity]\nmode = \"polyhedron\"\n"), c);
  EXPECT_NEAR(poly.core_seconds() / intact.core_seconds(), 10.0, 1e-12);
}

TEST(CostModel, CohesionTableScalesABreakingRunAndInterpolatesInLogC) {
  CostCalibration c = calibration();
  CostRates& b = c.classes["small/breaking"];
  b.by_cohesion = {CohesionPoint{.cohesion = 10e3, .particle_steps_before = 4.0, .particles_at_shearing = 3.0,
                                 .growth_per_metre = 2.0, .ns_before_shearing = 1.5, .ns_shearing = 2.0},
                   CohesionPoint{.cohesion = 250e3, .growth_per_metre = 0.5}};  // the class itself, its own g
  const double n0 = 0.8 * 0.6 * 0.4 / (0.03 * 0.02), dt = 5e-6;
  // At the table's weak end (and below it): every factor applies.
  for (const char* cohesion : {"10e3", "1e3"}) {
    const RunCost r = estimate_run(run(fmt::format("[breakage]\ncohesion = {}\n", cohesion).c_str()), c);
    EXPECT_NEAR(r.particle_steps_before, 4.0 * n0 * 0.5 / dt, 1e-6 * r.particle_steps_before) << cohesion;
    EXPECT_NEAR(r.mean_particles, n0 * (3.0 + 0.5 * 2.0 * 0.4), 1e-9 * n0) << cohesion;
    // ns: the intact rate plus the breaking excess, the breaking rate scaled (100 x 1.5, 300 x 2).
    EXPECT_NEAR(r.seconds_before / r.particle_steps_before, 1e-9 * 150.0, 1e-18) << cohesion;
    EXPECT_NEAR(r.seconds_shearing / r.particle_steps_shearing, 1e-9 * 600.0, 1e-18) << cohesion;
  }
  // The mean count is capped at 2^generation_limit pieces a block: g = 100 per metre would give
  // 3 + 20 blocks' worth at 0.4 m, a block makes at most 8 (limit 3) or 2 (limit 1).
  b.by_cohesion[0].growth_per_metre = 100.0;
  EXPECT_NEAR(estimate_run(run("[breakage]\ncohesion = 10e3\n"), c).mean_particles, 8.0 * n0, 1e-9 * n0);
  EXPECT_NEAR(estimate_run(run("[breakage]\ncohesion = 10e3\ngeneration_limit = 1\n"), c).mean_particles, 2.0 * n0,
              1e-9 * n0);
  b.by_cohesion[0].growth_per_metre = 2.0;
  // At and above the reference: the class as it is without a table.
  CostCalibration plain = calibration();
  for (const char* cohesion : {"250e3", "500e3"}) {
    const ShearRunParams p = run(fmt::format("[breakage]\ncohesion = {}\n", cohesion).c_str());
    EXPECT_DOUBLE_EQ(estimate_run(p, c).core_seconds(), estimate_run(p, plain).core_seconds()) << cohesion;
  }
  // Halfway in ln c (c = sqrt(10 x 250) kPa = 50 kPa): halfway between the factors.
  const CohesionPoint mid = at_cohesion(b, 50e3);
  EXPECT_NEAR(mid.particles_at_shearing, 2.0, 1e-12);
  EXPECT_NEAR(mid.ns_shearing, 1.5, 1e-12);
  EXPECT_NEAR(mid.growth_per_metre, 1.25, 1e-12);
  // An intact run ignores its breaking class's table.
  EXPECT_DOUBLE_EQ(estimate_run(run("[box]\nlength = 0.6\n"), c).core_seconds(),
                   estimate_run(run("[box]\nlength = 0.6\n"), plain).core_seconds());
  // At a point of the table: that point exactly.
  EXPECT_EQ(at_cohesion(b, 10e3).ns_shearing, 2.0);
  // Without the class's own point the table ends towards the class at 250 kPa.
  CostRates shorter = b;
  shorter.by_cohesion.pop_back();
  EXPECT_NEAR(at_cohesion(shorter, 50e3).ns_shearing, 1.5, 1e-12);
  EXPECT_EQ(at_cohesion(shorter, 300e3).ns_shearing, 1.0);
  // A calibration file without tables (written before them) takes the built-in ones.
  {
    CostCalibration old = c;
    for (auto& [key, rates] : old.classes) rates.by_cohesion.clear();
    const std::string path = (std::filesystem::temp_directory_path() / "rubble-test-cost-old.json").string();
    write_calibration(path, old);
    const CostCalibration read = read_calibration(path);
    std::filesystem::remove(path);
    EXPECT_EQ(read.classes.at("small/breaking").by_cohesion.size(),
              builtin_calibration().classes.at("small/breaking").by_cohesion.size());
    EXPECT_FALSE(read.classes.at("small/breaking").by_cohesion.empty());
  }
  // The table survives JSON; a table out of order is refused with the field named.
  const CostCalibration back = calibration_from_json(to_json(c), "mem");
  ASSERT_EQ(back.classes.at("small/breaking").by_cohesion.size(), 2U);
  EXPECT_EQ(back.classes.at("small/breaking").by_cohesion[0].ns_shearing, 2.0);
  EXPECT_TRUE(back.classes.at("small/intact").by_cohesion.empty());
  std::swap(b.by_cohesion[0], b.by_cohesion[1]);
  try {
    calibration_from_json(to_json(c), "cal.json");
    FAIL() << "no error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("classes.small/breaking.by_cohesion[1].cohesion' = 10000 Pa"), std::string::npos)
        << e.what();
  }
}

TEST(CostModel, BuiltInCohesionTablesPriceAWeakIceDearer) {
  // The weak ice of the strength set (c = 10 kPa) costs more per run than c = 250 kPa (measured:
  // most blocks break during the release), in both sizes; c = ∞ less.
  const CostCalibration c = builtin_calibration();
  for (const char* size : {"small", "large"}) {
    auto cost = [&](const char* cohesion) {
      return estimate_run(run(fmt::format("[particles]\nsize = \"{}\"\n[breakage]\ncohesion = {}\n[fidelity]\n"
                                          "preset = \"paper\"\n", size, cohesion).c_str()), c)
          .core_seconds();
    };
    EXPECT_GT(cost("10e3"), 2.0 * cost("250e3")) << size;
    EXPECT_GT(cost("50e3"), cost("250e3")) << size;
    EXPECT_LT(cost("inf"), cost("250e3")) << size;
  }
}

TEST(CostModel, PackingsAreCountedFromTheBlocksDeposited) {
  const CostCalibration c = calibration();
  const ShearRunParams p = run("[box]\nlength = 1.8\n");
  const PackingCost k = estimate_packing(p.packing, c);
  EXPECT_EQ(k.blocks, p.packing.block_count());
  EXPECT_NEAR(k.particle_steps, k.blocks * 2.0e5 * std::pow(3.0, 0.38), 1e-6 * k.particle_steps);
  EXPECT_NEAR(k.core_seconds, 1e-9 * 50.0 * k.particle_steps, 1e-12);
}

TEST(CostModel, CalibrationRoundTripsAndBadFilesNameTheField) {
  const CostCalibration c = calibration();
  const CostCalibration back = calibration_from_json(to_json(c), "mem");
  ASSERT_EQ(back.classes.size(), 4U);
  EXPECT_EQ(back.host, "test");
  EXPECT_EQ(back.classes.at("large/breaking").ns_shearing, 400.0);
  EXPECT_EQ(back.classes.at("small/breaking").growth_per_metre, 0.5);
  const RunCost a = estimate_run(run("[breakage]\ncohesion = 50e3\n"), c);
  const RunCost b = estimate_run(run("[breakage]\ncohesion = 50e3\n"), back);
  EXPECT_EQ(a.core_seconds(), b.core_seconds());

  auto message = [](const std::string& text) {
    try {
      calibration_from_json(text, "cal.json");
    } catch (const Error& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_NE(message("{").find("cal.json is not JSON"), std::string::npos);
  EXPECT_NE(message(R"({"format": "other"})").find("'format' must be"), std::string::npos);
  std::string text = to_json(c);
  const std::string bad = text.replace(text.find("\"ns_shearing\": 400"), 18, "\"ns_shearing\": -4");
  EXPECT_NE(message(bad).find("classes.large/breaking.ns_shearing' = -4 must be finite and >= 0"), std::string::npos)
      << message(bad);
  // A class the model needs and the calibration lacks: named.
  CostCalibration partial = c;
  partial.classes.erase("large/intact");
  try {
    estimate_run(run("[particles]\nsize = \"large\"\n"), partial);
    FAIL() << "no error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("class 'large/intact'"), std::string::npos) << e.what();
  }
  // Written atomically, read back.
  const std::string path = (std::filesystem::temp_directory_path() / "rubble-test-cost.json").string();
  write_calibration(path, c);
  EXPECT_EQ(read_calibration(path).classes.at("small/intact").ns_shearing, 200.0);
  EXPECT_FALSE(std::filesystem::exists(path + ".tmp"));
  std::filesystem::remove(path);
}

TEST(CostModel, BuiltInCalibrationPricesEveryClassOfTheStudy) {
  const CostCalibration c = builtin_calibration();
  for (const char* key : {"small/breaking", "small/intact", "large/breaking", "large/intact"}) {
    ASSERT_TRUE(c.classes.count(key)) << key;
    EXPECT_GT(c.classes.at(key).ns_shearing, 0.0) << key;
  }
  // Breaking costs more per particle-step than its intact twin.
  EXPECT_GT(c.classes.at("small/breaking").ns_shearing, c.classes.at("small/intact").ns_shearing);
}

TEST(CostModel, AutoThreadsGrowWithTheSceneUpToTheCores) {
  EXPECT_EQ(auto_threads(65, 16), 1);
  EXPECT_EQ(auto_threads(kParticlesPerThread - 1, 16), 1);
  EXPECT_EQ(auto_threads(kParticlesPerThread, 16), 1);
  EXPECT_EQ(auto_threads(2 * kParticlesPerThread, 16), 2);
  EXPECT_EQ(auto_threads(1870, 2), 2);
  EXPECT_EQ(auto_threads(100000, 16), 16);
  EXPECT_EQ(auto_threads(100000, 0), 1);
  EXPECT_GE(available_cores(), 1);
}

}  // namespace
}  // namespace rubble
