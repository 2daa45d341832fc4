// Stability at the extremes (issue «5 · Speed against accuracy»; ctest label `extremes`).
// A run at an extreme either completes with sane numbers or stops with a clear error: never
// silently wrong. "Sane" is one definition for every case (expect_sane below): every snapshot
// and every sample finite, every particle inside the box (and under the lid), the solid area
// (hence the mass: one density, one thickness) conserved by breakage, the particle count
// matching the breakage record, and the largest overlap bounded.
//
// Cases: P = 1 MPa (stops), P = 22.06 kPa with c = ∞ (the study's largest load, unbreakable
// ice), P = 0 (no lid), Δt either side of the limit, E = 0.1 and 100 GPa, δ̇ = 1 m/s,
// c = 1 kPa (cascade to the generation limit), blocks of the generation-limit fragment size
// under the largest loads at every preset's time step, and a long run (10⁷ steps) of a small
// settled, confined bed.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include "rubble/bed.hpp"
#include "rubble/config.hpp"
#include "rubble/contact_law.hpp"
#include "rubble/error.hpp"
#include "rubble/shear_box.hpp"
#include "expect_error.hpp"

namespace {

using namespace rubble;

// Largest overlap depth V / A_c a sane run at the study's pressures (P <= 22.06 kPa) may
// reach, as a fraction of the blocks' smaller side. The shear box stops a run at 0.5 (the
// guard; 0.25 before «7», when the looser beds did not jam at c = ∞). Measured in these cases: 0.006 at P = 0, 0.035 at 5.75 kPa, 0.053 with c = 1 kPa,
// 0.014 and 0.032 at E = 0.1 and 100 GPa, 0.054 (10 x 7.5 mm) and 0.070 (60 x 40 mm) at
// 22.06 kPa: the deepest overlaps are crushed corners (σ_p caps the contact stress), about the
// same fraction of a side for blocks six times apart in size.
constexpr double kSaneOverlapFraction = 0.1;

double smaller_side(const PackingParams& p) { return std::min(p.block.width, p.block.height); }

double solid_area(const std::vector<PackedParticle>& particles) {
  double a = 0.0;
  for (const auto& q : particles) a += area(ConvexPolygon(q.vertices.begin(), q.vertices.end()));
  return a;
}

// The seven walls of add_shear_box, in the order of ShearBoxWalls, then the lid when P > 0.
constexpr std::size_t kShearBoxWalls = 7;
constexpr std::size_t kUpperLeftWall = 4;

std::vector<Vec2> boundary_outline(const ParticleSnapshot& s, std::size_t b) {
  return {s.boundary_vertices.begin() + s.boundary_offset[b], s.boundary_vertices.begin() + s.boundary_offset[b + 1]};
}

// The bottom face of a (possibly tilted) lid: the edge whose outward normal points most nearly
// down. A point that projects onto the face must not be above it by more than `tol`; points
// beyond its ends are not covered by the lid (the 1 mm clearance to the end walls, or the gap
// a tilted lid leaves: at E = 0.1 GPa the free lid settles tilted by 16°).
struct LidFace {
  Vec2 a{0.0, 0.0}, b{1.0, 0.0};  // ends, counter-clockwise order
  Vec2 normal{0.0, -1.0};         // outward (down)
  bool above(const Vec2& q, double tol) const {
    const Vec2 e = b - a;
    const double u = (q - a).dot(e) / e.squaredNorm();
    return u >= 0.0 && u <= 1.0 && (q - a).dot(normal) < -tol;
  }
};
LidFace lid_bottom_face(const std::vector<Vec2>& lid) {
  LidFace f;
  double lowest = std::numeric_limits<double>::infinity();
  for (std::size_t k = 0; k < lid.size(); ++k) {
    const Vec2 e = lid[(k + 1) % lid.size()] - lid[k];
    const Vec2 n = Vec2(e.y(), -e.x()).normalized();  // outward for a counter-clockwise outline
    if (n.y() < lowest) {
      lowest = n.y();
      f.a = lid[k];
      f.b = lid[(k + 1) % lid.size()];
      f.normal = n;
    }
  }
  return f;
}

bool finite(const Vec2& v) { return std::isfinite(v.x()) && std::isfinite(v.y()); }

// Every case's checks. `overlap_fraction`: the bound on the largest overlap depth, as a fraction
// of the blocks' smaller side (kSaneOverlapFraction for the study's loads; the 0.5 guard for
// loads far beyond them). Needs snapshots (snapshot_interval > 0).
void expect_sane(const ShearRunResult& res, const Packing& k, double overlap_fraction = kSaneOverlapFraction) {
  const ShearRunParams& p = res.params;
  const double L = p.packing.box_length, H = p.packing.box_height;
  const double d_max = p.fidelity.max_shear_displacement;
  const std::size_t n0 = k.particles.size();
  const bool has_lid = p.confining_pressure > 0.0;
  const double solid0 = solid_area(k.particles);
  const ShearSeries& s = res.series;

  // --- the series: one entry per sample, all finite, δ reaching δ_max ------------------------
  const std::size_t m = s.size();
  ASSERT_GT(m, 0u);
  const std::vector<const std::vector<double>*> columns = {
      &s.time, &s.shear_force, &s.shear_area, &s.shear_stress, &s.normal_load, &s.lid_height,
      &s.lid_rotation, &s.floor_force, &s.kinetic_energy, &s.max_overlap};
  for (const auto* c : columns) {
    ASSERT_EQ(c->size(), m);
    for (double v : *c) ASSERT_TRUE(std::isfinite(v)) << "a non-finite sample";
  }
  ASSERT_EQ(s.particle_count.size(), m);
  ASSERT_EQ(s.breakage_count.size(), m);
  // δ follows whole steps of the drive: the last sample ends within one step of δ_max.
  const double one_step = p.fidelity.shear_rate * res.summary.time_step;
  EXPECT_NEAR(s.shear_displacement.back(), d_max, one_step) << "the run stopped short of δ_max";
  double largest_overlap = 0.0;
  const double overlap_limit = overlap_fraction * smaller_side(p.packing);
  for (std::size_t i = 0; i < m; ++i) {
    if (i > 0) {
      EXPECT_GT(s.shear_displacement[i], s.shear_displacement[i - 1]);
      EXPECT_GE(s.breakage_count[i], s.breakage_count[i - 1]);
    }
    // Mass bookkeeping: a split turns one particle into two, nothing else changes the count.
    EXPECT_EQ(s.particle_count[i], n0 + s.breakage_count[i]) << "sample " << i;
    EXPECT_GE(s.kinetic_energy[i], 0.0);
    EXPECT_GE(s.max_overlap[i], 0.0);
    EXPECT_LE(s.max_overlap[i], overlap_limit) << "sample " << i << " at δ = " << s.shear_displacement[i];
    largest_overlap = std::max(largest_overlap, s.max_overlap[i]);
    if (has_lid) {
      EXPECT_GT(s.normal_load[i], 0.0);
      EXPECT_GT(s.lid_height[i], 0.0);
      EXPECT_LT(s.lid_height[i], H + 2.0 * k.surface_height);
    } else {
      EXPECT_EQ(s.normal_load[i], 0.0);
      EXPECT_EQ(s.lid_height[i], 0.0);
    }
  }
  EXPECT_EQ(res.summary.initial_particles, n0);
  EXPECT_EQ(res.summary.final_particles, n0 + res.events.size());
  EXPECT_EQ(s.breakage_count.back(), res.events.size());
  EXPECT_TRUE(std::isfinite(res.summary.porosity_consolidated) && res.summary.porosity_consolidated > 0.0 &&
              res.summary.porosity_consolidated < 1.0)
      << res.summary.porosity_consolidated;
  EXPECT_TRUE(std::isfinite(res.summary.dilation));

  // --- every snapshot: finite, inside the box, area conserved ---------------------------------
  // A vertex may poke into a wall by at most twice the overlap depth V / A_c (the depth profile
  // of a convex overlap against a straight face is concave, so its mean is at least half its
  // maximum).
  const double tol = 2.0 * largest_overlap + 1e-9;
  ASSERT_GE(res.snapshots.size(), 2u) << "set snapshot_interval: the checks need the states at δ = 0 and δ_max";
  EXPECT_EQ(res.snapshots.front().shear_displacement, 0.0);
  EXPECT_NEAR(res.snapshots.back().shear_displacement, d_max, one_step);
  for (const ParticleSnapshot& snap : res.snapshots) {
    SCOPED_TRACE(fmt::format("snapshot at δ = {} m", snap.shear_displacement));
    const std::size_t n = snap.id.size();
    ASSERT_EQ(snap.generation.size(), n);
    ASSERT_EQ(snap.position.size(), n);
    ASSERT_EQ(snap.velocity.size(), n);
    ASSERT_EQ(snap.angular_velocity.size(), n);
    ASSERT_EQ(snap.mean_stress.size(), n);
    ASSERT_EQ(snap.vertex_offset.size(), n + 1);
    ASSERT_EQ(snap.boundary_offset.size(), kShearBoxWalls + (has_lid ? 1 : 0) + 1) << "lid present iff P > 0";
    EXPECT_EQ(std::set<std::uint64_t>(snap.id.begin(), snap.id.end()).size(), n) << "ids not unique";
    std::size_t events_so_far = 0;
    for (const auto& e : res.events) events_so_far += e.time <= snap.time ? 1 : 0;
    EXPECT_EQ(n, n0 + events_so_far);
    double top = -std::numeric_limits<double>::infinity();
    for (const Vec2& v : boundary_outline(snap, kUpperLeftWall)) top = std::max(top, v.y());
    const LidFace lid = has_lid ? lid_bottom_face(boundary_outline(snap, kShearBoxWalls)) : LidFace{};
    const double d = snap.shear_displacement;
    double solid = 0.0;
    std::size_t outside = 0, above_lid = 0;
    std::string first_outside;
    for (std::size_t i = 0; i < n; ++i) {
      ASSERT_TRUE(finite(snap.position[i]) && finite(snap.velocity[i]) && std::isfinite(snap.angular_velocity[i]) &&
                  std::isfinite(snap.mean_stress[i]))
          << "particle " << snap.id[i];
      EXPECT_GE(snap.generation[i], 0);
      EXPECT_LE(snap.generation[i], p.breakage.generation_limit);
      const std::vector<Vec2> v(snap.vertices.begin() + snap.vertex_offset[i], snap.vertices.begin() + snap.vertex_offset[i + 1]);
      solid += area(ConvexPolygon(v.begin(), v.end()));
      for (const Vec2& q : v) {
        ASSERT_TRUE(finite(q)) << "particle " << snap.id[i];
        // The lower half [0, L] x [0, H/2] and the upper half [δ, L + δ] x [H/2, top].
        const bool lower = q.x() >= -tol && q.x() <= L + tol && q.y() >= -tol && q.y() <= 0.5 * H + tol;
        const bool upper = q.x() >= d - tol && q.x() <= L + d + tol && q.y() >= 0.5 * H - tol && q.y() <= top + tol;
        if (!lower && !upper && outside++ == 0)
          first_outside = fmt::format("particle {} vertex ({:.6f}, {:.6f}) m", snap.id[i], q.x(), q.y());
        if (has_lid && lid.above(q, tol)) ++above_lid;
      }
    }
    EXPECT_EQ(outside, 0u) << "vertices outside the box (tolerance " << tol << " m), first: " << first_outside;
    EXPECT_EQ(above_lid, 0u) << "vertices above the lid's bottom face";
    // Splits are exact up to the rounding of the two crossing points.
    EXPECT_NEAR(solid, solid0, 1e-9 * solid0);
  }
}

class Extremes : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    PackingParams p;
    p.size_class = "large";
    p.block.width = 0.060;
    p.block.height = 0.040;
    packing_ = new Packing(make_packing(p));
  }
  static void TearDownTestSuite() {
    delete packing_;
    packing_ = nullptr;
  }
  static ShearRunParams params() {
    ShearRunParams r;
    r.packing = packing_->params;
    r.fidelity.time_step = 1.5e-5;
    r.fidelity.shear_rate = 0.2;
    r.fidelity.breakage_check_interval = 10;
    r.fidelity.mesh_spacing = 0.2;
    r.fidelity.sample_interval = 0.002;
    r.fidelity.max_shear_displacement = 0.01;
    r.analysis_window = 0.01;
    r.snapshot_interval = 0.005;  // δ = 0, 5 mm and δ_max: what expect_sane checks
    return r;
  }
  static inline Packing* packing_ = nullptr;
};

TEST_F(Extremes, ACrushingPressureStopsWithAClearErrorInsteadOfNonsense) {
  // P = 1 MPa equals σ_p: every contact yields and the overlaps grow without bound (before the
  // guard the run "completed" with a porosity of −0.2 and overlaps of metres).
  ShearRunParams r = params();
  r.confining_pressure = 1.0e6;
  checks::expect_error([&] { run_shear_test(*packing_, r); }, ErrorCode::numerical_blowup,
                        {"overlap", "loading.pressure = 1000000 Pa", "material.plastic_limit"});
}

TEST_F(Extremes, TheStudysHighestPressureStaysWellInsideTheGuard) {
  // The c = ∞ endpoint at the study's largest load: breakage off does no breakage work at all
  // (no pass, no event), every particle stays an original block, and the run is sane.
  ShearRunParams r = params();
  r.confining_pressure = 22.06e3;
  r.breakage.internal_cohesion = std::numeric_limits<double>::infinity();
  const ShearRunResult res = run_shear_test(*packing_, r);
  expect_sane(res, *packing_);
  EXPECT_TRUE(res.events.empty());
  EXPECT_EQ(res.summary.breakage.passes, 0u);
  EXPECT_EQ(res.summary.breakage.particle_checks, 0u);
  for (const ParticleSnapshot& s : res.snapshots)
    for (int g : s.generation) EXPECT_EQ(g, 0);
  EXPECT_GT(res.summary.porosity_consolidated, 0.1);
}

TEST_F(Extremes, NoConfinementMeansNoLidAndASaneRun) {
  // P = 0: the shear box creates no lid (nothing for it to do), applies no normal load, reports
  // no lid height and no dilation, and the unconfined bed sheared by the upper half stays sane
  // (nothing thrown over the walls: the top of the box is checked in every snapshot).
  ShearRunParams r = params();
  r.confining_pressure = 0.0;
  const ShearRunResult res = run_shear_test(*packing_, r);
  expect_sane(res, *packing_);
  for (const ParticleSnapshot& s : res.snapshots) EXPECT_EQ(s.boundary_offset.size(), kShearBoxWalls + 1) << "a lid";
  EXPECT_EQ(res.summary.dilation, 0.0);
  EXPECT_EQ(res.summary.lid_height_consolidated, 0.0);
  // Without a lid the floor carries the weight of the bed alone, less what the walls' friction
  // holds, plus what the shearing drives down (measured 53-69 N for a weight of 56 N): far
  // below the 138 N of lid load at 5.75 kPa.
  const double weight = packing_->params.engine.density * packing_->params.block.thickness * solid_area(packing_->particles) * 9.81;
  for (double f : res.series.floor_force) {
    EXPECT_GT(f, 0.0);
    EXPECT_LT(f, 1.5 * weight);
  }
}

TEST_F(Extremes, TimeStepJustBelowTheLimitRunsJustAboveIsRefused) {
  // 0.69 Δt_crit is sane over this short, loosely confined run (and a settled bed under the
  // study's largest load stays at rest there: ASettledBedIsAtRestAtEveryAcceptedTimeStep).
  ShearRunParams r = params();
  PrismWorld probe(EngineParams{});
  for (const auto& q : packing_->particles)
    probe.add_particle(ConvexPolygon(q.vertices.begin(), q.vertices.end()), 0.04);
  const double crit = probe.critical_time_step();
  r.fidelity.time_step = 0.69 * crit;
  const ShearRunResult ok = run_shear_test(*packing_, r);
  expect_sane(ok, *packing_);
  r.fidelity.time_step = 0.71 * crit;
  checks::expect_error([&] { run_shear_test(*packing_, r); }, std::nullopt, {"exceeds the allowed"});
}

TEST_F(Extremes, YoungsModulusFromATenthToAHundredGigapascal) {
  for (double E : {1.0e8, 1.0e11}) {
    ShearRunParams r = params();
    r.engine.youngs_modulus = E;
    // Below 0.7 of each modulus's critical step (it scales as 1/√E): 15 µs and 2 µs.
    r.fidelity.time_step = E < 1e9 ? 1.5e-5 : 2.0e-6;
    r.fidelity.max_shear_displacement = 0.006;
    r.analysis_window = 0.006;
    r.breakage.internal_cohesion = 100e3;
    r.snapshot_interval = 0.003;
    const ShearRunResult res = run_shear_test(*packing_, r);
    SCOPED_TRACE(E);
    expect_sane(res, *packing_);
  }
}

TEST_F(Extremes, ShearingAtOneMetrePerSecond) {
  ShearRunParams r = params();
  r.fidelity.shear_rate = 1.0;
  r.fidelity.max_shear_displacement = 0.05;
  r.analysis_window = 0.05;
  r.snapshot_interval = 0.025;
  const ShearRunResult res = run_shear_test(*packing_, r);
  expect_sane(res, *packing_);
  EXPECT_GT(res.summary.window.mean_shear_force, 0.0);
}

TEST_F(Extremes, WeakIceCascadesToTheGenerationLimit) {
  ShearRunParams r = params();
  r.breakage.internal_cohesion = 1.0e3;
  // Every fragment is made (mass scaling fits those too small for the step), so the cascade
  // reaches the generation limit also at the fixture's coarse 15 µs; 6 µs, at which the old
  // refusal rule admitted the third generation, puts fewer fragments under scaling.
  r.fidelity.time_step = 6.0e-6;
  const ShearRunResult res = run_shear_test(*packing_, r);
  expect_sane(res, *packing_);
  EXPECT_GT(res.events.size(), packing_->particles.size());  // more than one split per block
  int deepest = 0;
  for (int g : res.snapshots.back().generation) {
    EXPECT_LE(g, r.breakage.generation_limit);
    deepest = std::max(deepest, g);
  }
  EXPECT_EQ(deepest, r.breakage.generation_limit);
}

// ---- The smallest fragments under the largest loads -----------------------------------------
//
// A block breaks while its generation is below the limit (3), so a fragment is at most three
// splits away from an original block. Cut each time across its longest side, the study's small
// 30 x 20 mm block becomes 15 x 20, 15 x 10, then 7.5 x 10 mm: an eighth of the block's area,
// the smallest fragment a cascade of halvings gives (a split may be more uneven, down to
// min_fragment_area_fraction, and such fragments get their inertia raised, or the step lowered,
// whenever their critical step is below Δt / time_step_safety, so none runs above the engine's
// time-step limit). Beds of the last two, each box filled to its height: a few seconds of CI.
//
// Critical step (World::critical_time_step: a block pressed by its full longest face on two
// opposite sides, l = √(A/π) for the block alone):
//     k = E (w t) / √(w h / π),  m = ρ t w h,  Δt_crit = 2 √(m / 2k) (√(1 + ζ²) − ζ)
// = 9.2 µs for 15 x 10 mm and 6.7 µs for 10 x 7.5 mm at E = 1 GPa, allowing Δt up to 0.7 of
// it, 6.5 and 4.7 µs: on the 15 x 10 mm bed the paper's 5 µs runs and the coarser presets'
// 10 and 12 µs are refused; on the 10 x 7.5 mm bed every preset is refused (at 5 µs the engine
// never makes such a fragment). The test computes which from the formula, for every preset,
// and checks that the engine does exactly that.
double closed_form_critical_step(const EngineParams& e, double w, double h, double t) {
  const double a = w * h;
  const double k = contact_stiffness(e.youngs_modulus, std::max(w, h) * t, std::sqrt(a / M_PI));
  const double m = e.density * t * a;
  const double z = e.damping_ratio;
  return 2.0 * std::sqrt(m / (2.0 * k)) * (std::sqrt(1.0 + z * z) - z);
}

TEST(ExtremesFragments, TheSmallestFragmentsUnderTheLargestLoadRunSaneOrAreRefusedForTheTimeStep) {
  struct Bed {
    BlockSpec block;
    double length, height;  // box, m
  };
  // 15 x 10 mm (second generation) and 10 x 7.5 mm (third, the generation limit).
  const Bed beds[] = {{BlockSpec{0.015, 0.010, 0.040}, 0.15, 0.08}, {BlockSpec{0.010, 0.0075, 0.040}, 0.1, 0.06}};
  std::vector<double> allowed_steps;
  for (const Bed& bed : beds) {
    PackingParams p;
    p.size_class = "custom";
    p.block = bed.block;
    p.box_length = bed.length;
    p.box_height = bed.height;
    p.vibration_time = 0.0;  // the deposited bed is good enough here
    p.deposition_time_limit = 1.0;
    p.settle_time_limit = 0.5;
    const double crit = closed_form_critical_step(p.engine, p.block.width, p.block.height, p.block.thickness);
    const double allowed = p.engine.time_step_safety * crit;
    allowed_steps.push_back(allowed);
    SCOPED_TRACE(fmt::format("{} x {} mm blocks, critical step {:.4g} s", 1e3 * p.block.width, 1e3 * p.block.height, crit));
    // The bed is made at the packing's own step, which must itself be allowed.
    if (p.engine.time_step > allowed) p.engine.time_step = 0.5 * allowed;
    const Packing k = make_packing(p);
    ASSERT_GT(k.particles.size(), 30u);  // the box filled to its height: about 60 blocks
    {
      PrismWorld probe(p.engine);
      for (const auto& q : k.particles) probe.add_particle(ConvexPolygon(q.vertices.begin(), q.vertices.end()), p.block.thickness);
      EXPECT_NEAR(probe.critical_time_step(), crit, 1e-9 * crit) << "the engine's critical step is not the contact law's";
    }

    // The study's largest pressure, and 250 kPa: eleven times it, a quarter of σ_p.
    for (double P : {22.06e3, 250e3}) {
      for (const std::string& name : preset_names()) {
        ShearRunParams r;
        r.packing = p;
        r.fidelity = preset(name);
        r.fidelity.shear_rate = 0.2;
        r.fidelity.max_shear_displacement = 0.005;  // half a fragment
        r.fidelity.sample_interval = 0.0005;
        r.analysis_window = 0.005;
        r.snapshot_interval = 0.0025;
        r.confining_pressure = P;
        const double dt = r.fidelity.time_step;
        SCOPED_TRACE(fmt::format("P = {} Pa, preset {}: Δt = {} s, allowed {:.4g} s", P, name, dt, allowed));
        if (dt > allowed) {
          // Refused before anything runs, naming the step, the limit and the critical step.
          try {
            run_shear_test(k, r);
            ADD_FAILURE() << "a time step above the fragments' limit was accepted";
          } catch (const Error& e) {
            const std::string m = e.what();
            EXPECT_EQ(e.code(), ErrorCode::invalid_input) << m;
            EXPECT_NE(m.find(fmt::format("time_step = {:.6g} s exceeds the allowed", dt)), std::string::npos) << m;
            EXPECT_NE(m.find("critical time step"), std::string::npos) << m;
          }
          continue;
        }
        if (P <= 22.06e3) {
          // The study's loads: complete and sane, overlaps as on the study's blocks.
          expect_sane(run_shear_test(k, r), k);
          continue;
        }
        // Far beyond them the contacts crush (σ_p caps the contact stress, the plastic overlap
        // grows until the corners carry the load) and whether the crushing passes the guard's
        // half of a side depends on the contact network: either outcome is allowed, but
        // only these two.
        try {
          expect_sane(run_shear_test(k, r), k, 0.5);
        } catch (const Error& e) {
          const std::string m = e.what();
          EXPECT_EQ(e.code(), ErrorCode::numerical_blowup) << m;
          EXPECT_NE(m.find("overlap"), std::string::npos) << m;
          EXPECT_NE(m.find(fmt::format("loading.pressure = {} Pa", P)), std::string::npos) << m;
        }
      }
    }
  }
  // Both outcomes occur: the paper's step runs on the 15 x 10 mm bed and is refused on the
  // 10 x 7.5 mm one; the coarse presets are refused on both.
  EXPECT_LE(preset("paper").time_step, allowed_steps[0]);
  EXPECT_GT(preset("paper").time_step, allowed_steps[1]);
  EXPECT_GT(preset("draft").time_step, allowed_steps[0]);
}

// ---- A long run of a settled, confined bed --------------------------------------------------

// 60 x 40 x 40 mm blocks in a brick bed of 4 columns x 6 rows (21 blocks, six deep) in an open
// box of fixed walls, under a free lid (1 kg, rotation free) carrying N = P L t at the study's
// largest P, breakage off (c = ∞). Settled with a global damping (5 /s, 0.5 s), the lid lowered
// and its load ramped over 0.1 s, settled 0.4 s more with damping, then 1 s without it: the
// state the long run starts from.
struct ConfinedBed {
  std::unique_ptr<PrismWorld> world;
  BoxWalls walls;
  std::uint32_t lid = 0;
  double length = 0.0;  // L, m
  double load = 0.0;    // N, N
  double weight = 0.0;  // of the particles, N
  BlockSpec block{0.060, 0.040, 0.040};
};

ConfinedBed settled_confined_bed(double time_step_fraction) {
  ConfinedBed b;
  EngineParams e;
  e.time_step = time_step_fraction * closed_form_critical_step(e, b.block.width, b.block.height, b.block.thickness);
  b.world = std::make_unique<PrismWorld>(e);
  PrismWorld& w = *b.world;
  const double gap = 0.001, jitter = 0.02;
  const int columns = 4, rows = 6;
  b.length = columns * (b.block.width + gap + b.block.height * std::sin(jitter));  // place_brick_bed's pitch
  b.walls = add_open_box(w, b.length, 0.5);
  Rng rng(3);
  place_brick_bed(w, rng, columns, rows, b.block, 0.0, 0.0, gap, jitter);
  b.weight = w.total_mass() * -e.gravity.y();
  auto steps = [&](double seconds) { return static_cast<std::uint64_t>(std::llround(seconds / e.time_step)); };
  w.set_global_damping(5.0);
  w.run(steps(0.5));
  double top = 0.0;
  for (const ConvexPolygon& s : w.world_shapes()) top = std::max(top, bounding_box(s).hi.y());
  const double lid_mass = 1.0, lid_weight = lid_mass * -e.gravity.y();
  b.load = 22.06e3 * b.length * b.block.thickness;
  b.lid = w.add_lid("lid", ConvexPolygon::box(0.001, top + 0.001, b.length - 0.001, top + 0.021), lid_mass, lid_weight);
  const std::uint64_t ramp = steps(0.1);
  for (std::uint64_t k = 1; k <= ramp; ++k) {
    w.set_lid_load(b.lid, lid_weight + (b.load - lid_weight) * static_cast<double>(k) / static_cast<double>(ramp));
    w.step();
  }
  w.run(steps(0.4));
  w.set_global_damping(0.0);
  w.run(steps(1.0));
  return b;
}

// Mechanical energy of the bed, J: particles (kinetic, gravity about y = 0), the lid (kinetic,
// and the potential N y of its constant load, its own weight included) and the elastic energy
// of the contacts: ½ (E / l) (V − V_p)² / A_c normal (exact for a face contact, V = A_c δ) plus
// |f_t|² / (2 κ k) tangential.
double mechanical_energy(const PrismWorld& w, std::uint32_t lid) {
  const Boundary<PrismMode>& b = w.boundary(lid);
  double e = w.kinetic_energy() + w.potential_energy();
  e += 0.5 * b.mass * b.velocity.squaredNorm() + 0.5 * b.inertia * b.angular_velocity * b.angular_velocity;
  e += b.load * b.position.y();
  const EngineParams& p = w.params();
  for (const auto& c : w.pairs()) {
    if (!c.active) continue;
    const double l = w.length_scale(c.i) + (c.with_boundary() ? 0.0 : w.length_scale(c.j));
    const double k = contact_stiffness(p.youngs_modulus, c.contact_area, l);
    const double v = std::max(0.0, c.volume - c.history.plastic_volume);
    e += 0.5 * (p.youngs_modulus / l) * v * v / c.contact_area;
    e += c.history.tangential_force.squaredNorm() / (2.0 * p.tangential_stiffness_ratio * k);
  }
  return e;
}

TEST(ExtremesLongRun, TenMillionStepsOfASettledConfinedBedWithoutDriftOrEnergyGrowth) {
  // Δt = 0.69 of the critical step, just below the limit the engine accepts: 25.5 µs, so 10⁷
  // steps are 255 s simulated and take ~60 s here on one core (170 k steps/s for 21 blocks and
  // a lid; sampling every 10⁴ steps costs nothing).
  constexpr double kFraction = 0.69;
  constexpr std::uint64_t kSteps = 10'000'000, kEvery = 10'000;
  constexpr std::size_t kSamples = kSteps / kEvery, kWindow = kSamples / 10;
  ConfinedBed bed = settled_confined_bed(kFraction);
  PrismWorld& w = *bed.world;
  const double h = bed.block.height, L = bed.length;
  const double mgh = bed.weight * h;
  const std::size_t n = w.particle_count();
  const double mass0 = w.total_mass();
  const std::vector<std::uint64_t> ids0 = w.ids();
  const double overlap0 = w.max_overlap_depth();
  const double energy0 = mechanical_energy(w, bed.lid);
  ASSERT_GT(overlap0, 0.0);

  auto mean = [](const std::vector<double>& v, std::size_t begin, std::size_t end) {
    double sum = 0.0;
    for (std::size_t i = begin; i < end; ++i) sum += v[i];
    return sum / static_cast<double>(end - begin);
  };
  auto largest = [](const std::vector<double>& v, std::size_t begin, std::size_t end) {
    return *std::max_element(v.begin() + static_cast<long>(begin), v.begin() + static_cast<long>(end));
  };
  std::vector<double> lid_y, lid_q, ke, energy;
  std::size_t outside = 0;
  std::string first_outside;
  double worst_lid_force = 0.0, worst_support = 0.0, worst_floor = 0.0, worst_overlap_change = 0.0;
  for (std::size_t s = 0; s < kSamples; ++s) {
    w.run(kEvery);
    const Boundary<PrismMode>& lid = w.boundary(bed.lid);
    ASSERT_TRUE(finite(lid.position) && std::isfinite(lid.orientation)) << "step " << w.step_count();
    for (std::size_t i = 0; i < n; ++i)
      ASSERT_TRUE(finite(w.positions()[i]) && finite(w.velocities()[i]) && std::isfinite(w.angular_velocities()[i]))
          << "particle " << i << " at step " << w.step_count();
    lid_y.push_back(lid.position.y());
    lid_q.push_back(lid.orientation);
    ke.push_back(w.kinetic_energy() + 0.5 * lid.mass * lid.velocity.squaredNorm() +
                 0.5 * lid.inertia * lid.angular_velocity * lid.angular_velocity);
    energy.push_back(mechanical_energy(w, bed.lid));
    // Inside the box [0, L] x [0, under the lid], to twice the deepest overlap.
    const double tol = 2.0 * w.max_overlap_depth() + 1e-9;
    const LidFace face = lid_bottom_face(std::vector<Vec2>(lid.world_shape.begin(), lid.world_shape.end()));
    for (std::size_t i = 0; i < n; ++i)
      for (const Vec2& q : w.world_shapes()[i])
        if ((q.x() < -tol || q.x() > L + tol || q.y() < -tol || face.above(q, tol)) && outside++ == 0)
          first_outside = fmt::format("particle {} vertex ({:.6f}, {:.6f}) m at step {}", i, q.x(), q.y(), w.step_count());
    // Static equilibrium at this very step: the particles push the lid up with exactly its
    // load, and the walls carry the load plus the particles' weight (the floor nearly all of
    // it: the walls' share is their friction on the few blocks that touch them).
    const double support = -(w.boundary(bed.walls.floor).contact_force.y() + w.boundary(bed.walls.left).contact_force.y() +
                             w.boundary(bed.walls.right).contact_force.y());
    worst_lid_force = std::max(worst_lid_force, std::abs(lid.contact_force.y() - bed.load) / bed.load);
    worst_support = std::max(worst_support, std::abs(support - (bed.load + bed.weight)) / (bed.load + bed.weight));
    worst_floor = std::max(worst_floor, std::abs(-w.boundary(bed.walls.floor).contact_force.y() - (bed.load + bed.weight)) /
                                            (bed.load + bed.weight));
    worst_overlap_change = std::max(worst_overlap_change, std::abs(w.max_overlap_depth() - overlap0) / overlap0);
  }
  ::testing::Test::RecordProperty("lid_drift_m", fmt::format("{:.3e}", lid_y.back() - lid_y.front()));

  // Nothing left the box, nothing was created or lost.
  EXPECT_EQ(outside, 0u) << "first: " << first_outside;
  EXPECT_EQ(w.particle_count(), n);
  EXPECT_EQ(w.ids(), ids0);
  EXPECT_EQ(w.total_mass(), mass0);
  EXPECT_TRUE(w.breakage_events().empty());

  // No drift of the lid between the first and the last tenth of the run: below 1e-6 h (40 nm),
  // a fiftieth of the deepest contact overlap of the settled bed (1.9 µm), so that creep
  // (ratcheting of the tangential springs, a slowly yielding contact) shows long before it
  // amounts to a visible settlement; at rest the lid does not move at all (measured: 0, and
  // 0.66 µm at Δt = 0.69 Δt_crit). Likewise its rotation, as the displacement of its ends.
  EXPECT_LT(std::abs(mean(lid_y, kSamples - kWindow, kSamples) - mean(lid_y, 0, kWindow)), 1e-6 * h);
  EXPECT_LT(std::abs(mean(lid_q, kSamples - kWindow, kSamples) - mean(lid_q, 0, kWindow)) * 0.5 * L, 1e-6 * h);
  // Kinetic energy (particles and lid) never grows: the last tenth no higher than the first (to
  // round-off, 1e-18 of m g h), and everywhere a vanishing fraction (1e-12) of the particles'
  // m g h = 0.73 J, i.e. speeds below √(2e-12 g h) ≈ 0.9 µm/s (measured: 9e-22 J in the first
  // tenth, 2e-25 J in the last; at 0.69 Δt_crit it grows from 7e-6 to 1.1e-5 J).
  EXPECT_LE(largest(ke, kSamples - kWindow, kSamples), largest(ke, 0, kWindow) + 1e-18 * mgh);
  EXPECT_LT(largest(ke, 0, kSamples), 1e-12 * mgh);
  // Mechanical energy does not increase over the run: contacts only dissipate (damping,
  // friction). Tolerance 1e-9 of N h + m g h: a lid rising by 0.04 nm, far below the drift bound.
  for (std::size_t s = 0; s < kSamples; ++s)
    ASSERT_LE(energy[s], energy0 + 1e-9 * (bed.load * h + mgh)) << "sample " << s << " at step " << (s + 1) * kEvery;
  // Static equilibrium at every sample (a 1e-6 mismatch is a residual acceleration of the lid of
  // 2e-4 m/s²; measured 5e-11, while the period-2 oscillation above 0.6 Δt_crit gives ~1).
  EXPECT_LT(worst_lid_force, 1e-6);
  EXPECT_LT(worst_support, 1e-6);
  EXPECT_LT(worst_floor, 0.02);
  // The overlaps are those of the settled bed throughout (within 0.1 %), i.e. bounded.
  EXPECT_LT(worst_overlap_change, 1e-3);
  EXPECT_LT(overlap0, 1e-3 * h);
}

// A bed at rest must stay at rest at every time step the engine accepts (Δt <= 0.7 Δt_crit).
// Found by this file: with the one-contact critical step (2 √(m/k), a block against one wall)
// this bed, settled at 0.69 of it, fell into a period-2 oscillation of the whole bed (from
// 0.61 up; at rest at 0.60 and below): every particle jumped ~1.2 µm each step, contacts
// opened every other step and the lid's contact force alternated between 0 and 437 N under
// N = 218 N, while the full-step velocities (what one samples) stayed small. A block in a bed
// is held by contacts above and below: the network's highest frequency is √2 higher, and the
// engine's critical step is now that of the two-face mode. 0.69 of it is 0.49 of the old one.
TEST(ExtremesLongRun, ASettledBedIsAtRestAtEveryAcceptedTimeStep) {
  ConfinedBed bed = settled_confined_bed(0.69);
  PrismWorld& w = *bed.world;
  for (int k = 0; k < 2; ++k) {
    const std::vector<Vec2> before = w.positions();
    w.step();
    double jump = 0.0;
    for (std::size_t i = 0; i < before.size(); ++i) jump = std::max(jump, (w.positions()[i] - before[i]).norm());
    EXPECT_LT(jump, 1e-9 * bed.block.height) << "step " << w.step_count();
    EXPECT_NEAR(w.boundary(bed.lid).contact_force.y(), bed.load, 1e-6 * bed.load) << "step " << w.step_count();
  }
}

}  // namespace
