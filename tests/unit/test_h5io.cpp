// HDF5 packing and run files (rubble/h5io.hpp): a packing survives the round trip bit for bit,
// a run's summary reads back value for value, and every failure (no directory, a directory in
// the way, a missing or foreign file, bad input) throws a named error and leaves no file, not
// even a temporary one.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <numbers>
#include <sstream>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <unistd.h>

#include "rubble/error.hpp"
#include "rubble/h5io.hpp"
#include "rubble/polyhedron_mode.hpp"
#include "rubble/rng.hpp"
#include "rubble/version.hpp"
#include "expect_error.hpp"
#include "rubble/config.hpp"

using namespace rubble;
namespace fs = std::filesystem;

namespace {

// A fresh directory per test, removed afterwards.
class H5io : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() /
           (std::string("rubble_h5io_") + std::to_string(::getpid()) + "_" + info->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string path(const std::string& name) const { return (dir_ / name).string(); }
  // Names of what is in the directory, sorted, to show leftovers in a failure message.
  std::string listing() const {
    std::vector<std::string> names;
    for (const auto& entry : fs::directory_iterator(dir_)) names.push_back(entry.path().filename().string());
    std::sort(names.begin(), names.end());
    std::string out;
    for (const auto& n : names) out += n + " ";
    return out;
  }

  fs::path dir_;
};

bool same_bits(double a, double b) { return std::memcmp(&a, &b, sizeof a) == 0; }

bool same_bits(const Vec2& a, const Vec2& b) { return same_bits(a.x(), b.x()) && same_bits(a.y(), b.y()); }

// Values that a careless writer (text, float, rounding) would not bring back.
const std::vector<double> awkward = {
    0.1 + 0.2, 1e-300, -0.0, 5e-324, 1.0 / 3.0, -1e300, std::numbers::pi, 0x1.fffffffffffffp-1};

// An irregular convex polygon: sorted random angles around (cx, cy) on an ellipse.
std::vector<Vec2> irregular_polygon(Rng& rng, int vertices, double cx, double cy) {
  std::vector<double> angles;
  for (int k = 0; k < vertices; ++k)
    angles.push_back(2.0 * std::numbers::pi * (k + rng.uniform(0.1, 0.9)) / vertices);
  std::vector<Vec2> out;
  for (const double a : angles) out.emplace_back(cx + 0.02 * std::cos(a), cy + 0.013 * std::sin(a));
  return out;
}

Packing synthetic_packing() {
  Rng rng(20240611);
  Packing p;
  p.params.seed = 987654321987654321ULL;
  p.params.target_porosity = 0.1 + 0.2;
  for (int k = 0; k < 7; ++k) {
    PackedParticle particle;
    particle.vertices = irregular_polygon(rng, 3 + k % 5, rng.uniform(0.0, 0.6), rng.uniform(0.0, 0.2));
    particle.velocity = Vec2(awkward[k % awkward.size()], rng.uniform(-1.0, 1.0));
    particle.angular_velocity = awkward[(k + 3) % awkward.size()];
    p.particles.push_back(particle);
  }
  p.particles[0].vertices[1].x() = 0.1 + 0.2;  // still convex: a tiny move of one vertex
  p.porosity = 0.1 + 0.2;
  p.surface_height = 1e-300;
  p.porosity_after_deposition = -0.0;
  p.deposition_time = rng.uniform();
  p.vibration_time = 5e-324;
  p.settle_time = std::nextafter(2.0, 3.0);
  p.rest_time = 0.37;
  p.rest_speed = 9.5e-5;
  p.rest_releases = 3;
  p.rest_drift = 2.5e-5;
  p.blocks_placed = 90;
  p.blocks_removed = 83;
  p.reached_target = true;
  p.steps = std::numeric_limits<std::uint64_t>::max();
  p.particle_steps = 1234567890123ULL;
  return p;
}

ShearRunSummary distinct_summary() {
  ShearRunSummary s;
  s.window = {.window = 0.3,
              .sample_count = 31,
              .mean_shear_force = 101.5,
              .max_shear_force = 180.25,
              .mean_shear_resistance = 4.2e3,
              .max_shear_strength = 7.5e3};
  s.breakage_events = 3;
  s.breakage_events_before_shearing = 1;
  s.breakage_events_during_shearing = 2;
  s.initial_particles = 40;
  s.final_particles = 43;
  s.porosity = 0.1 + 0.2;
  s.lid_height_consolidated = 0.301;
  s.porosity_consolidated = 0.287;
  s.dilation = -1e-300;
  s.time_step = 5e-6;
  s.critical_time_step = 2.5e-5;
  s.release_time = 0.03;
  s.consolidation_time = 0.07;
  s.shear_start_time = 0.1 + 0.2;
  s.fragment_time_step = "mass_scaling";
  s.steps = 100001;
  s.particle_steps = 4000040;
  s.engine = {.steps = 100002,
              .particle_steps = 4000041,
              .neighbour_rebuilds = 77,
              .pair_tests = 9000001,
              .contact_evaluations = 3000003};
  s.breakage = {.passes = 11,
                .particle_checks = 12,
                .candidates = 13,
                .skipped_few_contacts = 14,
                .skipped_generation = 15,
                .splits = 16,
                .refused_planes = 17,
                .refused_time_step = 18,
                .refused_failures = 19,
                .time_step_reductions = 20,
                .mass_scaled_fragments = 21,
                .added_mass = 0.1 + 0.7,
                .smallest_time_step = 4.5e-6};
  s.breakage.sliver_planes = 22;
  return s;
}

ParticleSnapshot synthetic_snapshot(Rng& rng, int particles, double time, double delta) {
  ParticleSnapshot s;
  s.time = time;
  s.shear_displacement = delta;
  s.vertex_offset.push_back(0);
  for (int k = 0; k < particles; ++k) {
    const auto outline = irregular_polygon(rng, 4 + k % 3, 0.05 * k, 0.1);
    s.vertices.insert(s.vertices.end(), outline.begin(), outline.end());
    s.vertex_offset.push_back(static_cast<std::uint32_t>(s.vertices.size()));
    s.id.push_back(static_cast<std::uint64_t>(k) * 3);
    s.generation.push_back(k % 2);
    s.position.emplace_back(0.05 * k, 0.1);
    s.velocity.emplace_back(rng.uniform(-1, 1), rng.uniform(-1, 1));
    s.angular_velocity.push_back(rng.uniform(-5, 5));
    s.mean_stress.push_back(rng.uniform(0, 1e5));
  }
  // Two walls as rectangles.
  s.boundary_offset = {0};
  for (const double x : {-0.02, 0.6}) {
    for (const Vec2& v : {Vec2(x, 0), Vec2(x + 0.02, 0), Vec2(x + 0.02, 0.4), Vec2(x, 0.4)})
      s.boundary_vertices.push_back(v);
    s.boundary_offset.push_back(static_cast<std::uint32_t>(s.boundary_vertices.size()));
  }
  return s;
}

ShearRunResult synthetic_run(bool with_snapshots) {
  Rng rng(42);
  ShearRunResult r;
  r.params.packing.seed = 77;
  r.params.fidelity.preset = "smoke";
  ShearSeries& s = r.series;
  for (int k = 0; k < 50; ++k) {
    const double delta = 0.001 * (k + 1);
    s.shear_displacement.push_back(delta);
    s.time.push_back(delta / 0.02);
    s.shear_force.push_back(100.0 + rng.uniform(-10, 10));
    s.shear_area.push_back((0.6 - delta) * 0.04);
    s.shear_stress.push_back(s.shear_force.back() / s.shear_area.back());
    s.normal_load.push_back(138.0);
    s.lid_height.push_back(0.3 + 1e-5 * k);
    s.lid_rotation.push_back(1e-4 * std::sin(k));
    s.floor_force.push_back(150.0 + k);
    s.kinetic_energy.push_back(1e-3 * rng.uniform());
    s.max_overlap.push_back(1e-5 * rng.uniform());
    s.particle_count.push_back(40 + static_cast<std::uint64_t>(k / 17));
    s.breakage_count.push_back(static_cast<std::uint64_t>(k / 17));
  }
  for (int e = 0; e < 3; ++e) {
    BreakageEvent<PrismMode> event;
    event.time = 0.5 * (e + 1);
    event.shear_displacement = 0.01 * (e + 1);
    event.parent_id = 5 + e;
    event.parent_generation = e;
    event.fragment_ids[0] = 5 + e;
    event.fragment_ids[1] = 40 + e;
    event.plane_point = Vec2(0.1 * e, 0.2);
    event.plane_end = Vec2(0.1 * e + 0.01, 0.21);
    event.plane_normal = Vec2(std::sqrt(0.5), -std::sqrt(0.5));
    event.shear_stress = 1.5e5;
    event.normal_stress = -2e4;
    event.failure = 1e3 * e;
    event.contact_particle = e == 1 ? -1 : 9;
    event.contact_boundary = e == 1 ? 3 : -1;
    r.events.push_back(event);
  }
  if (with_snapshots) {
    r.snapshots.push_back(synthetic_snapshot(rng, 5, 0.05, 0.001));
    r.snapshots.push_back(synthetic_snapshot(rng, 6, 0.10, 0.002));
  }
  r.summary = distinct_summary();
  return r;
}

RunMeta synthetic_meta() {
  RunMeta m;
  m.parameters_json = R"({"confining_pressure":5750.0,"note":"ünïcödé \"quoted\""})";
  m.fidelity_json = R"({"preset":"smoke"})";
  m.host = "test-host";
  m.started = "2024-06-11T12:00:00Z";
  m.wall_time = 12.5;
  m.particle_steps_per_second = 3.25e6;
  m.threads = 2;
  return m;
}

std::string read_text(const std::string& path) {
  std::ifstream in(path);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// Runs f, expects Error with `code` whose message contains every one of `parts`.
using checks::expect_error;

}  // namespace

// ---- Packing -------------------------------------------------------------------------------

TEST_F(H5io, PackingRoundTripIsBitIdentical) {
  Packing written = synthetic_packing();
  written.params.size_class = "large";
  const std::string json = to_canonical_json(written.params);
  write_packing(path("packing.h5"), written, json);
  EXPECT_FALSE(fs::exists(path("packing.h5.tmp")));

  std::string json_read;
  const Packing read = read_packing(path("packing.h5"), &json_read);
  EXPECT_EQ(json_read, json);
  ASSERT_EQ(read.particles.size(), written.particles.size());
  for (std::size_t k = 0; k < written.particles.size(); ++k) {
    const auto& a = written.particles[k];
    const auto& b = read.particles[k];
    ASSERT_EQ(a.vertices.size(), b.vertices.size()) << "particle " << k;
    for (std::size_t v = 0; v < a.vertices.size(); ++v)
      EXPECT_TRUE(same_bits(a.vertices[v], b.vertices[v])) << "particle " << k << " vertex " << v;
    EXPECT_TRUE(same_bits(a.velocity, b.velocity)) << "particle " << k;
    EXPECT_TRUE(same_bits(a.angular_velocity, b.angular_velocity)) << "particle " << k;
  }
  EXPECT_TRUE(same_bits(read.porosity, written.porosity));
  EXPECT_TRUE(same_bits(read.surface_height, written.surface_height));
  EXPECT_TRUE(same_bits(read.porosity_after_deposition, written.porosity_after_deposition));
  EXPECT_TRUE(std::signbit(read.porosity_after_deposition));  // -0.0 kept its sign
  EXPECT_TRUE(same_bits(read.deposition_time, written.deposition_time));
  EXPECT_TRUE(same_bits(read.vibration_time, written.vibration_time));
  EXPECT_TRUE(same_bits(read.settle_time, written.settle_time));
  EXPECT_TRUE(same_bits(read.rest_time, written.rest_time));
  EXPECT_TRUE(same_bits(read.rest_speed, written.rest_speed));
  EXPECT_EQ(read.rest_releases, written.rest_releases);
  EXPECT_TRUE(same_bits(read.rest_drift, written.rest_drift));
  EXPECT_EQ(read.blocks_placed, written.blocks_placed);
  EXPECT_EQ(read.blocks_removed, written.blocks_removed);
  EXPECT_EQ(read.reached_target, written.reached_target);
  EXPECT_EQ(read.steps, written.steps);
  EXPECT_EQ(read.particle_steps, written.particle_steps);
  // The parameters come back decoded, every one of them bit for bit.
  EXPECT_EQ(packing_difference(read.params, written.params), "");
  EXPECT_EQ(read.params.seed, 987654321987654321ULL);
  EXPECT_EQ(read.params.size_class, "large");
  EXPECT_TRUE(same_bits(read.params.target_porosity, written.params.target_porosity));
}

TEST_F(H5io, PackingWhoseParametersDoNotDecodeIsRefused) {
  write_packing(path("bad.h5"), synthetic_packing(), R"({"seed":1})");
  expect_error([&] { read_packing(path("bad.h5")); }, ErrorCode::io,
               {"bad.h5", "its /meta parameters are not valid packing parameters", "missing"});
}

TEST_F(H5io, PackingWithoutParticlesAndWithoutJsonPointer) {
  Packing empty;
  write_packing(path("empty.h5"), empty, to_canonical_json(empty.params));
  const Packing read = read_packing(path("empty.h5"), nullptr);
  EXPECT_TRUE(read.particles.empty());
  EXPECT_FALSE(read.reached_target);
}

TEST_F(H5io, RewritingReplacesTheFile) {
  Packing p = synthetic_packing();
  write_packing(path("p.h5"), p, to_canonical_json(p.params));
  p.particles.resize(2);
  p.params.seed = 2;
  write_packing(path("p.h5"), p, to_canonical_json(p.params));
  std::string json;
  const Packing read = read_packing(path("p.h5"), &json);
  EXPECT_EQ(read.particles.size(), 2u);
  EXPECT_EQ(read.params.seed, 2u);
  EXPECT_EQ(json, to_canonical_json(p.params));
  EXPECT_EQ(listing(), "p.h5 ");
}

TEST_F(H5io, PackingParticleWithTooFewVerticesIsRefusedBeforeWriting) {
  Packing p = synthetic_packing();
  p.particles[3].vertices.resize(2);
  expect_error([&] { write_packing(path("p.h5"), p, "{}"); }, ErrorCode::invalid_input,
               {path("p.h5"), "particle 3", "2 vertices"});
  EXPECT_EQ(listing(), "");
}

// ---- Run -----------------------------------------------------------------------------------

TEST_F(H5io, RunSummaryReadsBackEveryValue) {
  const ShearRunResult run = synthetic_run(true);
  const RunMeta meta = synthetic_meta();
  write_run(path("run.h5"), run, meta);
  EXPECT_EQ(listing(), "run.h5 run.xdmf ");

  const StoredRunSummary s = read_run_summary(path("run.h5"));
  EXPECT_EQ(s.parameters_json, meta.parameters_json);
  EXPECT_EQ(s.fidelity_json, meta.fidelity_json);
  EXPECT_EQ(s.preset, "smoke");
  EXPECT_EQ(s.engine_version, engine_version());
  EXPECT_EQ(s.git_revision, git_revision());
  EXPECT_EQ(s.wall_time, meta.wall_time);
  EXPECT_EQ(s.particle_steps_per_second, meta.particle_steps_per_second);
  EXPECT_EQ(s.samples, 50u);
  EXPECT_EQ(s.snapshots, 2u);

  const ShearRunSummary& a = run.summary;
  const ShearRunSummary& b = s.summary;
  EXPECT_EQ(b.window.window, a.window.window);
  EXPECT_EQ(b.window.sample_count, a.window.sample_count);
  EXPECT_EQ(b.window.mean_shear_force, a.window.mean_shear_force);
  EXPECT_EQ(b.window.max_shear_force, a.window.max_shear_force);
  EXPECT_EQ(b.window.mean_shear_resistance, a.window.mean_shear_resistance);
  EXPECT_EQ(b.window.max_shear_strength, a.window.max_shear_strength);
  EXPECT_EQ(b.breakage_events, a.breakage_events);
  EXPECT_EQ(b.initial_particles, a.initial_particles);
  EXPECT_EQ(b.final_particles, a.final_particles);
  EXPECT_TRUE(same_bits(b.porosity, a.porosity));
  EXPECT_EQ(b.lid_height_consolidated, a.lid_height_consolidated);
  EXPECT_EQ(b.porosity_consolidated, a.porosity_consolidated);
  EXPECT_TRUE(same_bits(b.dilation, a.dilation));
  EXPECT_EQ(b.time_step, a.time_step);
  EXPECT_EQ(b.critical_time_step, a.critical_time_step);
  EXPECT_EQ(b.consolidation_time, a.consolidation_time);
  EXPECT_EQ(b.release_time, a.release_time);
  EXPECT_EQ(b.shear_start_time, a.shear_start_time);
  EXPECT_EQ(b.fragment_time_step, a.fragment_time_step);
  EXPECT_EQ(b.breakage_events_before_shearing, a.breakage_events_before_shearing);
  EXPECT_EQ(b.breakage_events_during_shearing, a.breakage_events_during_shearing);
  EXPECT_EQ(b.steps, a.steps);
  EXPECT_EQ(b.particle_steps, a.particle_steps);
  EXPECT_EQ(b.engine.steps, a.engine.steps);
  EXPECT_EQ(b.engine.particle_steps, a.engine.particle_steps);
  EXPECT_EQ(b.engine.neighbour_rebuilds, a.engine.neighbour_rebuilds);
  EXPECT_EQ(b.engine.pair_tests, a.engine.pair_tests);
  EXPECT_EQ(b.engine.contact_evaluations, a.engine.contact_evaluations);
  EXPECT_EQ(b.breakage.passes, a.breakage.passes);
  EXPECT_EQ(b.breakage.particle_checks, a.breakage.particle_checks);
  EXPECT_EQ(b.breakage.candidates, a.breakage.candidates);
  EXPECT_EQ(b.breakage.skipped_few_contacts, a.breakage.skipped_few_contacts);
  EXPECT_EQ(b.breakage.skipped_generation, a.breakage.skipped_generation);
  EXPECT_EQ(b.breakage.splits, a.breakage.splits);
  EXPECT_EQ(b.breakage.refused_planes, a.breakage.refused_planes);
  EXPECT_EQ(b.breakage.refused_time_step, a.breakage.refused_time_step);
  EXPECT_EQ(b.breakage.refused_failures, a.breakage.refused_failures);
  EXPECT_EQ(b.breakage.sliver_planes, a.breakage.sliver_planes);
  EXPECT_EQ(b.breakage.time_step_reductions, a.breakage.time_step_reductions);
  EXPECT_EQ(b.breakage.mass_scaled_fragments, a.breakage.mass_scaled_fragments);
  EXPECT_EQ(b.breakage.added_mass, a.breakage.added_mass);
  EXPECT_EQ(b.breakage.smallest_time_step, a.breakage.smallest_time_step);
}

TEST_F(H5io, XdmfRefersToTheH5ByBasename) {
  write_run(path("run.h5"), synthetic_run(true), synthetic_meta());
  const std::string xdmf = read_text(path("run.xdmf"));
  EXPECT_NE(xdmf.find("<Xdmf Version=\"3.0\""), std::string::npos);
  EXPECT_NE(xdmf.find("CollectionType=\"Temporal\""), std::string::npos);
  EXPECT_NE(xdmf.find(">run.h5:/snapshots/000000/vertices<"), std::string::npos) << xdmf;
  EXPECT_NE(xdmf.find(">run.h5:/snapshots/000001/xdmf_topology<"), std::string::npos);
  EXPECT_NE(xdmf.find("<Time Value=\"0.1\"/>"), std::string::npos);
  // Snapshot 1 has 6 particles of 4, 5, 6, 4, 5, 6 vertices: 2 * 6 + 30 topology entries.
  EXPECT_NE(xdmf.find("NumberOfElements=\"6\""), std::string::npos);
  EXPECT_NE(xdmf.find("Dimensions=\"42\""), std::string::npos);
  EXPECT_EQ(xdmf.find(dir_.string()), std::string::npos) << "absolute path in the XDMF";
}

TEST_F(H5io, RunWithoutSnapshotsOrEventsHasNoXdmfAndEmptyBreakage) {
  ShearRunResult run = synthetic_run(false);
  run.events.clear();
  run.summary.breakage_events = 0;
  // A stale index of the same name would point into snapshots that are no longer there.
  { std::ofstream(path("run.xdmf")) << "stale"; }
  write_run(path("run.h5"), run, synthetic_meta());
  EXPECT_EQ(listing(), "run.h5 ");
  const StoredRunSummary s = read_run_summary(path("run.h5"));
  EXPECT_EQ(s.snapshots, 0u);
  EXPECT_EQ(s.summary.breakage_events, 0u);
}

TEST_F(H5io, RunWithUnequalSeriesIsRefusedBeforeWriting) {
  ShearRunResult run = synthetic_run(true);
  run.series.floor_force.pop_back();
  expect_error([&] { write_run(path("run.h5"), run, synthetic_meta()); }, ErrorCode::invalid_input,
               {path("run.h5"), "floor_force", "49"});
  EXPECT_EQ(listing(), "");
}

// Polyhedron mode's bodies for a synthetic snapshot: each outline extruded over [0, 0.1] m.
void add_solids(ParticleSnapshot& s) {
  ParticleSnapshot::Solid& out = s.solid;
  out.vertex_offset = out.face_offset = out.loop_offset = {0};
  for (std::size_t k = 0; k + 1 < s.vertex_offset.size(); ++k) {
    const ConvexPolygon outline(s.vertices.begin() + s.vertex_offset[k], s.vertices.begin() + s.vertex_offset[k + 1]);
    const Polytope p = extruded_polytope(outline, 0.0, 0.1);
    const auto first = static_cast<std::uint32_t>(out.vertices.size());
    out.vertices.insert(out.vertices.end(), p.vertices.begin(), p.vertices.end());
    for (int f = 0; f < p.face_count(); ++f) {
      for (int j = p.face_start[f]; j < p.face_start[f + 1]; ++j) out.loop.push_back(first + p.face_vertex[j]);
      out.loop_offset.push_back(static_cast<std::uint32_t>(out.loop.size()));
    }
    out.vertex_offset.push_back(static_cast<std::uint32_t>(out.vertices.size()));
    out.face_offset.push_back(static_cast<std::uint32_t>(out.loop_offset.size() - 1));
    out.position.emplace_back(s.position[k].x(), s.position[k].y(), 0.05);
    out.velocity.emplace_back(s.velocity[k].x(), s.velocity[k].y(), 0.0);
    out.angular_velocity.emplace_back(0.0, 0.0, s.angular_velocity[k]);
    out.orientation.push_back({1.0, 0.0, 0.0, 0.0});
  }
}

TEST_F(H5io, RunWithInconsistentSolidsIsRefusedBeforeWriting) {
  ShearRunResult run = synthetic_run(true);
  for (ParticleSnapshot& s : run.snapshots) add_solids(s);
  write_run(path("ok.h5"), run, synthetic_meta());  // consistent: written
  const std::string xdmf = read_text(path("ok.xdmf"));
  EXPECT_NE(xdmf.find("solid/xdmf_topology"), std::string::npos);
  EXPECT_NE(xdmf.find("GeometryType=\"XYZ\""), std::string::npos);
  fs::remove(path("ok.h5"));
  fs::remove(path("ok.xdmf"));

  ShearRunResult bad = run;
  bad.snapshots[1].solid.orientation.pop_back();
  expect_error([&] { write_run(path("run.h5"), bad, synthetic_meta()); }, ErrorCode::invalid_input,
               {"snapshot 000001 solid", "orientation"});
  bad = run;
  bad.snapshots[0].solid.loop[0] = static_cast<std::uint32_t>(bad.snapshots[0].solid.vertices.size() - 1);
  expect_error([&] { write_run(path("run.h5"), bad, synthetic_meta()); }, ErrorCode::invalid_input,
               {"snapshot 000000 solid", "another particle"});
  bad = run;
  bad.snapshots[0].solid.face_offset.back() -= 1;
  expect_error([&] { write_run(path("run.h5"), bad, synthetic_meta()); }, ErrorCode::invalid_input,
               {"snapshot 000000 solid face_offset"});
  EXPECT_EQ(listing(), "");
}

TEST_F(H5io, RunWithInconsistentSnapshotIsRefusedBeforeWriting) {
  ShearRunResult run = synthetic_run(true);
  run.snapshots[1].mean_stress.pop_back();
  expect_error([&] { write_run(path("run.h5"), run, synthetic_meta()); }, ErrorCode::invalid_input,
               {"snapshot 000001", "mean_stress"});
  run = synthetic_run(true);
  run.snapshots[0].vertex_offset.back() += 1;
  expect_error([&] { write_run(path("run.h5"), run, synthetic_meta()); }, ErrorCode::invalid_input,
               {"snapshot 000000", "vertices"});
  EXPECT_EQ(listing(), "");
}

// ---- Failures leave nothing behind -----------------------------------------------------------

TEST_F(H5io, MissingDirectoryThrowsIoNamingThePath) {
  const std::string target = path("no/such/dir/run.h5");
  expect_error([&] { write_run(target, synthetic_run(true), synthetic_meta()); }, ErrorCode::io, {target});
  expect_error([&] { write_packing(target, synthetic_packing(), "{}"); }, ErrorCode::io, {target});
  EXPECT_EQ(listing(), "");
}

TEST_F(H5io, PathThatIsADirectoryLeavesNoTemporaryFiles) {
  // The .h5 and the .xdmf are both complete in their temporary files when the rename fails.
  fs::create_directory(path("run.h5"));
  expect_error([&] { write_run(path("run.h5"), synthetic_run(true), synthetic_meta()); }, ErrorCode::io,
               {path("run.h5"), "rename"});
  EXPECT_TRUE(fs::is_directory(path("run.h5")));
  EXPECT_EQ(listing(), "run.h5 ");

  fs::create_directory(path("packing.h5"));
  expect_error([&] { write_packing(path("packing.h5"), synthetic_packing(), "{}"); }, ErrorCode::io,
               {path("packing.h5")});
  EXPECT_EQ(listing(), "packing.h5 run.h5 ");
}

TEST_F(H5io, XdmfThatCannotBePlacedTakesTheH5WithIt) {
  fs::create_directory(path("run.xdmf"));
  expect_error([&] { write_run(path("run.h5"), synthetic_run(true), synthetic_meta()); }, ErrorCode::io,
               {path("run.h5"), "run.xdmf"});
  EXPECT_EQ(listing(), "run.xdmf ");  // the directory in the way, nothing else
}

TEST_F(H5io, ReadingAMissingFileNamesIt) {
  expect_error([&] { read_packing(path("absent.h5"), nullptr); }, ErrorCode::io,
               {path("absent.h5"), "no such file"});
  expect_error([&] { read_run_summary(path("absent.h5")); }, ErrorCode::io,
               {path("absent.h5"), "no such file"});
}

TEST_F(H5io, ReadingAFileThatIsNotHdf5NamesIt) {
  { std::ofstream(path("text.h5")) << "just some text, not HDF5\n"; }
  expect_error([&] { read_packing(path("text.h5"), nullptr); }, ErrorCode::io,
               {path("text.h5"), "not an HDF5 file"});
  expect_error([&] { read_run_summary(path("text.h5")); }, ErrorCode::io,
               {path("text.h5"), "not an HDF5 file"});
}

TEST_F(H5io, ReadingTheWrongKindOfRubbleFileNamesTheFormat) {
  write_run(path("run.h5"), synthetic_run(false), synthetic_meta());
  write_packing(path("packing.h5"), synthetic_packing(), "{}");
  expect_error([&] { read_packing(path("run.h5"), nullptr); }, ErrorCode::io,
               {path("run.h5"), "not a rubble-packing file", "'rubble-run'"});
  expect_error([&] { read_run_summary(path("packing.h5")); }, ErrorCode::io,
               {path("packing.h5"), "not a rubble-run file", "'rubble-packing'"});
}
