// The shear box in polyhedron mode (issue 15): the pseudo-2D box with front and back walls, the
// same packing run in both modes, the rule that planes start only at contacts on Ω's boundary,
// the measured cost of the mode, and what a polyhedron run refuses.
#include <cmath>

#include <gtest/gtest.h>

#include "expect_error.hpp"

#include "rubble/config.hpp"
#include "rubble/error.hpp"
#include "rubble/h5io.hpp"
#include "rubble/polyhedron_mode.hpp"
#include "rubble/shear_box.hpp"

using namespace rubble;

namespace {

ShearRunParams smoke_run(const std::string& mode, double cohesion) {
  ShearRunParams r;
  r.packing.size_class = "large";
  r.packing.block.width = 0.060;
  r.packing.block.height = 0.040;
  r.packing.seed = 3;
  r.fidelity.preset = "test";
  r.fidelity.mode = mode;
  r.fidelity.time_step = 1.2e-5;
  r.fidelity.shear_rate = 0.2;
  r.fidelity.breakage_check_interval = 10;
  r.fidelity.mesh_spacing = 0.2;
  r.fidelity.sample_interval = 0.002;
  r.fidelity.max_shear_displacement = 0.01;
  r.analysis_window = 0.01;
  r.breakage.internal_cohesion = cohesion;
  r.confining_pressure = 5750.0;
  r.snapshot_interval = 0.005;
  return r;
}

const Packing& packing() {
  static const Packing k = make_packing(smoke_run("prism", INFINITY).packing);
  return k;
}

}  // namespace

TEST(PolyhedronShearBox, TheSamePackingConsolidatesAsInPrismMode) {
  // Unbreakable blocks: release, lid, consolidation and 1 cm of shearing in both modes. The two
  // modes differ by round-off and by the out-of-plane freedom of polyhedron mode (model.md,
  // "Out of the plane"), so their records are not equal step for step; the consolidated
  // specimen is: its porosity and lid height agree closely, the shear force within the chaos
  // of one record.
  const ShearRunResult flat = run_shear_test(packing(), smoke_run("prism", INFINITY));
  const ShearRunResult solid = run_shear_test(packing(), smoke_run("polyhedron", INFINITY));
  EXPECT_EQ(flat.summary.geometry_dimension, 2u);
  EXPECT_EQ(solid.summary.geometry_dimension, 3u);
  EXPECT_EQ(solid.summary.initial_particles, flat.summary.initial_particles);
  EXPECT_NEAR(solid.summary.porosity_consolidated, flat.summary.porosity_consolidated, 0.003);
  EXPECT_NEAR(solid.summary.lid_height_consolidated, flat.summary.lid_height_consolidated, 0.002);
  EXPECT_NEAR(solid.summary.window.mean_shear_force, flat.summary.window.mean_shear_force,
              0.5 * flat.summary.window.mean_shear_force);
  EXPECT_EQ(solid.series.shear_displacement.size(), flat.series.shear_displacement.size());
  // The run's files hold what prism mode's hold: snapshots on the box plane (outlines of the
  // polyhedra), one outline per particle, the front and back walls left out.
  ASSERT_EQ(solid.snapshots.size(), flat.snapshots.size());
  const ParticleSnapshot& s = solid.snapshots.back();
  EXPECT_EQ(s.vertex_offset.size(), s.id.size() + 1);
  EXPECT_EQ(s.boundary_offset.size(), flat.snapshots.back().boundary_offset.size());
  for (const Vec2& v : s.vertices) {
    EXPECT_GT(v.x(), -0.05);
    EXPECT_LT(v.y(), 1.0);
  }
  // And the bodies in 3D: per particle its pose, corners and face loops (a closed polyhedron
  // whose centroid is the stored position); the prism run has none.
  EXPECT_TRUE(flat.snapshots.back().solid.empty());
  const std::size_t n = s.id.size();
  ASSERT_EQ(s.solid.position.size(), n);
  ASSERT_EQ(s.solid.face_offset.size(), n + 1);
  for (std::size_t k = 0; k < n; ++k) {
    EXPECT_EQ(s.solid.position[k].head<2>(), s.position[k]);
    std::vector<PolyFace> faces;
    for (std::uint32_t f = s.solid.face_offset[k]; f < s.solid.face_offset[k + 1]; ++f) {
      PolyFace face;
      for (std::uint32_t j = s.solid.loop_offset[f]; j < s.solid.loop_offset[f + 1]; ++j)
        face.vertices.push_back(s.solid.vertices[s.solid.loop[j]]);
      faces.push_back(std::move(face));
    }
    const ConvexPolyhedron body(std::move(faces));
    EXPECT_NO_THROW(validate(body, "snapshot body"));
    EXPECT_LT((mass_properties(body).centroid - s.solid.position[k]).norm(), 1e-12);
    const auto& q = s.solid.orientation[k];
    EXPECT_NEAR(std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]), 1.0, 1e-12);
  }
}

TEST(PolyhedronShearBox, BreakageIsDecidedByTheInPlaneContactsAsInPrismMode) {
  // A weak material (c = 100 kPa): in prism mode this packing breaks a few blocks before
  // shearing and more during it. In polyhedron mode, without the rule that planes start only at
  // contacts on Ω's boundary, the front- and back-wall contacts (inside Ω, almost no in-plane
  // force) started most planes and broke most blocks before shearing (297 of 305 events in the
  // first smoke run of the demo). With it, no event is defined by those walls.
  const ShearRunResult flat = run_shear_test(packing(), smoke_run("prism", 100e3));
  const ShearRunResult solid = run_shear_test(packing(), smoke_run("polyhedron", 100e3));
  const int front = static_cast<int>(7), back = static_cast<int>(8);  // after the seven walls of the box
  int by_walls = 0;
  for (const auto& e : solid.events) by_walls += e.contact_boundary == front || e.contact_boundary == back;
  EXPECT_EQ(by_walls, 0);
  std::printf("events before / during shearing: prism %llu / %llu, polyhedron %llu / %llu\n",
              static_cast<unsigned long long>(flat.summary.breakage_events_before_shearing),
              static_cast<unsigned long long>(flat.summary.breakage_events_during_shearing),
              static_cast<unsigned long long>(solid.summary.breakage_events_before_shearing),
              static_cast<unsigned long long>(solid.summary.breakage_events_during_shearing));
  EXPECT_LE(solid.summary.breakage_events_before_shearing, flat.summary.breakage_events_before_shearing + 5);
}

TEST(PolyhedronBreakageSearch, AContactOnAFaceParallelToTheBasePlaneStartsNoPlane) {
  // The loads of the first failure of that run (a 60 x 40 x 40 mm block, c = 100 kPa): four
  // in-plane contacts and a tilted corner pressed into the back wall (load 4: 2.5 mm inside Ω,
  // its force 3e-5 N in the plane and 1e-4 N across it). Started at load 4, the line to the
  // nearest vertex is 3 mm long: A* = 3 mm x t for a plane that cuts 60 mm across Ω, and it
  // "fails" at τ = 148 kPa. The in-plane contacts alone fail on no plane.
  const ConvexPolygon omega = ConvexPolygon::box(0.353011, 0.0399984, 0.393013, 0.0999998);
  const Polytope block = extruded_polytope(omega, 0.0, 0.04);
  std::vector<Load3> loads = {
      {Vec3(0.353039, 0.0999653, 0.02), Vec3(1.81795, -2.4227, -0.00197569), 0},
      {Vec3(0.37827, 0.0399993, 0.02), Vec3(-5.08485, 18.2951, -0.00693839), 1},
      {Vec3(0.362422, 0.0999842, 0.02), Vec3(3.18686, -15.0093, -0.00582614), 2},
      {Vec3(0.369139, 0.0761667, 0.04), Vec3(-0.0043065, -0.000436046, 0.0144284), 3},
      {Vec3(0.391263, 0.0424684, 0.04), Vec3(-1.8293e-05, 2.21398e-05, -9.57314e-05), 4},
  };
  BreakageParams b;
  b.internal_cohesion = 100e3;
  b.mesh_spacing = 0.05;
  const FailureSearch with_rule = PolyhedronMode::find_failure(block, 0.04, loads, b, {}, 0.04);
  EXPECT_FALSE(with_rule.best.has_value());
  EXPECT_LT(with_rule.max_failure, 0.0);
  // The same projection with every load allowed to start a plane (the rule removed).
  std::vector<Load> projected;
  for (const Load3& l : loads) projected.push_back({l.point.head<2>(), l.force.head<2>(), l.contact, true});
  const FailureSearch without = find_failure_plane(omega, 0.04, projected, b, {}, 0.04);
  ASSERT_TRUE(without.best.has_value());
  EXPECT_EQ(without.best->load, 4);
  EXPECT_GT(std::abs(without.best->shear_stress), 100e3);
}

TEST(PolyhedronShearBox, TheModeCostIsMeasuredAndAPolyhedronRunRefusesCheckpoints) {
  const ModeCost c = measure_mode_cost(packing(), smoke_run("polyhedron", INFINITY), 200);
  std::printf("polyhedron / prism on this packing: %.1f (%.0f ns against %.0f ns per particle-step)\n", c.ratio(),
              c.polyhedron_ns, c.prism_ns);
  EXPECT_GT(c.ratio(), 1.5);  // polyhedra cost more than polygons (about 8x here)
  ShearRunParams r = smoke_run("polyhedron", INFINITY);
  ShearCheckpoint ck;
  ck.params = r;
  checks::expect_error([&] { resume_shear_test(ck, r); }, std::nullopt, {"fidelity.mode", "prism mode only"});
  // The mode round-trips through the run file and its canonical JSON.
  const ShearRunParams back = parse_run_toml("[particles]\nsize = \"large\"\n[fidelity]\npreset = \"smoke\"\nmode = \"polyhedron\"\n", "run.toml");
  EXPECT_EQ(back.fidelity.mode, "polyhedron");
  EXPECT_NE(to_canonical_json(back).find("\"polyhedron\""), std::string::npos);
}

TEST(PolyhedronShearBox, BitIdenticalOnOneAndTwoThreads) {
  // Breaking blocks, every loop parallel (parallel_min_items = 1): the same series, events and
  // summary, bit for bit.
  auto run = [](int threads) {
    ShearRunParams r = smoke_run("polyhedron", 100e3);
    r.fidelity.max_shear_displacement = 0.004;
    r.analysis_window = 0.004;
    r.snapshot_interval = 0.0;
    r.engine.threads = threads;
    r.engine.parallel_min_items = 1;
    return run_shear_test(packing(), r);
  };
  const ShearRunResult one = run(1), two = run(2);
  ASSERT_EQ(one.series.shear_force.size(), two.series.shear_force.size());
  for (std::size_t k = 0; k < one.series.shear_force.size(); ++k) {
    EXPECT_EQ(one.series.shear_force[k], two.series.shear_force[k]) << k;
    EXPECT_EQ(one.series.lid_height[k], two.series.lid_height[k]) << k;
    EXPECT_EQ(one.series.kinetic_energy[k], two.series.kinetic_energy[k]) << k;
  }
  ASSERT_EQ(one.events.size(), two.events.size());
  for (std::size_t k = 0; k < one.events.size(); ++k) {
    EXPECT_EQ(one.events[k].time, two.events[k].time);
    EXPECT_EQ(one.events[k].plane_point, two.events[k].plane_point);
  }
  EXPECT_EQ(one.summary.steps, two.summary.steps);
  EXPECT_EQ(one.summary.engine.contact_evaluations, two.summary.engine.contact_evaluations);
}

namespace {
// The study's large blocks in a small box (L 0.24 m, H 0.16 m) two blocks thick, packed in 3D.
ShearRunParams thick_run() {
  ShearRunParams r = smoke_run("polyhedron", INFINITY);
  r.packing.layers = 2;
  r.packing.box_length = 0.24;
  r.packing.box_height = 0.16;
  r.snapshot_interval = 0.003;
  r.fidelity.max_shear_displacement = 0.006;
  r.analysis_window = 0.006;
  // At rest below 2 mm/s, not 0.1 mm/s: blocks leaning on one another across the thickness
  // creep at about 0.5 mm/s for seconds at the material's friction (measured, seed 1).
  r.packing.rest_speed = 0.002;
  return r;
}
const Packing& thick_packing() {
  static const Packing k = make_packing(thick_run().packing);
  return k;
}
Polytope body_of(const PackedParticle& p) {
  return to_polytope(ConvexPolyhedron::convex_hull(p.solid.corners), p.solid.base);
}
}  // namespace

TEST(PolyhedronShearBox, ABoxTwoBlocksThickIsPackedIn3D) {
  const ShearRunParams r = thick_run();
  // Prism mode is one block thick.
  ShearRunParams flat = r;
  flat.fidelity.mode = "prism";
  checks::expect_error([&] { validate(flat); }, std::nullopt, {"box.layers = 2", "polyhedron"});
  // Deposited, vibrated, struck off and at rest in 3D: every block a body inside the box, some
  // turned out of the box plane and some across the middle of its thickness (bit for bit on two
  // threads: the next test).
  const Packing& two = thick_packing();
  const double L = r.packing.box_length, t = r.packing.block.thickness, B = 2.0 * t;
  ASSERT_GE(two.particles.size(), 8u);
  int turned = 0, across = 0;
  for (const PackedParticle& p : two.particles) {
    ASSERT_TRUE(p.in_3d());
    const Aabb3 b = bounding_box(body_of(p));
    EXPECT_GT(b.lo.x(), -0.01 * t);
    EXPECT_LT(b.hi.x(), L + 0.01 * t);
    EXPECT_GT(b.lo.y(), -0.01 * t);
    EXPECT_GT(b.lo.z(), -0.01 * t);
    EXPECT_LT(b.hi.z(), B + 0.01 * t);
    EXPECT_NEAR(p.solid.base.norm(), 1.0, 1e-12);
    turned += std::abs(p.solid.base.z()) < std::cos(25.0 * M_PI / 180.0);
    across += b.lo.z() < 0.5 * B - 0.25 * t && b.hi.z() > 0.5 * B + 0.25 * t;
  }
  EXPECT_GE(turned, 1);
  EXPECT_GE(across, 1);
  EXPECT_GT(two.porosity, 0.1);
  EXPECT_LT(two.porosity, 0.8);
  EXPECT_LE(std::abs(two.surface_height - r.packing.box_height), r.packing.block.height);
  std::printf("two blocks thick: %zu blocks (%llu deposited), porosity %.4f, %d turned > 25 deg, %d across the "
              "middle\n",
              two.particles.size(), static_cast<unsigned long long>(two.blocks_placed), two.porosity, turned, across);
  // Through the packing file and back, bodies included.
  const std::string path = ::testing::TempDir() + "two_blocks_thick.h5";
  write_packing(path, two, to_canonical_json(two.params));
  const Packing back = read_packing(path);
  ASSERT_EQ(back.particles.size(), two.particles.size());
  for (std::size_t i = 0; i < back.particles.size(); ++i) {
    const auto &x = back.particles[i].solid, &y = two.particles[i].solid;
    ASSERT_EQ(x.corners, y.corners) << i;
    ASSERT_EQ(x.velocity, y.velocity) << i;
    ASSERT_EQ(x.angular_velocity, y.angular_velocity) << i;
    ASSERT_EQ(x.base, y.base) << i;
    ASSERT_EQ(back.particles[i].vertices, two.particles[i].vertices) << i;
  }
}

TEST(PolyhedronShearBox, APackingDepositedIn3DInABoxOneBlockThickIsPrismModes) {
  // The 3D packing machinery on the study's box, one block thick: blocks placed turned about z
  // only, deposited, vibrated and brought to rest in World<PolyhedronMode>. Its bed is prism
  // mode's within the noise of one small packing (measured when written: porosity 0.302 in 3D,
  // 0.326 in prism mode, 11 blocks each after 21 deposited).
  ShearRunParams r = thick_run();
  r.packing.layers = 1;
  const Packing solid = make_packing_in_3d(r.packing);
  const Packing flat = make_packing(r.packing);
  // The 3D packing bit for bit on two threads (every loop parallel): the same code as a box
  // several blocks thick (prepare<World<PolyhedronMode>>), in a quarter of its time.
  PackingParams parallel = r.packing;
  parallel.engine.threads = 2;
  parallel.engine.parallel_min_items = 1;
  const Packing again = make_packing_in_3d(parallel);
  ASSERT_EQ(again.particles.size(), solid.particles.size());
  for (std::size_t i = 0; i < solid.particles.size(); ++i) {
    ASSERT_EQ(again.particles[i].solid.corners, solid.particles[i].solid.corners) << i;
    ASSERT_EQ(again.particles[i].solid.angular_velocity, solid.particles[i].solid.angular_velocity) << i;
  }
  EXPECT_TRUE(solid.particles.front().in_3d());
  EXPECT_FALSE(flat.particles.front().in_3d());
  EXPECT_EQ(solid.blocks_placed, flat.blocks_placed);
  EXPECT_NEAR(solid.porosity, flat.porosity, 0.06);
  EXPECT_NEAR(solid.porosity_after_deposition, flat.porosity_after_deposition, 0.06);
  std::printf("one block thick: porosity %.4f in 3D, %.4f in prism mode (after deposition %.4f, %.4f)\n",
              solid.porosity, flat.porosity, solid.porosity_after_deposition, flat.porosity_after_deposition);
  for (const PackedParticle& p : solid.particles) {
    const Aabb3 b = bounding_box(body_of(p));
    EXPECT_GT(b.lo.z(), -0.01 * r.packing.block.thickness);
    EXPECT_LT(b.hi.z(), 1.01 * r.packing.block.thickness);
  }
}

TEST(PolyhedronShearBox, ABoxTwoBlocksThickShearsWithItsLoadAndAreaOverItsThickness) {
  const ShearRunParams r = thick_run();
  const Packing& two = thick_packing();
  const ShearRunResult res = run_shear_test(two, r);
  const double L = r.packing.box_length, B = 2.0 * r.packing.block.thickness;
  for (std::size_t k = 0; k < res.series.shear_displacement.size(); ++k) {
    const double d = res.series.shear_displacement[k];
    EXPECT_NEAR(res.series.shear_area[k], (L - d) * B, 1e-12);
  }
  EXPECT_NEAR(res.series.normal_load.back(), r.confining_pressure * (L - res.series.shear_displacement.back()) * B,
              0.01 * r.confining_pressure * L * B);
  EXPECT_EQ(res.summary.initial_particles, two.particles.size());
  ASSERT_FALSE(res.snapshots.empty());
  EXPECT_EQ(res.snapshots.back().solid.position.size(), res.snapshots.back().id.size());
  EXPECT_GT(res.summary.window.max_shear_strength, 0.0);
  std::printf("two blocks thick, 6 mm: tau_R mean %.0f Pa, max %.0f Pa, porosity consolidated %.4f\n",
              res.summary.window.mean_shear_resistance, res.summary.window.max_shear_strength,
              res.summary.porosity_consolidated);

  // Released in its box: the front and back walls (boundaries 7 and 8) are frictionless, their
  // contacts push along the normal only, and every block stays between them.
  EngineParams e = r.engine;
  e.time_step = r.fidelity.time_step;
  World<PolyhedronMode> world(e);
  const double t = r.packing.block.thickness;
  add_shear_box(world, L, r.packing.box_height, 1.0, B);
  for (const PackedParticle& p : two.particles) world.add_particle(body_of(p), t, p.solid.velocity, p.solid.angular_velocity);
  world.run(4000);
  int wall_contacts = 0;
  for (const auto& p : world.pairs()) {
    if (!p.active || !p.with_boundary() || (p.boundary() != 7 && p.boundary() != 8)) continue;
    ++wall_contacts;
    EXPECT_LE((p.force - p.force.dot(p.normal) * p.normal).norm(), 1e-12 * p.force.norm());
  }
  EXPECT_EQ(world.boundary(7).name, "front wall");
  EXPECT_EQ(world.boundary(8).friction, 0.0);
  EXPECT_GT(wall_contacts, 0);
  for (const Polytope& s : world.world_shapes()) {
    const Aabb3 b = bounding_box(s);
    EXPECT_GT(b.lo.z(), -0.01 * t);
    EXPECT_LT(b.hi.z(), B + 0.01 * t);
  }
}
