// The cost model (rubble/cost_model.hpp): particle-steps and core-seconds against the closed
// form of its own definition, the breakage check's interval, the classes, the calibration's
// JSON and its errors, and the threads of --threads auto.
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>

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
