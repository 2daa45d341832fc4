// Checkpoints of the shear test (docs/hdf5-layout.md, "Checkpoint file"): a run resumed from a
// checkpoint taken after any step ends with the result of the same run without interruption,
// bit for bit, on 1 or 2 threads; a damaged, truncated or foreign checkpoint is refused.
//
// The run: the large-block packing of seed 1 at c = 50 kPa under P = 11.03 kPa (the golden run's
// scene, which breaks in release, consolidation and shearing), with a short consolidation so
// that twenty resumed runs stay cheap, and snapshots every 2 mm so that they are resumed too.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>
#include <set>
#include <tuple>
#include <string>
#include <vector>

#include <fmt/format.h>

#include "expect_error.hpp"
#include "rubble/config.hpp"
#include "rubble/h5io.hpp"
#include "rubble/scene_fields.hpp"
#include "rubble/shear_box.hpp"

using namespace rubble;
using rubble::checks::expect_error;
namespace fs = std::filesystem;

namespace {

ShearRunParams run_params(const Packing& packing) {
  ShearRunParams r;
  r.packing = packing.params;
  r.confining_pressure = 11.03e3;
  r.breakage.internal_cohesion = 50.0e3;
  Fidelity& f = r.fidelity;
  f.preset = "test";
  f.time_step = 1.5e-5;
  f.shear_rate = 0.2;
  f.breakage_check_interval = 10;
  f.mesh_spacing = 0.2;
  f.sample_interval = 0.002;
  f.max_shear_displacement = 0.008;
  r.analysis_window = 0.008;
  r.consolidation_ramp_time = 0.03;
  r.consolidation_min_time = 0.01;
  r.consolidation_time_limit = 0.03;
  r.snapshot_interval = 0.002;
  return r;
}

template <class T>
void expect_same_bits(const std::vector<T>& a, const std::vector<T>& b, const std::string& what) {
  ASSERT_EQ(a.size(), b.size()) << what;
  if (!a.empty()) {
    EXPECT_EQ(std::memcmp(a.data(), b.data(), a.size() * sizeof(T)), 0) << what << " differs";
  }
}

template <class T>
bool same_bits(const T& a, const T& b) {
  return std::memcmp(&a, &b, sizeof(T)) == 0;
}

// Every dataset of the run file the two results would write: /series, /breakage, /summary and
// /snapshots, value by value (the bit patterns of the doubles).
void expect_same_result(const ShearRunResult& a, const ShearRunResult& b, const std::string& label) {
  auto columns = [](const ShearSeries& s) {
    std::vector<std::tuple<std::string, const void*, std::size_t>> out;
    for_each_series(s, [&](const char* name, const char*, const char*, const auto& v) {
      out.emplace_back(name, static_cast<const void*>(v.data()), v.size() * sizeof(v[0]));
    });
    return out;
  };
  const auto ca = columns(a.series), cb = columns(b.series);
  for (std::size_t k = 0; k < ca.size(); ++k) {
    const auto& [name, data, bytes] = ca[k];
    ASSERT_EQ(bytes, std::get<2>(cb[k])) << label << ": series " << name << " length";
    EXPECT_TRUE(bytes == 0 || std::memcmp(data, std::get<1>(cb[k]), bytes) == 0) << label << ": series " << name << " differs";
  }
  EXPECT_GT(a.series.size(), 0u);
  ASSERT_EQ(a.events.size(), b.events.size()) << label << ": breakage events";
  for (std::size_t k = 0; k < a.events.size(); ++k) {
    const auto& x = a.events[k];
    const auto& y = b.events[k];
    const bool same = same_bits(x.time, y.time) && same_bits(x.shear_displacement, y.shear_displacement) &&
                      x.parent_id == y.parent_id && x.parent_generation == y.parent_generation &&
                      x.fragment_ids[0] == y.fragment_ids[0] && x.fragment_ids[1] == y.fragment_ids[1] &&
                      same_bits(x.plane_point, y.plane_point) && same_bits(x.plane_end, y.plane_end) &&
                      same_bits(x.plane_normal, y.plane_normal) && same_bits(x.shear_stress, y.shear_stress) &&
                      same_bits(x.normal_stress, y.normal_stress) && same_bits(x.failure, y.failure) &&
                      x.contact_particle == y.contact_particle && x.contact_boundary == y.contact_boundary;
    EXPECT_TRUE(same) << label << ": breakage event " << k << " differs";
  }
  ASSERT_EQ(a.snapshots.size(), b.snapshots.size()) << label << ": snapshots";
  for (std::size_t k = 0; k < a.snapshots.size(); ++k) {
    const auto& x = a.snapshots[k];
    const auto& y = b.snapshots[k];
    const std::string s = fmt::format("{}: snapshot {} ", label, k);
    EXPECT_TRUE(same_bits(x.time, y.time) && same_bits(x.shear_displacement, y.shear_displacement)) << s;
    expect_same_bits(x.id, y.id, s + "id");
    expect_same_bits(x.generation, y.generation, s + "generation");
    expect_same_bits(x.position, y.position, s + "position");
    expect_same_bits(x.velocity, y.velocity, s + "velocity");
    expect_same_bits(x.angular_velocity, y.angular_velocity, s + "angular_velocity");
    expect_same_bits(x.mean_stress, y.mean_stress, s + "mean_stress");
    expect_same_bits(x.vertex_offset, y.vertex_offset, s + "vertex_offset");
    expect_same_bits(x.vertices, y.vertices, s + "vertices");
    expect_same_bits(x.boundary_vertices, y.boundary_vertices, s + "boundary_vertices");
  }
  std::vector<std::pair<std::string, double>> va, vb;
  auto collect = [](std::vector<std::pair<std::string, double>>& out) {
    return [&out](const char* name, const char*, const auto& value) {
      out.emplace_back(name, static_cast<double>(value));
    };
  };
  for_each_summary_value(a.summary, collect(va));
  for_each_summary_value(b.summary, collect(vb));
  ASSERT_EQ(va.size(), vb.size());
  for (std::size_t k = 0; k < va.size(); ++k)
    EXPECT_TRUE(same_bits(va[k].second, vb[k].second))
        << label << ": summary " << va[k].first << " " << va[k].second << " vs " << vb[k].second;
  EXPECT_EQ(a.summary.fragment_time_step, b.summary.fragment_time_step);
}

// What the run looked like after each step, from a checkpoint made after every step.
struct StepRecord {
  std::uint64_t step = 0;
  std::string phase;
  std::uint64_t events = 0;
  std::uint64_t rebuilds = 0;
};

class Checkpoints : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    PackingParams p;
    p.size_class = "large";
    p.block.width = 0.060;
    p.block.height = 0.040;
    p.seed = 1;
    packing_ = new Packing(make_packing(p));
    params_ = new ShearRunParams(run_params(*packing_));
    reference_ = new ShearRunResult(run_shear_test(*packing_, *params_));
    // The same run with a checkpoint after every step: it must not change the run, and it says
    // where the phases, the breakage events and the neighbour rebuilds are.
    records_ = new std::vector<StepRecord>();
    ShearRunControl control;
    control.checkpoint_due = [](std::uint64_t) { return true; };
    control.checkpoint = [](const ShearCheckpoint& ck) {
      records_->push_back({ck.steps, ck.phase, ck.breakage_events,
                           static_cast<std::uint64_t>(ck.state.ints("world.engine_counters").at(2))});
    };
    checkpointed_ = new ShearRunResult(run_shear_test(*packing_, *params_, control));
  }
  static void TearDownTestSuite() {
    delete packing_;
    delete params_;
    delete reference_;
    delete checkpointed_;
    delete records_;
  }

  // Twenty steps: the first of consolidation, one in its middle, a breakage event's step, the
  // step right after a neighbour rebuild, the first of shearing, and fifteen at random.
  static std::vector<std::uint64_t> chosen_steps() {
    const auto& r = *records_;
    std::set<std::uint64_t> steps;
    auto first = [&](auto pred) {
      for (std::size_t k = 1; k < r.size(); ++k)
        if (pred(r[k - 1], r[k])) return r[k].step;
      ADD_FAILURE() << "no step found for a chosen case";
      return std::uint64_t{1};
    };
    steps.insert(first([](const StepRecord& a, const StepRecord& b) { return a.phase == "release" && b.phase == "consolidation"; }));
    std::vector<std::uint64_t> consolidation, events, rebuilds;
    for (std::size_t k = 1; k < r.size(); ++k) {
      if (r[k].phase == "consolidation") consolidation.push_back(r[k].step);
      if (r[k].events > r[k - 1].events && r[k].phase == "consolidation") events.push_back(r[k].step);
      if (r[k].rebuilds > r[k - 1].rebuilds) rebuilds.push_back(r[k].step);
    }
    EXPECT_FALSE(consolidation.empty());
    EXPECT_FALSE(events.empty()) << "the run does not break during consolidation";
    EXPECT_GT(rebuilds.size(), 2u);
    if (!consolidation.empty()) steps.insert(consolidation[consolidation.size() / 2]);
    if (!events.empty()) steps.insert(events[events.size() / 2]);
    if (rebuilds.size() > 2) steps.insert(rebuilds[rebuilds.size() / 2]);
    steps.insert(first([](const StepRecord& a, const StepRecord& b) { return a.phase == "consolidation" && b.phase == "shearing"; }));
    std::mt19937_64 rng(20261218);
    std::uniform_int_distribution<std::size_t> pick(0, r.size() - 2);  // not the very last step
    while (steps.size() < 20) steps.insert(r[pick(rng)].step);
    return {steps.begin(), steps.end()};
  }

  static std::string dir() {
    const std::string d = ::testing::TempDir() + "/rubble_checkpoints";
    fs::create_directories(d);
    return d;
  }

  // Writes checkpoints at `steps` (of a run on `threads` threads) to files; returns their paths.
  static std::vector<std::string> write_checkpoints(const std::vector<std::uint64_t>& steps, int threads) {
    ShearRunParams p = *params_;
    p.engine.threads = threads;
    const std::set<std::uint64_t> wanted(steps.begin(), steps.end());
    std::vector<std::string> files;
    ShearRunControl control;
    control.checkpoint_due = [&](std::uint64_t s) { return wanted.count(s) > 0; };
    control.checkpoint = [&](const ShearCheckpoint& ck) {
      files.push_back(fmt::format("{}/t{}_step{}.h5", dir(), threads, ck.steps));
      CheckpointMeta meta;
      meta.host = "test";
      meta.created = "now";
      write_checkpoint(files.back(), ck, meta);
    };
    const ShearRunResult r = run_shear_test(*packing_, p, control);
    expect_same_result(*reference_, r, fmt::format("the run that wrote checkpoints on {} threads", threads));
    return files;
  }

  static inline Packing* packing_ = nullptr;
  static inline ShearRunParams* params_ = nullptr;
  static inline ShearRunResult* reference_ = nullptr;
  static inline ShearRunResult* checkpointed_ = nullptr;
  static inline std::vector<StepRecord>* records_ = nullptr;
};

TEST_F(Checkpoints, TheRunBreaksInEveryPhaseItIsCheckpointedIn) {
  // The scene does what the resume tests need of it: events before and during shearing.
  EXPECT_GT(reference_->summary.breakage_events_before_shearing, 0u);
  EXPECT_GT(reference_->summary.breakage_events_during_shearing, 0u);
  EXPECT_GE(reference_->snapshots.size(), 4u);
  EXPECT_EQ(records_->size(), reference_->summary.steps);
  std::printf("the run: %llu steps, %llu events before shearing and %llu during, %llu -> %llu particles, %zu "
              "snapshots\n",
              static_cast<unsigned long long>(reference_->summary.steps),
              static_cast<unsigned long long>(reference_->summary.breakage_events_before_shearing),
              static_cast<unsigned long long>(reference_->summary.breakage_events_during_shearing),
              static_cast<unsigned long long>(reference_->summary.initial_particles),
              static_cast<unsigned long long>(reference_->summary.final_particles), reference_->snapshots.size());
  // Making a checkpoint after every step changes nothing.
  expect_same_result(*reference_, *checkpointed_, "the run checkpointed after every step");
}

// Checkpoints written on `write_threads` threads, resumed on `resume_threads`.
void resume_all(const std::vector<std::string>& files, const ShearRunParams& params, int resume_threads,
                const ShearRunResult& reference) {
  ShearRunParams p = params;
  p.engine.threads = resume_threads;
  for (const std::string& file : files) {
    const ShearCheckpoint ck = read_checkpoint(file);
    const ShearRunResult r = resume_shear_test(ck, p);
    expect_same_result(reference, r,
                       fmt::format("resumed from {} ({} at step {}) on {} threads", fs::path(file).filename().string(),
                                   ck.phase, ck.steps, resume_threads));
    fs::remove(file);
  }
}

TEST_F(Checkpoints, ResumedFromTwentyStepsOnOneThreadEqualsTheUninterruptedRun) {
  const auto steps = chosen_steps();
  ASSERT_EQ(steps.size(), 20u);
  resume_all(write_checkpoints(steps, 1), *params_, 1, *reference_);
}

TEST_F(Checkpoints, ResumedOnTwoThreadsFromCheckpointsOfOneAndTwo) {
  const auto steps = chosen_steps();
  // Half the checkpoints written on one thread and resumed on two, half the other way round.
  std::vector<std::uint64_t> a, b;
  for (std::size_t k = 0; k < steps.size(); ++k) (k % 2 == 0 ? a : b).push_back(steps[k]);
  resume_all(write_checkpoints(a, 1), *params_, 2, *reference_);
  resume_all(write_checkpoints(b, 2), *params_, 1, *reference_);
}

// ---- refusals ------------------------------------------------------------------------------

class Refusals : public Checkpoints {
 protected:
  static std::string one_checkpoint() {
    const auto& r = *records_;
    return write_checkpoints({r[r.size() / 2].step}, 1).front();
  }
  static std::vector<char> bytes_of(const std::string& file) {
    std::ifstream in(file, std::ios::binary);
    return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
  }
  static void write_bytes(const std::string& file, const std::vector<char>& bytes) {
    std::ofstream out(file, std::ios::binary | std::ios::trunc);
    out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  }
};

TEST_F(Refusals, OneFlippedByteAnywhereIsRefusedAsDamaged) {
  const std::string file = one_checkpoint();
  const std::vector<char> good = bytes_of(file);
  ASSERT_GT(good.size(), 4096u);
  std::mt19937_64 rng(7);
  std::uniform_int_distribution<std::size_t> at(512, good.size() - 1);
  std::vector<std::size_t> offsets{30, 100, good.size() - 1};  // in the header's digest, its padding, the end
  for (int k = 0; k < 8; ++k) offsets.push_back(at(rng));
  for (std::size_t offset : offsets) {
    std::vector<char> bad = good;
    bad[offset] = static_cast<char>(bad[offset] ^ 0x10);
    const std::string damaged = file + ".damaged";
    write_bytes(damaged, bad);
    expect_error([&] { read_checkpoint(damaged); }, ErrorCode::invalid_input, {"checkpoint refused", "damaged"});
    fs::remove(damaged);
  }
  // The good file still reads and resumes.
  EXPECT_NO_THROW(read_checkpoint(file));
  fs::remove(file);
}

TEST_F(Refusals, TruncatedIsRefused) {
  const std::string file = one_checkpoint();
  std::vector<char> bytes = bytes_of(file);
  for (std::size_t keep : {bytes.size() - 1, bytes.size() / 2, std::size_t{600}, std::size_t{100}, std::size_t{0}}) {
    write_bytes(file + ".cut", std::vector<char>(bytes.begin(), bytes.begin() + static_cast<std::ptrdiff_t>(keep)));
    expect_error([&] { read_checkpoint(file + ".cut"); }, ErrorCode::invalid_input, {"checkpoint refused"});
  }
  fs::remove(file + ".cut");
  fs::remove(file);
}

TEST_F(Refusals, OtherParametersAreRefusedNamingTheField) {
  const std::string file = one_checkpoint();
  const ShearCheckpoint ck = read_checkpoint(file);
  ShearRunParams other = *params_;
  other.confining_pressure = 22.06e3;
  expect_error([&] { resume_shear_test(ck, other); }, ErrorCode::invalid_input,
               {"other parameters", "confining_pressure", "11030", "22060"});
  ShearRunParams faster = *params_;
  faster.fidelity.time_step = 1.0e-5;
  expect_error([&] { resume_shear_test(ck, faster); }, ErrorCode::invalid_input, {"fidelity.time_step"});
  // Another thread count is the same run.
  ShearRunParams threads = *params_;
  threads.engine.threads = 2;
  EXPECT_EQ(run_difference(ck.params, threads), "");
  fs::remove(file);
}

TEST_F(Refusals, AStateColumnMissingIsRefusedNotHalfResumed) {
  const auto& r = *records_;
  ShearCheckpoint ck;
  ShearRunControl control;
  const std::uint64_t at = r[r.size() / 3].step;
  control.checkpoint_due = [&](std::uint64_t s) { return s == at; };
  control.checkpoint = [&](const ShearCheckpoint& c) { ck = c; };
  run_shear_test(*packing_, *params_, control);
  StateArchive partial;
  for (const auto& [name, v] : ck.state.all_reals())
    if (name != "world.pair.plastic_volume") partial.put(name, v.data, v.width);
  for (const auto& [name, v] : ck.state.all_ints()) partial.put_ints(name, v);
  for (const auto& [name, v] : ck.state.all_texts()) partial.put_text(name, v);
  ck.state = partial;
  expect_error([&] { resume_shear_test(ck, *params_); }, ErrorCode::invalid_input, {"world.pair.plastic_volume"});
}

}  // namespace
