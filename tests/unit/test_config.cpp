// Run files, presets and canonical JSON (rubble/config.hpp): what a run file means field by
// field, that every mistake is refused with a message a user can act on (file, key, value,
// unit, range), and that the canonical JSON is a faithful, order-free record of every field.
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <algorithm>
#include <fstream>
#include <functional>
#include <limits>
#include <map>
#include <set>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include <unistd.h>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "rubble/config.hpp"
#include "rubble/error.hpp"
#include "rubble/params.hpp"
#include "expect_error.hpp"

using namespace rubble;

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

bool same_bits(double a, double b) { return std::memcmp(&a, &b, sizeof a) == 0; }

using checks::error_of;

// The message of parsing `text` as "run.toml", which must be refused.
std::string run_file_error(const std::string& text) {
  return error_of([&] { parse_run_toml(text, "run.toml"); });
}

// ---- Errors as data: field, value, unit and line, without parsing the message ------------------

// The Error thrown by `f` (which must throw one, of any code).
Error caught(const std::function<void()>& f) { return checks::caught(f, std::nullopt); }

TEST(RunFile, ErrorsCarryFieldValueUnitAndLineAsData) {
  // A range check in the file's reader.
  Error e = caught([] { parse_run_toml("[loading]\n\npressure = -5\n", "run.toml"); });
  EXPECT_EQ(e.field(), "loading.pressure") << e.what();
  EXPECT_EQ(e.value(), "-5");
  EXPECT_EQ(e.unit(), "Pa");
  EXPECT_EQ(e.line(), 3u);
  EXPECT_NE(std::string(e.what()).find("(line 3)"), std::string::npos) << e.what();
  EXPECT_EQ(e.message().find("(line"), std::string::npos) << e.message();
  // An engine check behind the reader (validate(Fidelity)), restated for the file: the field and
  // the line of the key the file set come from the error's data, not from its text.
  e = caught([] { parse_run_toml("[fidelity]\nsample_interval = 0.05\nmax_shear_displacement = 0.01\n", "run.toml"); });
  EXPECT_EQ(e.field(), "fidelity.sample_interval") << e.what();
  EXPECT_EQ(e.unit(), "m");
  EXPECT_EQ(e.line(), 2u) << e.what();
  // The engine's own checks carry the same data.
  e = caught([] { require_range("fidelity.time_step", -1.0, "s", 1e-9, 1e-2); });
  EXPECT_EQ(e.field(), "fidelity.time_step");
  EXPECT_EQ(e.value(), "-1");
  EXPECT_EQ(e.unit(), "s");
  EXPECT_EQ(e.line(), 0u);
}

// ---- Empty file: the defaults of docs/model.md, "Parameters of the study" -----------------------

TEST(RunFile, EmptyFileGivesTheSpecDefaults) {
  const ShearRunParams p = parse_run_toml("", "empty.toml");
  // Section 5 and 7 values.
  EXPECT_EQ(p.packing.box_length, 0.6);
  EXPECT_EQ(p.packing.box_height, 0.4);
  EXPECT_EQ(p.packing.block.thickness, 0.04);
  EXPECT_EQ(p.packing.size_class, "small");
  EXPECT_EQ(p.packing.block.width, 0.030);
  EXPECT_EQ(p.packing.block.height, 0.020);
  EXPECT_EQ(p.packing.target_porosity, 0.0);  // fill the box to its height
  EXPECT_TRUE(p.packing.fills_to_height());
  EXPECT_EQ(p.packing.deposition_friction, p.engine.friction_particle);  // no raised friction
  EXPECT_EQ(p.fidelity.fragment_time_step, "mass_scaling");
  EXPECT_EQ(p.engine.youngs_modulus, 1.0e9);
  EXPECT_EQ(p.engine.plastic_limit, 1.0e6);
  EXPECT_EQ(p.engine.friction_particle, 0.3);
  EXPECT_EQ(p.engine.friction_wall, 0.3);
  EXPECT_EQ(p.engine.gravity.y(), -9.81);
  EXPECT_EQ(p.engine.time_step, 5.0e-6);
  EXPECT_EQ(p.engine.threads, 1);
  EXPECT_EQ(p.confining_pressure, 5.75e3);
  EXPECT_EQ(p.load_mode, LoadMode::area);
  EXPECT_EQ(p.lid_mass, 1.0);
  EXPECT_EQ(p.analysis_window, 0.3);
  EXPECT_EQ(p.breakage.internal_friction, 0.75);
  // A run file without [breakage] is the no-breakage run; 250 kPa has to be asked for.
  EXPECT_TRUE(std::isinf(p.breakage.internal_cohesion));
  EXPECT_FALSE(p.breakage.enabled());
  EXPECT_EQ(p.fidelity.preset, "paper");
  EXPECT_EQ(p.fidelity.shear_rate, 0.02);
  EXPECT_EQ(p.fidelity.max_shear_displacement, 0.4);
  EXPECT_EQ(p.fidelity.breakage_check_interval, 1);
  // ... and nothing else differs from the structs' own defaults.
  EXPECT_EQ(to_canonical_json(p), to_canonical_json(ShearRunParams{}));
  EXPECT_EQ(to_canonical_json(parse_run_toml("# only a comment\n")), to_canonical_json(p));
}

// ---- Every key lands in its field ----------------------------------------------------------

constexpr const char* kEveryKey = R"(
[box]
length = 1.2
height = 0.5
thickness = 0.05

[particles]
size = "custom"
width = 0.04
height = 0.025

[packing]
seed = 7
porosity = 0.4
porosity_tolerance = 0.02
deposition_friction = 0.8
deposition_damping = 5.0
vibration_amplitude = 0.002
vibration_frequency = 12.5
vibration_time = 0.7
vibration_burst = 0.3
vibration_time_limit = 4.0
deposition_time_limit = 2.5
settle_time_limit = 1.5
settle_kinetic_energy = 2e-6
rest_speed = 2e-4

[material]
density = 900
youngs_modulus = 2e9
plastic_limit = 2e6
damping_ratio = 0.1
tangential_stiffness_ratio = 0.6
friction_particle = 0.4
friction_wall = 0.2

[breakage]
cohesion = 250e3
friction = 0.7
generation_limit = 2
min_fragment_area_fraction = 0.03
min_fragment_width_fraction = 0.04

[loading]
pressure = 11030
mode = "constant"
lid_rotation = "fixed"
lid_mass = 2.0
lid_thickness = 0.03
load_ramp_time = 0.2
consolidation_time_limit = 1.5

[analysis]
window = 0.25

[fidelity]
preset = "fast"
mode = "prism"
time_step = 4e-6
time_step_fraction = 0.4
shear_rate = 0.04
breakage_check_interval = 3
mesh_spacing = 0.08
sample_interval = 0.003
max_shear_displacement = 0.35

[output]
snapshot_interval = 0.01

[run]
threads = 3
)";

TEST(RunFile, EveryKeyMapsToItsField) {
  const ShearRunParams p = parse_run_toml(kEveryKey, "every.toml");
  const PackingParams& k = p.packing;
  EXPECT_EQ(k.box_length, 1.2);
  EXPECT_EQ(k.box_height, 0.5);
  EXPECT_EQ(k.block.thickness, 0.05);
  EXPECT_EQ(k.size_class, "custom");
  EXPECT_EQ(k.block.width, 0.04);
  EXPECT_EQ(k.block.height, 0.025);
  EXPECT_EQ(k.seed, 7u);
  EXPECT_EQ(k.target_porosity, 0.4);
  EXPECT_EQ(k.porosity_tolerance, 0.02);
  EXPECT_EQ(k.deposition_friction, 0.8);
  EXPECT_EQ(k.deposition_damping, 5.0);
  EXPECT_EQ(k.vibration_amplitude, 0.002);
  EXPECT_EQ(k.vibration_frequency, 12.5);
  EXPECT_EQ(k.vibration_time, 0.7);
  EXPECT_EQ(k.vibration_burst, 0.3);
  EXPECT_EQ(k.vibration_time_limit, 4.0);
  EXPECT_EQ(k.deposition_time_limit, 2.5);
  EXPECT_EQ(k.settle_time_limit, 1.5);
  EXPECT_EQ(k.settle_kinetic_energy, 2e-6);
  EXPECT_EQ(k.rest_speed, 2e-4);

  EXPECT_EQ(p.engine.density, 900.0);
  EXPECT_EQ(p.engine.youngs_modulus, 2e9);
  EXPECT_EQ(p.engine.plastic_limit, 2e6);
  EXPECT_EQ(p.engine.damping_ratio, 0.1);
  EXPECT_EQ(p.engine.tangential_stiffness_ratio, 0.6);
  EXPECT_EQ(p.engine.friction_particle, 0.4);
  EXPECT_EQ(p.engine.friction_wall, 0.2);

  EXPECT_EQ(p.breakage.internal_cohesion, 250e3);
  EXPECT_EQ(p.breakage.internal_friction, 0.7);
  EXPECT_EQ(p.breakage.generation_limit, 2);
  EXPECT_EQ(p.breakage.min_fragment_area_fraction, 0.03);
  EXPECT_EQ(p.breakage.min_fragment_width_fraction, 0.04);

  EXPECT_EQ(p.confining_pressure, 11030.0);
  EXPECT_EQ(p.load_mode, LoadMode::constant);
  EXPECT_EQ(p.lid_rotation, LidRotation::fixed);
  EXPECT_EQ(p.lid_mass, 2.0);
  EXPECT_EQ(p.lid_thickness, 0.03);
  EXPECT_EQ(p.consolidation_ramp_time, 0.2);
  EXPECT_EQ(p.consolidation_time_limit, 1.5);
  EXPECT_EQ(p.analysis_window, 0.25);
  EXPECT_EQ(p.snapshot_interval, 0.01);

  EXPECT_EQ(p.fidelity.mode, "prism");
  EXPECT_EQ(p.fidelity.time_step, 4e-6);
  EXPECT_EQ(p.fidelity.time_step_fraction, 0.4);
  EXPECT_EQ(p.fidelity.shear_rate, 0.04);
  EXPECT_EQ(p.fidelity.breakage_check_interval, 3);
  EXPECT_EQ(p.fidelity.mesh_spacing, 0.08);
  EXPECT_EQ(p.fidelity.sample_interval, 0.003);
  EXPECT_EQ(p.fidelity.max_shear_displacement, 0.35);
  EXPECT_EQ(p.fidelity.preset, "fast+custom");
  // Knobs the engine keeps in other structs follow the fidelity.
  EXPECT_EQ(p.breakage.check_interval, 3);
  EXPECT_EQ(p.breakage.mesh_spacing, 0.08);
  EXPECT_EQ(p.engine.time_step, 4e-6);

  EXPECT_EQ(p.engine.threads, 3);
  EXPECT_EQ(p.packing.engine.threads, 3);
  // The packing's material is the study's whatever the run's is: packings are shared.
  const EngineParams study;
  EXPECT_EQ(p.packing.engine.density, study.density);
  EXPECT_EQ(p.packing.engine.youngs_modulus, study.youngs_modulus);
  EXPECT_EQ(p.packing.engine.friction_particle, study.friction_particle);
  EXPECT_EQ(p.packing.engine.time_step, study.time_step);
}

TEST(RunFile, IntegersAreAcceptedForRealValuedKeys) {
  const ShearRunParams p = parse_run_toml("[loading]\npressure = 22060\n[breakage]\ncohesion = 10000\n");
  EXPECT_EQ(p.confining_pressure, 22060.0);
  EXPECT_EQ(p.breakage.internal_cohesion, 10000.0);
  EXPECT_TRUE(std::isinf(parse_run_toml("[breakage]\ncohesion = inf\n").breakage.internal_cohesion));
}

TEST(RunFile, SizeClassesSetTheBlock) {
  const ShearRunParams large = parse_run_toml("[particles]\nsize = \"large\"\n");
  EXPECT_EQ(large.packing.size_class, "large");
  EXPECT_EQ(large.packing.block.width, 0.060);
  EXPECT_EQ(large.packing.block.height, 0.040);
  const ShearRunParams small = parse_run_toml("[particles]\nsize = \"small\"\n");
  EXPECT_EQ(small.packing.block.width, 0.030);
  EXPECT_EQ(small.packing.block.height, 0.020);
}

TEST(RunFile, DottedKeysAreTheSameKeys) {
  const ShearRunParams p = parse_run_toml("loading.pressure = 16450\nbox.length = 1.0\n");
  EXPECT_EQ(p.confining_pressure, 16450.0);
  EXPECT_EQ(p.packing.box_length, 1.0);
}

// ---- Presets in a run file -----------------------------------------------------------------

TEST(RunFile, PresetSelectionCopiesItsKnobsEverywhere) {
  const ShearRunParams p = parse_run_toml("[fidelity]\npreset = \"draft\"\n");
  const Fidelity draft = preset("draft");
  EXPECT_EQ(to_canonical_json(p.fidelity), to_canonical_json(draft));
  EXPECT_EQ(p.fidelity.preset, "draft");  // no override: the plain name
  EXPECT_EQ(p.breakage.check_interval, draft.breakage_check_interval);
  EXPECT_EQ(p.breakage.mesh_spacing, draft.mesh_spacing);
  EXPECT_EQ(p.engine.time_step, draft.time_step);
  EXPECT_EQ(p.fidelity.time_step_fraction, draft.time_step_fraction);
}

TEST(RunFile, OverridingAKnobMarksThePresetCustom) {
  const ShearRunParams p = parse_run_toml("[fidelity]\nbreakage_check_interval = 4\nmesh_spacing = 0.1\n");
  EXPECT_EQ(p.fidelity.preset, "paper+custom");
  EXPECT_EQ(p.fidelity.breakage_check_interval, 4);
  EXPECT_EQ(p.breakage.check_interval, 4);
  EXPECT_EQ(p.breakage.mesh_spacing, 0.1);
  // The rest is still paper's.
  EXPECT_EQ(p.fidelity.shear_rate, preset("paper").shear_rate);
  EXPECT_EQ(p.fidelity.max_shear_displacement, preset("paper").max_shear_displacement);

  const ShearRunParams q = parse_run_toml("[fidelity]\npreset = \"smoke\"\nshear_rate = 0.1\n");
  EXPECT_EQ(q.fidelity.preset, "smoke+custom");
  EXPECT_EQ(q.fidelity.shear_rate, 0.1);
  EXPECT_EQ(q.fidelity.max_shear_displacement, preset("smoke").max_shear_displacement);
}

TEST(RunFile, AnalysisWindowDefaultsToAShortTestsWholeLength) {
  // smoke shears 3 cm: the study's 0.3 m window would not fit, so the whole test is the window.
  const ShearRunParams smoke = parse_run_toml("[fidelity]\npreset = \"smoke\"\n");
  EXPECT_EQ(smoke.analysis_window, preset("smoke").max_shear_displacement);
  EXPECT_EQ(parse_run_toml("[fidelity]\npreset = \"fast\"\n").analysis_window, 0.3);
  // A window the file asks for is kept, and checked.
  EXPECT_EQ(parse_run_toml("[fidelity]\npreset = \"smoke\"\n[analysis]\nwindow = 0.02\n").analysis_window, 0.02);
  const std::string m = run_file_error("[fidelity]\npreset = \"smoke\"\n[analysis]\nwindow = 0.3\n");
  EXPECT_NE(m.find("analysis.window = 0.3"), std::string::npos) << m;
}

// ---- Refused files: each message names the key and the value -------------------------------

struct BadFile {
  const char* what;
  std::string text;
  std::vector<std::string> expected;  // substrings of the message
};

std::vector<BadFile> bad_files() {
  return {
      {"unknown key", "[loading]\npresure = 5000\n", {"loading.presure", "pressure, mode"}},
      {"unknown table", "[lodaing]\npressure = 5000\n", {"lodaing", "[loading]"}},
      {"top-level key", "pressure = 5000\n", {"pressure", "[loading]"}},
      {"string for a number", "[loading]\npressure = \"high\"\n", {"loading.pressure", "\"high\"", "string", "Pa"}},
      {"array for a number", "[box]\nlength = [0.6]\n", {"box.length", "array"}},
      {"boolean for a number", "[material]\ndensity = true\n", {"material.density", "true", "boolean"}},
      {"number for a string", "[loading]\nmode = 1\n", {"loading.mode", "1", "integer", "string"}},
      {"table for a table's value", "[loading.pressure]\nvalue = 1\n", {"loading.pressure", "table"}},
      {"float for an integer", "[packing]\nseed = 1.5\n", {"packing.seed", "1.5", "integer"}},
      {"integral float for an integer", "[run]\nthreads = 2.0\n", {"run.threads", "2", "integer"}},
      {"negative seed", "[packing]\nseed = -1\n", {"packing.seed = -1 is outside", "[0, "}},
      {"nan", "[loading]\npressure = nan\n", {"loading.pressure", "nan", "Pa"}},
      {"nan elsewhere", "[material]\nfriction_wall = nan\n", {"material.friction_wall", "nan"}},
      {"negative pressure", "[loading]\npressure = -5\n", {"loading.pressure = -5 Pa", "[0, 100000000] Pa"}},
      {"infinite lid mass", "[loading]\nlid_mass = inf\n", {"loading.lid_mass = inf kg"}},
      {"porosity 1", "[packing]\nporosity = 1.0\n", {"packing.porosity = 1", "0.8"}},
      {"porosity 1.5", "[packing]\nporosity = 1.5\n", {"packing.porosity = 1.5"}},
      {"box shorter than a block", "[box]\nlength = 0.05\n[particles]\nsize = \"large\"\n", {"box.length = 0.05 m"}},
      {"width with a size class", "[particles]\nsize = \"small\"\nwidth = 0.05\n", {"particles.width = 0.05 m", "custom"}},
      {"height with the default class", "[particles]\nheight = 0.05\n", {"particles.height = 0.05 m", "custom"}},
      {"custom without height", "[particles]\nsize = \"custom\"\nwidth = 0.05\n", {"particles.height", "custom"}},
      {"unknown size class", "[particles]\nsize = \"medium\"\n", {"particles.size", "\"medium\"", "large"}},
      {"unknown load mode", "[loading]\nmode = \"linear\"\n", {"loading.mode", "\"linear\"", "constant"}},
      {"unknown preset", "[fidelity]\npreset = \"turbo\"\n", {"fidelity.preset", "\"turbo\"", "paper, fast, draft, smoke"}},
      {"unknown fidelity knob", "[fidelity]\nspeed = 2\n", {"fidelity.speed", "shear_rate"}},
      {"fidelity knob out of range", "[fidelity]\nshear_rate = 0\n", {"fidelity.shear_rate = 0 m/s"}},
      {"check interval 0", "[fidelity]\nbreakage_check_interval = 0\n", {"fidelity.breakage_check_interval = 0"}},
      {"unknown mode", "[fidelity]\nmode = \"sphere\"\n", {"fidelity.mode", "sphere", "prism, polyhedron"}},
      {"negative cohesion", "[breakage]\ncohesion = -1\n", {"breakage.cohesion = -1 Pa"}},
      {"generation limit", "[breakage]\ngeneration_limit = 100\n", {"breakage.generation_limit = 100"}},
      {"material density", "[material]\ndensity = 0\n", {"material.density = 0 kg/m^3"}},
      {"fidelity time step", "[fidelity]\ntime_step = 1\n", {"fidelity.time_step = 1 s"}},
      {"no threads", "[run]\nthreads = 0\n", {"run.threads = 0", "[1, 256]"}},
      {"too many threads", "[run]\nthreads = 300\n", {"run.threads = 300", "[1, 256]"}},
      {"delta_max beyond L", "[box]\nlength = 0.3\n", {"fidelity.max_shear_displacement = 0.4 m", "box.length = 0.3 m"}},
      {"syntax error", "[loading\npressure = 1\n", {"syntax error", "line 1"}},
      {"duplicate key", "[loading]\npressure = 1\npressure = 2\n", {"syntax error", "line 3"}},
  };
}

TEST(RunFile, BadFilesAreRefusedNamingKeyAndValue) {
  for (const BadFile& bad : bad_files()) {
    SCOPED_TRACE(bad.what);
    const std::string m = run_file_error(bad.text);
    EXPECT_EQ(m.rfind("run.toml: ", 0), 0u) << "message does not start with the file: " << m;
    for (const auto& s : bad.expected) EXPECT_NE(m.find(s), std::string::npos) << "'" << s << "' not in: " << m;
  }
}

TEST(RunFile, MessagesPointAtTheLine) {
  // A range found after parsing (by validate) still points at the line of the key.
  EXPECT_NE(run_file_error("# c\n\n[loading]\nmode = \"area\"\npressure = -5\n").find("(line 5)"), std::string::npos);
  EXPECT_NE(run_file_error("[box]\n\nlength = 0.05\n").find("(line 3)"), std::string::npos);
  EXPECT_NE(run_file_error("[breakage]\ncohesion = -1\n").find("(line 2)"), std::string::npos);
  // A check across tables points at the key the file does set.
  EXPECT_NE(run_file_error("[box]\nheight = 0.4\nlength = 0.3\n").find("(line 3)"), std::string::npos);
}

TEST(RunFile, LoadRunFileReadsAndNamesThePath) {
  const auto dir = std::filesystem::temp_directory_path() / ("rubble_test_config_" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  const std::string good = (dir / "good.toml").string();
  const std::string bad = (dir / "bad.toml").string();
  std::ofstream(good) << "[loading]\npressure = 11030\n";
  std::ofstream(bad) << "[loading]\npressure = -5\n";

  EXPECT_EQ(load_run_file(good).confining_pressure, 11030.0);
  const std::string m = error_of([&] { load_run_file(bad); });
  EXPECT_EQ(m.rfind(bad + ": loading.pressure = -5", 0), 0u) << m;

  const std::string missing = (dir / "missing.toml").string();
  const std::string io = error_of([&] { load_run_file(missing); }, ErrorCode::io);
  EXPECT_NE(io.find(missing), std::string::npos) << io;
  const std::string is_dir = error_of([&] { load_run_file(dir.string()); }, ErrorCode::io);
  EXPECT_NE(is_dir.find(dir.string()), std::string::npos) << is_dir;
  std::filesystem::remove_all(dir);
}

// ---- Presets -------------------------------------------------------------------------------

const std::vector<std::string> kKnobs = {"mode", "time_step", "time_step_fraction", "shear_rate",
                                         "breakage_check_interval", "mesh_spacing", "sample_interval",
                                         "max_shear_displacement", "fragment_time_step"};

// The keys of each [table] of a TOML text, read line by line: independent of the library, so
// that it checks the file itself rather than the parser's view of it.
std::map<std::string, std::set<std::string>> keys_by_table(std::string_view text) {
  std::map<std::string, std::set<std::string>> out;
  std::istringstream in{std::string(text)};
  std::string line, table;
  while (std::getline(in, line)) {
    const auto start = line.find_first_not_of(" \t");
    if (start == std::string::npos || line[start] == '#') continue;
    if (line[start] == '[') {
      table = line.substr(start + 1, line.find(']') - start - 1);
      out[table];
      continue;
    }
    const auto eq = line.find('=');
    if (eq == std::string::npos) continue;
    std::string key = line.substr(start, eq - start);
    key.erase(key.find_last_not_of(" \t") + 1);
    out[table].insert(key);
  }
  return out;
}

TEST(Presets, NamesInFileOrder) {
  EXPECT_EQ(preset_names(), (std::vector<std::string>{"paper", "fast", "draft", "smoke"}));
}

TEST(Presets, EveryPresetSetsEveryKnobAndValidates) {
  const auto tables = keys_by_table(presets_toml());
  ASSERT_EQ(tables.size(), preset_names().size());
  for (const auto& name : preset_names()) {
    SCOPED_TRACE(name);
    ASSERT_TRUE(tables.contains(name));
    std::set<std::string> expected(kKnobs.begin(), kKnobs.end());
    expected.insert("description");
    EXPECT_EQ(tables.at(name), expected);
    const Fidelity f = preset(name);
    EXPECT_EQ(f.preset, name);
    EXPECT_NO_THROW(validate(f));
  }
}

TEST(Presets, PaperIsTheStudy) {
  // docs/model.md, "Parameters of the study": Δt = 5e-6 s, δ̇ = 0.02 m/s, checked every step, δ_max
  // = 0.4 m.
  const Fidelity paper = preset("paper");
  Fidelity study;
  EXPECT_EQ(to_canonical_json(paper), to_canonical_json(study));
  EXPECT_EQ(paper.time_step_fraction, 0.0);
  EXPECT_EQ(paper.breakage_check_interval, 1);
}

TEST(Presets, AreDistinct) {
  std::set<std::string> seen;
  for (const auto& name : preset_names()) {
    Fidelity f = preset(name);
    f.preset.clear();  // compare the knobs only
    EXPECT_TRUE(seen.insert(to_canonical_json(f)).second) << name << " repeats another preset";
  }
}

TEST(Presets, UnknownNameListsTheKnownOnes) {
  const std::string m = error_of([] { preset("turbo"); });
  EXPECT_NE(m.find("turbo"), std::string::npos) << m;
  for (const auto& name : preset_names()) EXPECT_NE(m.find(name), std::string::npos) << m;
}

// ---- Canonical JSON ------------------------------------------------------------------------

// One change per field of ShearRunParams, each to a value that is not the default. The doubles
// are chosen to be awkward in decimal (1/3, 0.1 + 0.2, a subnormal, -0.0, infinity) so a lossy
// printer would show.
using Mutation = std::pair<std::string, std::function<void(ShearRunParams&)>>;

// The run and its packing each have an EngineParams; `engine` picks one.
void add_engine_mutations(std::vector<Mutation>& out, const std::string& where,
                          const std::function<EngineParams&(ShearRunParams&)>& engine) {
  auto add = [&](const char* name, std::function<void(EngineParams&)> f) {
    out.emplace_back(where + name, [engine, f](ShearRunParams& p) { f(engine(p)); });
  };
  add("density", [](EngineParams& x) { x.density = 1.0 / 3.0 * 2700.0; });
  add("youngs_modulus", [](EngineParams& x) { x.youngs_modulus = 3.3e9; });
  add("plastic_limit", [](EngineParams& x) { x.plastic_limit = kInf; });
  add("damping_ratio", [](EngineParams& x) { x.damping_ratio = 0.1 + 0.2; });
  add("tangential_stiffness_ratio", [](EngineParams& x) { x.tangential_stiffness_ratio = 0.45; });
  add("friction_particle", [](EngineParams& x) { x.friction_particle = 0.35; });
  add("friction_wall", [](EngineParams& x) { x.friction_wall = 0.15; });
  add("time_step", [](EngineParams& x) { x.time_step = 2.5e-6; });
  add("time_step_safety", [](EngineParams& x) { x.time_step_safety = 0.65; });
  add("gravity.x", [](EngineParams& x) { x.gravity.x() = -0.0; });
  add("gravity.y", [](EngineParams& x) { x.gravity.y() = -9.80665; });
  add("global_damping", [](EngineParams& x) { x.global_damping = 4.9e-324; });
  add("neighbour_skin", [](EngineParams& x) { x.neighbour_skin = 1e-3; });
  add("parallel_min_items", [](EngineParams& x) { x.parallel_min_items = 17; });
}

std::vector<Mutation> mutations() {
  std::vector<Mutation> m = {
      {"packing.size_class", [](ShearRunParams& p) { p.packing.size_class = "custom"; }},
      {"packing.block.width", [](ShearRunParams& p) { p.packing.block.width = 0.0333; }},
      {"packing.block.height", [](ShearRunParams& p) { p.packing.block.height = 0.0222; }},
      {"packing.block.thickness", [](ShearRunParams& p) { p.packing.block.thickness = 0.05; }},
      {"packing.box_length", [](ShearRunParams& p) { p.packing.box_length = 3.0; }},
      {"packing.box_height", [](ShearRunParams& p) { p.packing.box_height = 0.45; }},
      {"packing.layers", [](ShearRunParams& p) { p.packing.layers = 3; }},
      // Above 2^53: a seed that went through a double would lose its last bits.
      {"packing.seed", [](ShearRunParams& p) { p.packing.seed = 18446744073709551557ull; }},
      {"packing.target_porosity", [](ShearRunParams& p) { p.packing.target_porosity = 0.3; }},
      {"packing.porosity_tolerance", [](ShearRunParams& p) { p.packing.porosity_tolerance = 0.005; }},
      {"packing.deposition_friction", [](ShearRunParams& p) { p.packing.deposition_friction = 0.9; }},
      {"packing.deposition_damping", [](ShearRunParams& p) { p.packing.deposition_damping = 2.0 / 3.0; }},
      {"packing.vibration_amplitude", [](ShearRunParams& p) { p.packing.vibration_amplitude = 0.004; }},
      {"packing.vibration_frequency", [](ShearRunParams& p) { p.packing.vibration_frequency = 100.0 / 3.0; }},
      {"packing.vibration_time", [](ShearRunParams& p) { p.packing.vibration_time = 0.75; }},
      {"packing.vibration_burst", [](ShearRunParams& p) { p.packing.vibration_burst = 0.25; }},
      {"packing.vibration_time_limit", [](ShearRunParams& p) { p.packing.vibration_time_limit = 7.0; }},
      {"packing.deposition_time_limit", [](ShearRunParams& p) { p.packing.deposition_time_limit = 3.5; }},
      {"packing.settle_time_limit", [](ShearRunParams& p) { p.packing.settle_time_limit = 2.5; }},
      {"packing.settle_kinetic_energy", [](ShearRunParams& p) { p.packing.settle_kinetic_energy = 1e-300; }},
      {"packing.rest_speed", [](ShearRunParams& p) { p.packing.rest_speed = 3e-5; }},
      {"breakage.internal_cohesion", [](ShearRunParams& p) { p.breakage.internal_cohesion = 250e3; }},
      {"breakage.internal_friction", [](ShearRunParams& p) { p.breakage.internal_friction = 0.7; }},
      {"breakage.mesh_spacing", [](ShearRunParams& p) { p.breakage.mesh_spacing = 0.1; }},
      {"breakage.min_line_fraction", [](ShearRunParams& p) { p.breakage.min_line_fraction = 0.04; }},
      {"breakage.boundary_band_fraction", [](ShearRunParams& p) { p.breakage.boundary_band_fraction = 2e-3; }},
      {"breakage.min_fragment_area_fraction", [](ShearRunParams& p) { p.breakage.min_fragment_area_fraction = 0.01; }},
      {"breakage.min_fragment_width_fraction", [](ShearRunParams& p) { p.breakage.min_fragment_width_fraction = 0.03; }},
      {"breakage.generation_limit", [](ShearRunParams& p) { p.breakage.generation_limit = 5; }},
      {"breakage.check_interval", [](ShearRunParams& p) { p.breakage.check_interval = 7; }},
      {"confining_pressure", [](ShearRunParams& p) { p.confining_pressure = 11.03e3; }},
      {"load_mode", [](ShearRunParams& p) { p.load_mode = LoadMode::constant; }},
      {"lid_rotation", [](ShearRunParams& p) { p.lid_rotation = LidRotation::fixed; }},
      {"lid_mass", [](ShearRunParams& p) { p.lid_mass = 2.5; }},
      {"lid_thickness", [](ShearRunParams& p) { p.lid_thickness = 0.025; }},
      {"analysis_window", [](ShearRunParams& p) { p.analysis_window = 0.2; }},
      {"consolidation_time_limit", [](ShearRunParams& p) { p.consolidation_time_limit = 3.0; }},
      {"consolidation_min_time", [](ShearRunParams& p) { p.consolidation_min_time = 0.1; }},
      {"consolidation_ramp_time", [](ShearRunParams& p) { p.consolidation_ramp_time = 0.3; }},
      {"lid_rest_velocity", [](ShearRunParams& p) { p.lid_rest_velocity = 5e-5; }},
      {"snapshot_interval", [](ShearRunParams& p) { p.snapshot_interval = 0.01; }},
      {"fidelity.preset", [](ShearRunParams& p) { p.fidelity.preset = "fast+custom"; }},
      {"fidelity.mode", [](ShearRunParams& p) { p.fidelity.mode = "polyhedron"; }},
      {"fidelity.time_step", [](ShearRunParams& p) { p.fidelity.time_step = 1e-6; }},
      {"fidelity.time_step_fraction", [](ShearRunParams& p) { p.fidelity.time_step_fraction = 0.5; }},
      {"fidelity.shear_rate", [](ShearRunParams& p) { p.fidelity.shear_rate = 0.05; }},
      {"fidelity.breakage_check_interval", [](ShearRunParams& p) { p.fidelity.breakage_check_interval = 5; }},
      {"fidelity.mesh_spacing", [](ShearRunParams& p) { p.fidelity.mesh_spacing = 0.2; }},
      {"fidelity.sample_interval", [](ShearRunParams& p) { p.fidelity.sample_interval = 0.002; }},
      {"fidelity.max_shear_displacement", [](ShearRunParams& p) { p.fidelity.max_shear_displacement = 0.3; }},
      {"fidelity.fragment_time_step", [](ShearRunParams& p) { p.fidelity.fragment_time_step = "adaptive"; }},
  };
  add_engine_mutations(m, "packing.engine.", [](ShearRunParams& p) -> EngineParams& { return p.packing.engine; });
  add_engine_mutations(m, "engine.", [](ShearRunParams& p) -> EngineParams& { return p.engine; });
  return m;
}

ShearRunParams fully_non_default() {
  ShearRunParams p;
  for (const auto& [name, mutate] : mutations()) mutate(p);
  return p;
}

// The keys documented under each "### `[table]`" heading of docs/parameters.md, as "table.key".
std::set<std::string> documented_keys() {
  std::ifstream in(std::string(RUBBLE_SOURCE_DIR) + "/docs/parameters.md");
  EXPECT_TRUE(in) << "cannot read docs/parameters.md";
  std::set<std::string> keys;
  std::string line, table;
  while (std::getline(in, line)) {
    if (line.rfind("### `[", 0) == 0) {
      table = line.substr(6, line.find(']') - 6);
    } else if (line.rfind("## ", 0) == 0) {
      table.clear();
    } else if (!table.empty() && line.rfind("| `", 0) == 0) {
      keys.insert(table + "." + line.substr(3, line.find('`', 3) - 3));
    }
  }
  return keys;
}

// The one tripwire of the parameters. A parameter lives in its struct, is read from run files by
// config.cpp (which declares each key as it reads it: run_file_keys()), written to and read from
// the canonical JSON (the run identity: a field missing there would let two different runs share
// one identity) and documented in docs/parameters.md; the wire and the campaign files reuse the
// run-file reader. The struct sizes are those of this platform (x86-64, libstdc++): when one
// changes, add the new field to the field lists of config.cpp and to mutations() here, document
// its key, then update the size.
TEST(Parameters, OneTripwire) {
  EXPECT_EQ(sizeof(BlockSpec), 24u) << "BlockSpec changed";
  EXPECT_EQ(sizeof(EngineParams), 128u) << "EngineParams changed";
  EXPECT_EQ(sizeof(BreakageParams), 64u) << "BreakageParams changed";
  EXPECT_EQ(sizeof(Fidelity), 152u) << "Fidelity changed";
  EXPECT_EQ(sizeof(PackingParams), 320u) << "PackingParams changed";
  EXPECT_EQ(sizeof(ShearRunParams), 752u) << "ShearRunParams changed";
  const std::vector<std::string> keys = run_file_keys();
  const std::set<std::string> documented = documented_keys();
  EXPECT_GT(keys.size(), 40u);
  for (const std::string& k : keys) EXPECT_TRUE(documented.count(k)) << k << " is read from run files but not in docs/parameters.md";
  for (const std::string& k : documented)
    EXPECT_NE(std::find(keys.begin(), keys.end(), k), keys.end()) << k << " is in docs/parameters.md but no run file can set it";
}

TEST(CanonicalJson, EveryFieldChangesTheRecord) {
  const std::string base = to_canonical_json(ShearRunParams{});
  std::set<std::string> records{base};
  for (const auto& [name, mutate] : mutations()) {
    ShearRunParams p;
    mutate(p);
    const std::string j = to_canonical_json(p);
    EXPECT_NE(j, base) << name << " is not in the canonical JSON";
    EXPECT_TRUE(records.insert(j).second) << name << " gives the record of another change";
    // ... and reading it back restores that change.
    EXPECT_EQ(to_canonical_json(shear_run_params_from_json(j)), j) << name;
  }
}

TEST(CanonicalJson, EqualParametersGiveEqualText) {
  EXPECT_EQ(to_canonical_json(ShearRunParams{}), to_canonical_json(ShearRunParams{}));
  EXPECT_EQ(to_canonical_json(fully_non_default()), to_canonical_json(fully_non_default()));
  // The same values assigned in another order, and from a file: the same record.
  ShearRunParams a, b;
  a.confining_pressure = 11030.0;
  a.fidelity.shear_rate = 0.04;
  a.packing.seed = 3;
  b.packing.seed = 3;
  b.fidelity.shear_rate = 0.04;
  b.confining_pressure = 11030.0;
  EXPECT_EQ(to_canonical_json(a), to_canonical_json(b));
  const ShearRunParams c = parse_run_toml("[packing]\nseed = 3\n[loading]\npressure = 11030\n");
  const ShearRunParams d = parse_run_toml("[loading]\npressure = 11030\n[packing]\nseed = 3\n");
  EXPECT_EQ(to_canonical_json(c), to_canonical_json(d));
}

// Keys sorted at every level of a JSON value (read in document order).
void expect_sorted(const nlohmann::ordered_json& j, const std::string& where) {
  if (!j.is_object()) return;
  std::string previous;
  for (const auto& [key, value] : j.items()) {
    EXPECT_LT(previous, key) << "keys out of order in " << where;
    previous = key;
    expect_sorted(value, where + "." + key);
  }
}

TEST(CanonicalJson, SortedCompactAndWithoutThreads) {
  const std::string j = to_canonical_json(fully_non_default());
  expect_sorted(nlohmann::ordered_json::parse(j), "record");
  EXPECT_EQ(j.find('\n'), std::string::npos);
  EXPECT_EQ(j.find(": "), std::string::npos);
  EXPECT_EQ(j.find("threads"), std::string::npos);
  // Bit-identical results for any thread count: the thread count is not part of a run's identity.
  ShearRunParams many = fully_non_default();
  many.engine.threads = 16;
  many.packing.engine.threads = 8;
  EXPECT_EQ(to_canonical_json(many), j);
  EXPECT_EQ(shear_run_params_from_json(j).engine.threads, 1);
  EXPECT_EQ(packing_params_from_json(to_canonical_json(many.packing)).engine.threads, 1);
}

TEST(CanonicalJson, RoundTripIsBitExact) {
  for (const ShearRunParams& p : {ShearRunParams{}, fully_non_default()}) {
    const std::string j = to_canonical_json(p);
    const ShearRunParams q = shear_run_params_from_json(j);
    EXPECT_EQ(to_canonical_json(q), j);
    EXPECT_TRUE(same_bits(q.breakage.internal_cohesion, p.breakage.internal_cohesion));
    EXPECT_TRUE(same_bits(q.engine.plastic_limit, p.engine.plastic_limit));
    EXPECT_TRUE(same_bits(q.engine.damping_ratio, p.engine.damping_ratio));
    EXPECT_TRUE(same_bits(q.engine.gravity.x(), p.engine.gravity.x()));
    EXPECT_TRUE(same_bits(q.engine.gravity.y(), p.engine.gravity.y()));
    EXPECT_TRUE(same_bits(q.engine.global_damping, p.engine.global_damping));
    EXPECT_TRUE(same_bits(q.packing.vibration_frequency, p.packing.vibration_frequency));
    EXPECT_TRUE(same_bits(q.packing.settle_kinetic_energy, p.packing.settle_kinetic_energy));
    EXPECT_EQ(q.packing.seed, p.packing.seed);
    EXPECT_EQ(q.load_mode, p.load_mode);
    EXPECT_EQ(q.fidelity.preset, p.fidelity.preset);
  }
  // Infinity survives as the string "inf" (JSON has no infinity).
  const std::string defaults = to_canonical_json(ShearRunParams{});
  EXPECT_NE(defaults.find("\"internal_cohesion\":\"inf\""), std::string::npos) << defaults;
  EXPECT_TRUE(std::isinf(shear_run_params_from_json(defaults).breakage.internal_cohesion));
  // -0.0 keeps its sign.
  EXPECT_TRUE(std::signbit(shear_run_params_from_json(to_canonical_json(fully_non_default())).engine.gravity.x()));
}

TEST(CanonicalJson, PackingRecordIsTheRunsPackingPart) {
  const ShearRunParams p = fully_non_default();
  const std::string packing = to_canonical_json(p.packing);
  EXPECT_EQ(nlohmann::json::parse(packing), nlohmann::json::parse(to_canonical_json(p))["packing"]);
  const PackingParams back = packing_params_from_json(packing);
  EXPECT_EQ(to_canonical_json(back), packing);
  EXPECT_EQ(back.seed, p.packing.seed);
  EXPECT_EQ(back.size_class, "custom");
  EXPECT_EQ(to_canonical_json(packing_params_from_json(to_canonical_json(PackingParams{}))),
            to_canonical_json(PackingParams{}));
}

TEST(CanonicalJson, FidelityRecordHasEveryKnob) {
  const auto j = nlohmann::json::parse(to_canonical_json(preset("fast")));
  EXPECT_EQ(j.at("preset"), "fast");
  for (const auto& k : kKnobs) EXPECT_TRUE(j.contains(k)) << k;
  EXPECT_EQ(j.size(), kKnobs.size() + 1);
}

TEST(CanonicalJson, MalformedRecordsAreRefused) {
  const auto good = nlohmann::json::parse(to_canonical_json(ShearRunParams{}));
  auto refused = [](const nlohmann::json& j) {
    return error_of([&] { shear_run_params_from_json(j.dump()); });
  };
  {
    auto j = good;
    j["packing"]["engine"].erase("density");
    EXPECT_NE(refused(j).find("packing.engine.density"), std::string::npos);
  }
  {
    auto j = good;
    j["lid_mass"] = "heavy";
    EXPECT_NE(refused(j).find("lid_mass"), std::string::npos);
  }
  {
    auto j = good;
    j["packing"]["seed"] = -1;
    EXPECT_NE(refused(j).find("packing.seed"), std::string::npos);
  }
  {
    auto j = good;
    j["fidelity"]["breakage_check_interval"] = 1.5;
    EXPECT_NE(refused(j).find("fidelity.breakage_check_interval"), std::string::npos);
  }
  {
    auto j = good;
    j["load_mode"] = "sideways";
    EXPECT_NE(refused(j).find("load_mode"), std::string::npos);
  }
  {
    auto j = good;
    j["breakage"]["colour"] = "blue";
    EXPECT_NE(refused(j).find("breakage.colour"), std::string::npos);
  }
  EXPECT_NE(error_of([] { shear_run_params_from_json("{\"packing\": "); }).find("JSON"), std::string::npos);
  EXPECT_NE(error_of([] { packing_params_from_json("[1, 2]"); }).find("object"), std::string::npos);
}

}  // namespace
