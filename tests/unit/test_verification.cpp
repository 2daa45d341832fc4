// Verification of the engine against closed-form answers (docs/model.md, "Contact law", "Time
// stepping"): collisions, rest, friction on an incline, a stack, plastic crushing, a fast impact.
#include <cmath>

#include <gtest/gtest.h>

#include "closed_forms.hpp"
#include "shapes.hpp"

#include "rubble/bed.hpp"
#include "rubble/error.hpp"
#include "rubble/world.hpp"

using namespace rubble;
using rubble::testing::box;
using rubble::testing::random_convex;
using rubble::testing::restitution_without_tension;

namespace {

constexpr double kW = 0.030, kH = 0.020, kT = 0.040;

EngineParams no_gravity(double zeta) {
  EngineParams p;
  p.gravity = Vec2(0, 0);
  p.damping_ratio = zeta;
  return p;
}

// Time step as a fraction of the critical step of a throw-away world with the same blocks.
double fraction_of_critical(EngineParams p, double fraction) {
  PrismWorld probe(p);
  probe.add_particle(box(0, 0, kW, kH), kT);
  probe.add_particle(box(0, 0, kW, 0.024), kT);
  return fraction * probe.critical_time_step();
}

struct Collision {
  double momentum_error;     // |p_after - p_before| / (m v)
  double energy_ratio;       // KE_after / KE_before
  double restitution;        // separation speed / approach speed
};

// Two blocks meet face to face (A's right face, 20 mm high, against B's left face, 24 mm high,
// so the chord is A's whole face and the contact stiffness stays constant).
Collision head_on(double zeta, double dt_fraction, double speed) {
  EngineParams p = no_gravity(zeta);
  p.time_step = fraction_of_critical(p, dt_fraction);
  PrismWorld w(p);
  const double gap = 1e-4;
  w.add_particle(box(0, 0, kW, kH), kT, Vec2(speed, 0));
  w.add_particle(box(kW + gap, -0.002, kW + gap + kW, 0.022), kT, Vec2(-speed, 0));
  const Vec2 p0 = w.linear_momentum();
  const double ke0 = w.kinetic_energy();
  const double approach = 2 * speed;
  bool touched = false;
  for (int s = 0; s < 2000000; ++s) {
    w.step();
    if (w.active_contacts() > 0) touched = true;
    if (touched && w.active_contacts() == 0) break;
  }
  EXPECT_TRUE(touched);
  // Let them drift apart a little more, out of contact.
  w.run(100);
  const Vec2 p1 = w.linear_momentum();
  const double m = w.masses()[0];
  Collision c;
  c.momentum_error = (p1 - p0).norm() / (m * speed);
  c.energy_ratio = w.kinetic_energy() / ke0;
  c.restitution = (w.velocities()[1].x() - w.velocities()[0].x()) / approach;
  return c;
}

}  // namespace

TEST(Verification, HeadOnCollisionConservesMomentumAndEnergyWithoutDamping) {
  const Collision c = head_on(0.0, 0.1, 0.1);
  EXPECT_LT(c.momentum_error, 1e-13);
  EXPECT_NEAR(c.energy_ratio, 1.0, 0.01);
  EXPECT_NEAR(c.restitution, 1.0, 0.01);
}


TEST(Verification, RestitutionMatchesDampingRatio) {
  // The classical e = exp(-pi zeta / sqrt(1 - zeta^2)) assumes the dashpot may pull at the end of
  // the contact. The contact law (docs/model.md, "Normal force") clips f_n at zero (no adhesion),
  // which ends the contact slightly earlier and raises e; the two agree within 5 % up to zeta =
  // 0.15 (the difference grows as zeta^2). So: the classical value within 5 % where it applies, and
  // the exact no-tension solution over the whole range: within 3 % at dt = 0.1 dt_crit and, since
  // the dashpot sees the half-step velocity (a first-order lag), within 0.6 % at dt = 0.02 dt_crit.
  for (double zeta : {0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.5}) {
    const double exact = restitution_without_tension(zeta);
    const double classical = std::exp(-M_PI * zeta / std::sqrt(1 - zeta * zeta));
    const Collision c = head_on(zeta, 0.1, 0.1);
    EXPECT_LT(c.momentum_error, 1e-13) << "zeta " << zeta;
    if (zeta <= 0.15) {
      EXPECT_NEAR(c.restitution, classical, 0.05 * classical) << "zeta " << zeta;
    }
    EXPECT_NEAR(c.restitution, exact, 0.03 * exact) << "zeta " << zeta;
    const Collision fine = head_on(zeta, 0.02, 0.1);
    EXPECT_NEAR(fine.restitution, exact, 0.006 * exact) << "zeta " << zeta << " at 0.02 dt_crit";
  }
}

TEST(Verification, BlockAtRestOnTheFloorCarriesItsWeightWithoutDrift) {
  EngineParams p;
  PrismWorld w(p);
  const auto walls = add_open_box(w, 0.2, 0.1);
  w.add_particle(box(0.08, 0.0, 0.08 + kW, kH), kT);
  const double weight = w.total_mass() * 9.81;
  w.run(40000);  // 0.2 s: the bounce of the first contact decays (zeta = 0.2)
  const double y0 = w.positions()[0].y();
  const double x0 = w.positions()[0].x();
  double worst = 0.0;
  for (int chunk = 0; chunk < 100; ++chunk) {
    w.run(1000);
    worst = std::max(worst, std::abs(-w.boundary(walls.floor).contact_force.y() / weight - 1.0));
  }
  EXPECT_LT(worst, 1e-3);
  EXPECT_LT(std::abs(w.positions()[0].y() - y0), 1e-9);
  EXPECT_LT(std::abs(w.positions()[0].x() - x0), 1e-9);
  EXPECT_LT(std::abs(w.orientations()[0]), 1e-9);
}

namespace {
// A block on a floor with gravity tilted by theta (an incline); returns its x displacement and
// the measured acceleration over `seconds` after the tilt.
std::pair<double, double> incline(double tan_theta, double seconds) {
  EngineParams p;
  PrismWorld w(p);
  w.add_fixed_wall("floor", box(-1.0, -0.05, 1.0, 0.0));
  w.add_particle(box(-0.015, 0.0, 0.015, kH), kT);
  w.run(40000);  // at rest under vertical gravity
  const double theta = std::atan(tan_theta);
  w.set_gravity(Vec2(9.81 * std::sin(theta), -9.81 * std::cos(theta)));
  const double x0 = w.positions()[0].x();
  w.run(2000);  // the normal force settles to m g cos(theta)
  const double x1 = w.positions()[0].x(), v1 = w.velocities()[0].x(), t1 = w.time();
  w.run(static_cast<std::uint64_t>(seconds / p.time_step));
  const double a = (w.velocities()[0].x() - v1) / (w.time() - t1);
  (void)x1;
  return {w.positions()[0].x() - x0, a};
}
}  // namespace

TEST(Verification, BlockOnInclineSticksBelowAndSlidesAboveFriction) {
  const double mu = EngineParams{}.friction_wall;
  const auto [stick_dx, stick_a] = incline(0.9 * mu, 0.2);
  EXPECT_LT(std::abs(stick_dx), 1e-6) << "moved " << stick_dx << " m at tan(theta) = 0.9 mu";
  const auto [slide_dx, slide_a] = incline(1.1 * mu, 0.2);
  const double theta = std::atan(1.1 * mu);
  const double expected = 9.81 * (std::sin(theta) - mu * std::cos(theta));
  EXPECT_GT(slide_dx, 0.5 * expected * 0.2 * 0.2 * 0.9);
  EXPECT_NEAR(slide_a, expected, 0.02 * expected);
}

TEST(Verification, FloorCarriesTheWeightOfAStackOfFive) {
  EngineParams p;
  PrismWorld w(p);
  const auto walls = add_open_box(w, 0.2, 0.3);
  for (int k = 0; k < 5; ++k) {
    const double width = (k % 2 == 0) ? 0.030 : 0.026;
    const double x0 = 0.1 - 0.5 * width;
    const double y0 = k * (kH + 1e-4);
    w.add_particle(box(x0, y0, x0 + width, y0 + kH), kT);
  }
  const double weight = w.total_mass() * 9.81;
  w.run(60000);
  EXPECT_NEAR(-w.boundary(walls.floor).contact_force.y(), weight, 1e-3 * weight);
  // Still a stack: every block above the previous one.
  for (int k = 1; k < 5; ++k) EXPECT_GT(w.positions()[k].y(), w.positions()[k - 1].y() + 0.9 * kH);
}

TEST(Verification, CrushingIsCappedAndNotRecovered) {
  // A block between the floor and a plate that moves down into it, then back up.
  EngineParams p;
  p.gravity = Vec2(0, 0);
  PrismWorld w(p);
  const auto floor = w.add_fixed_wall("floor", box(-0.1, -0.05, 0.1, 0.0));
  const double plate_y = kH + 1e-5;
  const auto plate = w.add_driven_wall("plate", box(-0.1, plate_y, 0.1, plate_y + 0.05), Vec2(0, -0.01));
  w.add_particle(box(-0.015, 0.0, 0.015, kH), kT);
  const double cap = p.plastic_limit * kW * kT;
  // Elastic depth at the cap for a wall contact: sigma_p l / E.
  const double l = w.length_scale(0);
  const double elastic_depth = p.plastic_limit * l / p.youngs_modulus;
  // Press until the plate has moved 20 elastic depths past first contact.
  const double press = 20.0 * elastic_depth + 1e-5;
  w.run(static_cast<std::uint64_t>(press / 0.01 / p.time_step));
  const double f_loaded = w.boundary(plate).contact_force.y();
  EXPECT_NEAR(f_loaded, cap, 0.02 * cap);  // the plate carries sigma_p A_c (dynamic: +-2 %)
  EXPECT_LE(f_loaded, cap * (1 + 1e-12) + 1e-9);
  EXPECT_LE(-w.boundary(floor).contact_force.y(), cap * (1 + 1e-12) + 1e-9);
  // Unload: back up by three elastic depths. An elastic contact would still push with nearly
  // the full force; a crushed one has lost it.
  w.set_boundary_velocity(plate, Vec2(0, 0.01));
  w.run(static_cast<std::uint64_t>(3.0 * elastic_depth / 0.01 / p.time_step));
  EXPECT_LT(w.boundary(plate).contact_force.y(), 0.02 * cap);
  // The block and the plate still overlap (crushed material) or have just parted.
  EXPECT_GT(w.boundary(plate).world_shape[0].y(), 0.0);
}

TEST(Verification, FastImpactOnTheFloorNeverPassesThrough) {
  for (double angle : {0.0, 0.5, M_PI / 4}) {
    EngineParams p;
    PrismWorld w(p);
    w.add_fixed_wall("floor", box(-1.0, -0.05, 1.0, 0.0));
    w.add_particle(transformed(ConvexPolygon::rectangle(kW, kH), Vec2(0, 0.03), angle), kT, Vec2(0, -10.0));
    double lowest = 1.0;
    for (int s = 0; s < 20000; ++s) {
      w.step();
      for (const Vec2& v : w.world_shapes()[0]) lowest = std::min(lowest, v.y());
    }
    // Flat, the plastic cap sigma_p w t stops it within KE / (sigma_p w t) = 0.9 mm; corner first,
    // the chord grows with depth (2 d at 45 degrees) and the crushing depth is
    // sqrt(KE / (sigma_p t)) = 5.2 mm. Either way far less than half a block.
    EXPECT_GT(lowest, -0.5 * kH) << "angle " << angle;
    EXPECT_GT(w.positions()[0].y(), 0.0) << "angle " << angle;
    EXPECT_GE(w.velocities()[0].y(), -1.0) << "angle " << angle;  // stopped or bounced
  }
}
