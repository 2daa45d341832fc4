// The World's breakage pass (docs/model.md, "Breakage"): the failure search over the particles
// after the contact forces of a step are known, the splits in particle order, and the time-step
// rule for the fragments. Written against the mode traits (prism.hpp) like world.cpp; the
// explicit instantiations at the end list the modes.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <mutex>
#include <vector>

#include "parallel.hpp"
#include "rubble/polyhedron_mode.hpp"
#include "rubble/world.hpp"

namespace rubble {

using detail::parallel_for;

// ---------------------------------------------------------------------------------------------
// Breakage (docs/model.md, "Breakage")
//
// Runs after the contact forces of the step are known. Each particle below the generation limit
// with at least two active contacts is searched for its failure plane (in parallel: every
// particle writes only its own result); the failures are then applied in particle order, which
// keeps the result independent of the thread count. A split replaces the parent by one fragment
// at its index and appends the other, hands each contact to the fragment that holds its point,
// and re-sums the forces so that the second half-kick of the step sees the fragments.
//
// Time step: a candidate plane whose fragments would have a critical time step below
// time_step / time_step_safety is refused (counted in refused_time_step); the search moves on to
// the next failing plane, and a particle with no admissible plane does not break
// (refused_failures). A fragment therefore never makes the run unstable.

template <class Mode>
void World<Mode>::breakage_pass() {
  ++breakage_counters_.passes;
  detail::Lap lap;
  const std::size_t n = position_.size();
  ensure_pair_index();  // (the force sum of this step built it)
  const double min_dt = params_.time_step / params_.time_step_safety;
  const bool refuse_small = fragment_time_step_ == FragmentTimeStep::refuse;
  struct Failure {
    std::uint32_t particle;
    FailureSearch search;
    std::int64_t contact_particle;
    int contact_boundary;
  };
  std::vector<Failure> failures;
  std::mutex failures_mutex;
  // Touched only by the particles that reach the full search (and only when non-zero), so that
  // the common case takes no locked instruction.
  std::atomic<std::uint64_t> candidates{0}, refused{0}, refused_dt{0}, slivers{0};
  constexpr auto relaxed = std::memory_order_relaxed;
  // The force sum of this step (just before, in step()) counted each particle's contacts and
  // summed their loads.
  // The search is the expensive part of breakage: parallel from fewer particles than the rest.
  parallel_for(static_cast<int>(n), params_.threads, std::max(1, params_.parallel_min_items / 8), [&](int ii) {
    const auto i = static_cast<std::uint32_t>(ii);
    const LoadSum& sum = load_sum_[i];
    if (sum.contacts < 2) {
      check_skip_[i] = 1;
      return;
    }
    if (generation_[i] >= breakage_.generation_limit) {
      check_skip_[i] = 2;
      return;
    }
    check_skip_[i] = 0;
    // The force bound first, from the force sum's totals (the same additions, in pair order, as
    // a pass over the particle's pairs): most particles of a bed carry far too little to fail on
    // any line, and are done with here without reading their pairs.
    const double min_line = breakage_.min_line_fraction * longest_edge_[i];
    if (longest_failing_line(sum.magnitude, sum.resultant.norm(), thickness_[i], breakage_) < min_line) return;
    // The loads, from the particle's active pairs in pair order (the pair stores the force on j;
    // particle i of the pair feels the opposite).
    thread_local std::vector<typename Mode::Load> loads;
    loads.clear();
    for (std::uint32_t q = pair_start_[i]; q < pair_start_[i + 1]; ++q) {
      const std::uint32_t k = pair_list_[q];
      const ContactPair<Mode>& p = pairs_[k];
      if (!p.active) continue;
      loads.push_back({p.point, p.i == i ? Vec(-p.force) : p.force, static_cast<int>(k)});
    }
    std::uint64_t dt_refusals = 0;
    const double t = thickness_[i];
    // The search's fragments are outlines in the base plane (in prism mode, the fragments
    // themselves): their time step is that of a prism of the particle's (mean) thickness.
    auto outline_step = [&](const ConvexPolygon& s) {
      return PrismMode::critical_time_step(params_, s, t, PrismMode::mass(s, t, params_.density));
    };
    auto admissible = [&](const ConvexPolygon& a, const ConvexPolygon& b) {
      if (outline_step(a) < min_dt || outline_step(b) < min_dt) {
        ++dt_refusals;
        return false;
      }
      return true;
    };
    FailureSearch r = Mode::find_failure(world_shape_[i], t, loads, breakage_,
                                         refuse_small ? FragmentPredicate(admissible) : FragmentPredicate{},
                                         original_width_[i]);
    if (r.evaluated > 0) candidates.fetch_add(static_cast<std::uint64_t>(r.evaluated), relaxed);
    if (r.rejected > 0) refused.fetch_add(static_cast<std::uint64_t>(r.rejected), relaxed);
    if (dt_refusals > 0) refused_dt.fetch_add(dt_refusals, relaxed);
    if (r.slivers > 0) slivers.fetch_add(static_cast<std::uint64_t>(r.slivers), relaxed);
    if (r.best || r.rejected > 0) {  // (no best and no refusal: every failing line was a sliver)
      Failure f{i, std::move(r), -1, -1};
      if (f.search.best) {
        const ContactPair<Mode>& cp = pairs_[static_cast<std::size_t>(f.search.best->contact)];
        if (cp.with_boundary()) {
          f.contact_boundary = static_cast<int>(cp.boundary());
        } else {
          f.contact_particle = static_cast<std::int64_t>(id_[cp.i == i ? cp.j : cp.i]);
        }
      }
      std::lock_guard<std::mutex> lock(failures_mutex);
      failures.push_back(std::move(f));
    }
  });
  std::sort(failures.begin(), failures.end(),
            [](const Failure& x, const Failure& y) { return x.particle < y.particle; });
  // Particles with too few contacts, at the generation limit, and the rest (checked: by the
  // force bound or the full search).
  std::uint64_t few = 0, gen = 0;
  for (std::size_t i = 0; i < n; ++i) {
    few += check_skip_[i] == 1;
    gen += check_skip_[i] == 2;
  }
  const std::uint64_t checks = n - few - gen;
  breakage_counters_.particle_checks += checks;
  breakage_counters_.candidates += candidates.load();
  breakage_counters_.skipped_few_contacts += few;
  breakage_counters_.skipped_generation += gen;
  breakage_counters_.refused_planes += refused.load();
  breakage_counters_.refused_time_step += refused_dt.load();
  breakage_counters_.sliver_planes += slivers.load();

  profile_.breakage_search += lap();

  bool any = false;
  for (const Failure& f : failures) {
    const std::uint32_t i = f.particle;
    std::optional<std::pair<Shape, Shape>> parts;
    if (f.search.best && f.search.fragments) parts = Mode::fragments(world_shape_[i], f.search);
    if (!parts) {
      ++breakage_counters_.refused_failures;
      continue;
    }
    const CandidatePlane& c = *f.search.best;
    const auto& [left, right] = *parts;
    // Fragment [0] (kept at index i) is the critical part: the one the failure was evaluated on.
    const Shape& keep = c.side > 0 ? left : right;
    const Shape& other = c.side > 0 ? right : left;
    BreakageEvent<Mode> e;
    e.time = time_;
    e.shear_displacement = shear_displacement_;
    e.parent_id = id_[i];
    e.parent_generation = generation_[i];
    e.plane_point = Mode::lift_point(world_shape_[i], c.origin);
    e.plane_end = Mode::lift_point(world_shape_[i], c.end);
    e.plane_normal = Mode::lift_direction(world_shape_[i], c.fragment_normal());
    e.shear_stress = c.shear_stress;
    e.normal_stress = c.normal_stress;
    e.failure = c.failure;
    e.contact_particle = f.contact_particle;
    e.contact_boundary = f.contact_boundary;
    if (!apply_split(i, keep, other, e.plane_point, e.plane_end)) continue;
    e.fragment_ids[0] = id_[i];
    e.fragment_ids[1] = id_.back();
    events_.push_back(e);
    ++breakage_counters_.splits;
    any = true;
  }
  if (any) accumulate_forces();
  profile_.splits += lap();
}

template <class Mode>
bool World<Mode>::split_particle(std::uint32_t i, const Vec& a, const Vec& b) {
  const double min_measure = breakage_.min_fragment_area_fraction * Mode::measure(world_shape_.at(i));
  const auto parts = Mode::split(world_shape_[i], a, b, min_measure);
  if (!parts) return false;
  return apply_split(i, parts->first, parts->second, a, b);
}

template <class Mode>
bool World<Mode>::apply_split(std::uint32_t i, const Shape& keep, const Shape& append, const Vec& a,
                              const Vec& b) {
  const Vec xp = position_[i];
  const Vec vp = velocity_[i];
  const AngularVelocity wp = angular_velocity_[i];
  const double mp = mass_[i];
  const int generation = generation_[i] + 1;
  const double size_keep = Mode::measure(keep), size_append = Mode::measure(append);
  // Exact mass conservation: the second fragment takes what the first does not.
  const double m_keep = mp * size_keep / (size_keep + size_append);
  const double m_append = mp - m_keep;
  const Vec c_keep = Mode::centroid(keep), c_append = Mode::centroid(append);
  const auto j = static_cast<std::uint32_t>(position_.size());

  // Append the second fragment (same thickness), then redefine the parent as the first.
  grow_particle_arrays(thickness_[i]);
  set_particle_shape(i, keep, Mode::point_velocity(vp, wp, c_keep - xp), wp, m_keep, generation);
  set_particle_shape(j, append, Mode::point_velocity(vp, wp, c_append - xp), wp, m_append, generation);
  // A mass-scaled parent's fragments keep its ratio of weight to inertia.
  gravity_scale_[j] = gravity_scale_[i];
  original_width_[j] = original_width_[i];
  fit_fragment_to_time_step(i);
  fit_fragment_to_time_step(j);

  // Contacts: those whose point lies on the appended fragment's side of the cut move to it.
  const double side_append = Mode::side(keep, a, b, c_append);
  for (ContactPair<Mode>& p : pairs_) {
    const bool involves = p.i == i || (!p.with_boundary() && p.j == i);
    if (!involves) continue;
    if (!p.active) continue;  // candidates without contact are found again by the rebuild
    const double s = Mode::side(keep, a, b, p.point);
    if (s * side_append <= 0.0) continue;  // on the kept side (or on the cut: kept)
    if (p.with_boundary()) {
      p.i = j;
    } else if (p.j == i) {
      p.j = j;  // (p.i, i) -> (p.i, j), still p.i < j
    } else {
      // (i, q) -> (q, j): the pair's bodies swap roles, so its vectors change sign.
      p.i = p.j;
      p.j = j;
      p.normal = -p.normal;
      p.force = -p.force;
      p.history.tangential_force = -p.history.tangential_force;
    }
  }
  std::sort(pairs_.begin(), pairs_.end(),
            [](const ContactPair<Mode>& x, const ContactPair<Mode>& y) { return x.key() < y.key(); });
  pair_index_stale_ = true;
  rebuild_requested_ = true;
  return true;
}

template <class Mode>
void World<Mode>::fit_fragment_to_time_step(std::uint32_t i) {
  const double allowed = params_.time_step_safety * critical_time_step_of_particle(i);
  const double dt = params_.time_step;
  if (dt <= allowed) return;
  if (fragment_time_step_ == FragmentTimeStep::adaptive) {
    params_.time_step = allowed;
    ++breakage_counters_.time_step_reductions;
  } else if (fragment_time_step_ == FragmentTimeStep::mass_scaling) {
    // dt_crit grows as sqrt(m): the factor (dt / allowed)^2 makes the fragment's step exactly
    // dt / safety; a hair more so that rounding cannot leave it just below.
    const double factor = (dt / allowed) * (dt / allowed) * (1.0 + 1e-12);
    const double added = mass_[i] * (factor - 1.0);
    breakage_counters_.added_mass += added;
    ++breakage_counters_.mass_scaled_fragments;
    mass_[i] += added;
    inv_mass_[i] = 1.0 / mass_[i];
    inertia_[i] *= factor;
    inv_inertia_[i] = Mode::inverse(inertia_[i]);
    gravity_scale_[i] /= factor;
  }
}

template void World<PrismMode>::breakage_pass();
template bool World<PrismMode>::split_particle(std::uint32_t, const Vec2&, const Vec2&);
template bool World<PrismMode>::apply_split(std::uint32_t, const ConvexPolygon&, const ConvexPolygon&, const Vec2&,
                                            const Vec2&);
template void World<PrismMode>::fit_fragment_to_time_step(std::uint32_t);
template void World<PolyhedronMode>::breakage_pass();
template bool World<PolyhedronMode>::split_particle(std::uint32_t, const Vec3&, const Vec3&);
template bool World<PolyhedronMode>::apply_split(std::uint32_t, const Polytope&, const Polytope&, const Vec3&,
                                                 const Vec3&);
template void World<PolyhedronMode>::fit_fragment_to_time_step(std::uint32_t);

}  // namespace rubble
