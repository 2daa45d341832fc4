// Run files, presets and canonical JSON (rubble/config.hpp).
//
// Two halves with different readers. The TOML half serves a person: it turns their file into
// ShearRunParams and explains every mistake in their own vocabulary (the file, the `table.key`
// they wrote, the value, its unit, the allowed range, the line). The JSON half serves machines:
// every field under its C++ name, keys sorted, doubles that parse back to the same bits, so that
// equal parameters give equal text and the service can hash it as the run's identity.
#include "rubble/config.hpp"

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iterator>
#include <limits>
#include <map>
#include <set>
#include <sstream>
#include <utility>

#include <fmt/format.h>
#include <nlohmann/json.hpp>
#include <toml++/toml.h>

#include "rubble/error.hpp"
#include "rubble/read_file.hpp"

namespace rubble::detail {
extern const std::string_view presets_toml_text;  // generated from engine/presets/presets.toml
}  // namespace rubble::detail

namespace rubble {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

// ================================ TOML: messages ============================================

// The file being read, and the line of every key read from it: a range error is often found
// only once the whole file is in the structs (by the engine's validate functions), and it should
// still point at the line the user has to change.
struct Source {
  std::string name;
  std::map<std::string, std::uint32_t, std::less<>> lines;  // "table.key" -> line (1-based)
  std::vector<std::string>* keys = nullptr;  // when set: every key the reader asks for, "table.key"
};

// The run file's error: the source's name in front, its line as data (and in what()).
[[noreturn]] void fail(const Source& src, const std::string& message, std::uint32_t line = 0,
                       ErrorSubject subject = {}) {
  subject.line = line;
  throw Error(ErrorCode::invalid_input, fmt::format("{}: {}", src.name, message), std::move(subject));
}

const char* kind_of(const toml::node& n) {
  switch (n.type()) {
    case toml::node_type::integer: return "an integer";
    case toml::node_type::floating_point: return "a floating-point number";
    case toml::node_type::string: return "a string";
    case toml::node_type::boolean: return "a boolean";
    case toml::node_type::table: return "a table";
    case toml::node_type::array: return "an array";
    default: return "a date or time";
  }
}

// "key = <value as written> is a string" for scalars; "key is a table" when there is nothing
// short to quote.
std::string describe(const std::string& path, const toml::node& n) {
  std::string value;
  if (const auto* i = n.as_integer()) value = fmt::format("{}", i->get());
  if (const auto* f = n.as_floating_point()) value = fmt::format("{}", f->get());
  if (const auto* s = n.as_string()) value = fmt::format("\"{}\"", s->get());
  if (const auto* b = n.as_boolean()) value = b->get() ? "true" : "false";
  if (value.empty()) return fmt::format("{} is {}", path, kind_of(n));
  return fmt::format("{} = {} is {}", path, value, kind_of(n));
}

std::string quoted_list(const std::vector<std::string>& names, std::string_view open = "",
                        std::string_view close = "") {
  std::string out;
  for (const auto& n : names) {
    if (!out.empty()) out += ", ";
    out += fmt::format("{}{}{}", open, n, close);
  }
  return out;
}

toml::table parse_toml(std::string_view text, const Source& src) {
  try {
    return toml::parse(text, src.name);
  } catch (const toml::parse_error& e) {
    const auto& at = e.source().begin;
    fail(src, fmt::format("TOML syntax error at line {}, column {}: {}", at.line, at.column,
                          e.description()));
  }
}

// ================================ TOML: one table ===========================================

// Reads the keys of one table. Every accessor both declares its key allowed and reads it, so
// the list of allowed keys an error shows can never drift from what is actually read.
class TableReader {
 public:
  TableReader(const toml::table& root, std::string name, Source& src)
      : table_(root.get_as<toml::table>(name)), name_(std::move(name)), src_(src) {}

  // Each returns true when the file sets the key (and then has stored it in `out`).
  bool number(std::string_view key, std::string_view unit, double& out);
  bool text(std::string_view key, std::string& out);
  template <class Int>
  bool integer(std::string_view key, std::int64_t lo, std::int64_t hi, std::string_view unit,
               Int& out);

  std::string path(std::string_view key) const { return fmt::format("{}.{}", name_, key); }
  std::uint32_t line(std::string_view key) const {
    const auto it = src_.lines.find(path(key));
    return it == src_.lines.end() ? 0 : it->second;
  }

  // To call after the accessors: a key nobody asked for is a typo or a misplaced key.
  void reject_unknown() const;
  // Declared keys the table does not set (a preset must set them all).
  std::vector<std::string> missing() const;

 private:
  const toml::node* lookup(std::string_view key);

  const toml::table* table_;  // null when the file has no such table
  std::string name_;
  Source& src_;
  std::vector<std::string> declared_;
};

const toml::node* TableReader::lookup(std::string_view key) {
  declared_.emplace_back(key);
  if (src_.keys != nullptr) src_.keys->push_back(path(key));
  if (table_ == nullptr) return nullptr;
  const toml::node* n = table_->get(key);
  if (n != nullptr) src_.lines[path(key)] = n->source().begin.line;
  return n;
}

bool TableReader::number(std::string_view key, std::string_view unit, double& out) {
  const toml::node* n = lookup(key);
  if (n == nullptr) return false;
  double v = 0.0;
  if (const auto* i = n->as_integer()) {
    v = static_cast<double>(i->get());
  } else if (const auto* f = n->as_floating_point()) {
    v = f->get();
  } else {
    fail(src_, fmt::format("{}; expected a number in {}", describe(path(key), *n), unit), line(key));
  }
  // NaN would slip through comparisons downstream; say so here, where the key is known.
  if (std::isnan(v))
    fail(src_, fmt::format("{} = {} is not a number; expected a value in {}", path(key), v, unit),
         line(key), ErrorSubject{path(key), fmt::format("{}", v), std::string(unit)});
  out = v;
  return true;
}

bool TableReader::text(std::string_view key, std::string& out) {
  const toml::node* n = lookup(key);
  if (n == nullptr) return false;
  const auto* s = n->as_string();
  if (s == nullptr)
    fail(src_, fmt::format("{}; expected a string", describe(path(key), *n)), line(key));
  out = s->get();
  return true;
}

template <class Int>
bool TableReader::integer(std::string_view key, std::int64_t lo, std::int64_t hi,
                          std::string_view unit, Int& out) {
  const toml::node* n = lookup(key);
  if (n == nullptr) return false;
  const auto* i = n->as_integer();
  if (i == nullptr) {
    // A count written as 5.0 is still a float in TOML; accepting it would hide 5.5 next time.
    const char* hint = n->is_floating_point() ? " (write it without a decimal point)" : "";
    const std::string what = unit.empty() ? "" : fmt::format(" ({})", unit);
    fail(src_, fmt::format("{}; expected an integer{}{}", describe(path(key), *n), what, hint),
         line(key));
  }
  const std::int64_t v = i->get();
  if (v < lo || v > hi) {
    const std::string u = unit.empty() ? "" : fmt::format(" {}", unit);
    fail(src_, fmt::format("{} = {}{} is outside the allowed range [{}, {}]{}", path(key), v, u, lo,
                           hi, u),
         line(key), ErrorSubject{path(key), fmt::format("{}", v), std::string(unit)});
  }
  out = static_cast<Int>(v);
  return true;
}

void TableReader::reject_unknown() const {
  if (table_ == nullptr) return;
  for (const auto& [key, node] : *table_) {
    if (std::find(declared_.begin(), declared_.end(), key.str()) != declared_.end()) continue;
    fail(src_,
         fmt::format("unknown key {}; the keys of [{}] are {}", path(key.str()), name_,
                     quoted_list(declared_)),
         node.source().begin.line);
  }
}

std::vector<std::string> TableReader::missing() const {
  std::vector<std::string> out;
  for (const auto& k : declared_)
    if (table_ == nullptr || !table_->contains(k)) out.push_back(k);
  return out;
}

// ================================ Presets ===================================================

// The knobs of rubble::Fidelity, spelled as in presets.toml and a run's [fidelity] table.
// Returns how many of them the table sets.
int read_knobs(TableReader& r, Fidelity& f) {
  constexpr std::int64_t int_max = std::numeric_limits<int>::max();
  int set = 0;
  set += r.text("mode", f.mode);
  set += r.number("time_step", "s", f.time_step);
  set += r.number("time_step_fraction", "1", f.time_step_fraction);
  set += r.number("shear_rate", "m/s", f.shear_rate);
  // The range itself is validate(Fidelity)'s; here only what fits in an int.
  set += r.integer("breakage_check_interval", 0, int_max, "steps", f.breakage_check_interval);
  set += r.number("mesh_spacing", "1 (fraction of w)", f.mesh_spacing);
  set += r.number("sample_interval", "m", f.sample_interval);
  set += r.number("max_shear_displacement", "m", f.max_shear_displacement);
  set += r.text("fragment_time_step", f.fragment_time_step);
  return set;
}

// The line to point at for a message about `field`: its own line when the file sets it, else
// that of the first key the file sets among those the message mentions (a check across tables,
// "δ_max must be below box.length", is fixed at either; the one the user wrote is the useful one).
std::uint32_t line_of(const Source& src, const std::string& field, const std::string& message) {
  if (const auto it = src.lines.find(field); it != src.lines.end()) return it->second;
  std::size_t first = std::string::npos;
  std::uint32_t line = 0;
  // Whole keys only: packing.porosity must not match inside packing.porosity_tolerance.
  auto mentions = [&](const std::string& key) {
    for (auto at = message.find(key); at != std::string::npos; at = message.find(key, at + 1)) {
      const std::size_t end = at + key.size();
      if (end == message.size() || !(std::isalnum(static_cast<unsigned char>(message[end])) || message[end] == '_'))
        return at;
    }
    return std::string::npos;
  };
  for (const auto& [key, key_line] : src.lines) {
    const auto at = mentions(key);
    if (at < first) {
      first = at;
      line = key_line;
    }
  }
  return line;
}

// Runs an engine validate function and restates its message for the file: the source name in
// front, the field renamed to the key the file uses (by `rename`, which returns "" to keep it),
// and the line of that key when the file set it.
void explain_errors(const Source& src, const std::function<void()>& check,
                    const std::function<std::string(const std::string&)>& rename = {}) {
  try {
    check();
  } catch (const Error& e) {
    if (e.code() != ErrorCode::invalid_input) throw;
    std::string message = e.message();
    ErrorSubject subject = e.subject();
    if (rename && !subject.field.empty() && message.rfind(subject.field, 0) == 0) {
      if (std::string renamed = rename(subject.field); !renamed.empty()) {
        message.replace(0, subject.field.size(), renamed);
        subject.field = std::move(renamed);
      }
    }
    const std::uint32_t line = line_of(src, subject.field, message);
    fail(src, message, line, std::move(subject));
  }
}

Fidelity read_preset(const toml::table& root, const std::string& name, Source& src) {
  TableReader r(root, name, src);
  std::string description;
  r.text("description", description);
  Fidelity f;
  read_knobs(r, f);
  r.reject_unknown();
  // A preset must be complete: a knob left at the struct's default would silently be paper's.
  if (const auto missing = r.missing(); !missing.empty())
    fail(src, fmt::format("preset [{}] does not set {}", name, quoted_list(missing)));
  f.preset = name;
  explain_errors(src, [&] { validate(f); }, [&](const std::string& field) {
    return field.starts_with("fidelity.") ? name + field.substr(8) : std::string{};
  });
  return f;
}

std::vector<Fidelity> parse_presets(std::string_view text) {
  Source src{"presets.toml", {}};
  const toml::table root = parse_toml(text, src);
  // toml::table is a sorted map; the file's order (paper first, then coarser) is the order of
  // the tables' header lines.
  std::vector<std::pair<std::uint32_t, std::string>> order;
  for (const auto& [key, node] : root) {
    if (!node.is_table())
      fail(src, fmt::format("{}; every top-level entry must be a preset table",
                            describe(std::string(key.str()), node)),
           node.source().begin.line);
    order.emplace_back(node.source().begin.line, std::string(key.str()));
  }
  std::sort(order.begin(), order.end());
  std::vector<Fidelity> out;
  for (const auto& [line, name] : order) out.push_back(read_preset(root, name, src));
  if (out.empty()) fail(src, "no presets");
  return out;
}

// Parsed once; a failure is not cached (C++ retries a static whose initialiser threw).
const std::vector<Fidelity>& all_presets() {
  static const std::vector<Fidelity> presets = parse_presets(presets_toml());
  return presets;
}

const Fidelity* find_preset(std::string_view name) {
  for (const auto& f : all_presets())
    if (f.preset == name) return &f;
  return nullptr;
}

// ================================ Run files =================================================

constexpr const char* kRunTables[] = {"box",      "particles", "packing", "material", "breakage",
                                      "loading",  "analysis",  "fidelity", "output",  "run"};

void reject_unknown_tables(const toml::table& root, const Source& src) {
  std::vector<std::string> allowed(std::begin(kRunTables), std::end(kRunTables));
  for (const auto& [key, node] : root) {
    const bool known = std::find(allowed.begin(), allowed.end(), key.str()) != allowed.end();
    if (!known)
      fail(src,
           fmt::format("unknown {} '{}'; a run file has the tables {}",
                       node.is_table() ? "table" : "top-level key", key.str(),
                       quoted_list(allowed, "[", "]")),
           node.source().begin.line);
    if (!node.is_table())
      fail(src, fmt::format("{}; expected a table [{}]", describe(std::string(key.str()), node),
                            key.str()),
           node.source().begin.line);
  }
}

void read_box(const toml::table& root, Source& src, ShearRunParams& p) {
  TableReader r(root, "box", src);
  r.number("length", "m", p.packing.box_length);
  r.number("height", "m", p.packing.box_height);
  // Pseudo-2D: the particles span the box's thickness, so the box sets the block's t.
  r.number("thickness", "m", p.packing.block.thickness);
  r.integer("layers", 1, 16, "", p.packing.layers);
  r.reject_unknown();
}

// The two size classes of the study (docs/model.md, "Parameters of the study"), and their w x h in m.
struct SizeClass {
  const char* name;
  double width, height;
};
constexpr SizeClass kSizeClasses[] = {{"small", 0.030, 0.020}, {"large", 0.060, 0.040}};

void read_particles(const toml::table& root, Source& src, ShearRunParams& p) {
  TableReader r(root, "particles", src);
  std::string size = "small";
  r.text("size", size);
  double width = 0.0, height = 0.0;
  const bool has_width = r.number("width", "m", width);
  const bool has_height = r.number("height", "m", height);
  r.reject_unknown();

  p.packing.size_class = size;
  if (size == "custom") {
    if (!has_width || !has_height)
      fail(src, fmt::format("particles.size = \"custom\" needs both particles.width and "
                            "particles.height (m); the file sets {}",
                            has_width ? "only width" : has_height ? "only height" : "neither"),
           r.line("size"));
    p.packing.block.width = width;
    p.packing.block.height = height;
    return;
  }
  for (const auto& c : kSizeClasses) {
    if (size != c.name) continue;
    // A named class fixes the block; a width beside it would be silently ignored or silently
    // make the label lie, so it is refused.
    if (has_width || has_height) {
      const char* key = has_width ? "width" : "height";
      fail(src,
           fmt::format("{} = {} m is only allowed with particles.size = \"custom\"; size \"{}\" "
                       "has {} x {} m blocks",
                       r.path(key), has_width ? width : height, size, c.width, c.height),
           r.line(key));
    }
    p.packing.block.width = c.width;
    p.packing.block.height = c.height;
    return;
  }
  fail(src,
       fmt::format("particles.size = \"{}\" is not a size class; allowed: \"small\" (0.03 x 0.02 m), "
                   "\"large\" (0.06 x 0.04 m), \"custom\" (with width and height)",
                   size),
       r.line("size"));
}

void read_packing(const toml::table& root, Source& src, ShearRunParams& p) {
  TableReader r(root, "packing", src);
  PackingParams& k = p.packing;
  r.integer("seed", 0, std::numeric_limits<std::int64_t>::max(), "", k.seed);
  r.number("porosity", "1", k.target_porosity);
  r.number("porosity_tolerance", "1", k.porosity_tolerance);
  r.number("deposition_friction", "1", k.deposition_friction);
  r.number("deposition_damping", "1/s", k.deposition_damping);
  r.number("vibration_amplitude", "m", k.vibration_amplitude);
  r.number("vibration_frequency", "Hz", k.vibration_frequency);
  r.number("vibration_time", "s", k.vibration_time);
  r.number("vibration_burst", "s", k.vibration_burst);
  r.number("vibration_time_limit", "s", k.vibration_time_limit);
  r.number("deposition_time_limit", "s", k.deposition_time_limit);
  r.number("settle_time_limit", "s", k.settle_time_limit);
  r.number("settle_kinetic_energy", "J", k.settle_kinetic_energy);
  r.number("rest_speed", "m/s", k.rest_speed);
  r.reject_unknown();
}

void read_material(const toml::table& root, Source& src, ShearRunParams& p) {
  TableReader r(root, "material", src);
  EngineParams& e = p.engine;
  r.number("density", "kg/m^3", e.density);
  r.number("youngs_modulus", "Pa", e.youngs_modulus);
  r.number("plastic_limit", "Pa", e.plastic_limit);
  r.number("damping_ratio", "1", e.damping_ratio);
  r.number("tangential_stiffness_ratio", "1", e.tangential_stiffness_ratio);
  r.number("friction_particle", "1", e.friction_particle);
  r.number("friction_wall", "1", e.friction_wall);
  r.reject_unknown();
}

void read_breakage(const toml::table& root, Source& src, ShearRunParams& p) {
  TableReader r(root, "breakage", src);
  BreakageParams& b = p.breakage;
  r.number("cohesion", "Pa", b.internal_cohesion);
  r.number("friction", "1", b.internal_friction);
  r.integer("generation_limit", std::numeric_limits<int>::min(), std::numeric_limits<int>::max(),
            "generations", b.generation_limit);
  r.number("min_fragment_area_fraction", "1", b.min_fragment_area_fraction);
  r.number("min_fragment_width_fraction", "1", b.min_fragment_width_fraction);
  r.reject_unknown();
}

void read_loading(const toml::table& root, Source& src, ShearRunParams& p) {
  TableReader r(root, "loading", src);
  r.number("pressure", "Pa", p.confining_pressure);
  std::string mode = "area";
  if (r.text("mode", mode)) {
    if (mode == "area") {
      p.load_mode = LoadMode::area;
    } else if (mode == "constant") {
      p.load_mode = LoadMode::constant;
    } else {
      fail(src,
           fmt::format("loading.mode = \"{}\" is not a load mode; allowed: \"area\" (N = P (L - "
                       "delta) t), \"constant\" (N = P L t)",
                       mode),
           r.line("mode"));
    }
  }
  std::string rotation = "free";
  if (r.text("lid_rotation", rotation)) {
    if (rotation == "free") {
      p.lid_rotation = LidRotation::free;
    } else if (rotation == "fixed") {
      p.lid_rotation = LidRotation::fixed;
    } else {
      fail(src,
           fmt::format("loading.lid_rotation = \"{}\" is not allowed; allowed: \"free\" (the lid rotates "
                       "about z), \"fixed\" (a guided lid keeps its orientation)",
                       rotation),
           r.line("lid_rotation"));
    }
  }
  r.number("lid_mass", "kg", p.lid_mass);
  r.number("lid_thickness", "m", p.lid_thickness);
  r.number("load_ramp_time", "s", p.consolidation_ramp_time);
  r.number("consolidation_time_limit", "s", p.consolidation_time_limit);
  r.reject_unknown();
}

// Returns whether the file sets the window (its default depends on δ_max, known only later).
bool read_analysis(const toml::table& root, Source& src, ShearRunParams& p) {
  TableReader r(root, "analysis", src);
  const bool set = r.number("window", "m", p.analysis_window);
  r.reject_unknown();
  return set;
}

void read_fidelity(const toml::table& root, Source& src, ShearRunParams& p) {
  TableReader r(root, "fidelity", src);
  std::string name = "paper";
  r.text("preset", name);
  const Fidelity* chosen = find_preset(name);
  if (chosen == nullptr)
    fail(src,
         fmt::format("fidelity.preset = \"{}\" is not a preset; the presets are {}", name,
                     quoted_list(preset_names())),
         r.line("preset"));
  Fidelity f = *chosen;
  // Results carry the fidelity by name, so a tuned preset must not pass for the preset itself.
  if (read_knobs(r, f) > 0) f.preset = name + "+custom";
  r.reject_unknown();
  p.fidelity = std::move(f);
}

void read_output(const toml::table& root, Source& src, ShearRunParams& p) {
  TableReader r(root, "output", src);
  r.number("snapshot_interval", "m", p.snapshot_interval);
  r.reject_unknown();
}

void read_run(const toml::table& root, Source& src, ShearRunParams& p) {
  TableReader r(root, "run", src);
  r.integer("threads", 1, 256, "threads", p.engine.threads);
  r.reject_unknown();
}

// The run file spells some fields differently from the structs whose validate() checks them.
std::string run_file_name(const std::string& field) {
  static const std::map<std::string, std::string, std::less<>> names = {
      // EngineParams (the run's material; its time step comes from [fidelity]).
      {"density", "material.density"},
      {"youngs_modulus", "material.youngs_modulus"},
      {"plastic_limit", "material.plastic_limit"},
      {"damping_ratio", "material.damping_ratio"},
      {"tangential_stiffness_ratio", "material.tangential_stiffness_ratio"},
      {"friction_particle", "material.friction_particle"},
      {"friction_wall", "material.friction_wall"},
      {"time_step", "fidelity.time_step"},
      {"threads", "run.threads"},
      // BreakageParams (two of its members come from [fidelity]).
      {"internal_cohesion", "breakage.cohesion"},
      {"internal_friction", "breakage.friction"},
      {"generation_limit", "breakage.generation_limit"},
      {"min_fragment_area_fraction", "breakage.min_fragment_area_fraction"},
      {"min_fragment_width_fraction", "breakage.min_fragment_width_fraction"},
      {"mesh_spacing", "fidelity.mesh_spacing"},
      {"check_interval", "fidelity.breakage_check_interval"},
  };
  const auto it = names.find(field);
  return it == names.end() ? std::string{} : it->second;
}

// The parts first, each with the file's names, then the whole for the checks across tables
// (δ_max < L, window <= δ_max, ...). The packing's own engine is only threads away from the
// defaults, already range-checked, so validate(packing) speaks in file names throughout.
void validate_run(const ShearRunParams& p, const Source& src) {
  explain_errors(src, [&] { validate(p.packing); });
  explain_errors(src, [&] { validate(p.fidelity); });
  explain_errors(src, [&] { validate(p.engine); }, run_file_name);
  explain_errors(src, [&] { validate(p.breakage); }, run_file_name);
  explain_errors(src, [&] { validate(p); }, run_file_name);
}

// ================================ Canonical JSON ============================================
//
// One list of fields per struct, `fields(record, visitor)`, drives both directions, so the
// writer and the reader cannot disagree about what a record holds. Const and non-const records
// share the list through the template parameter.

using nlohmann::json;

template <class T, class U>
concept Record = std::same_as<std::remove_const_t<T>, U>;

template <class B, class V>
  requires Record<B, BlockSpec>
void fields(B& b, V& v) {
  v("width", b.width);
  v("height", b.height);
  v("thickness", b.thickness);
}

template <class E, class V>
  requires Record<E, EngineParams>
void fields(E& e, V& v) {
  v("density", e.density);
  v("youngs_modulus", e.youngs_modulus);
  v("plastic_limit", e.plastic_limit);
  v("damping_ratio", e.damping_ratio);
  v("tangential_stiffness_ratio", e.tangential_stiffness_ratio);
  v("friction_particle", e.friction_particle);
  v("friction_wall", e.friction_wall);
  v("time_step", e.time_step);
  v("time_step_safety", e.time_step_safety);
  v("gravity", e.gravity);
  v("global_damping", e.global_damping);
  v("neighbour_skin", e.neighbour_skin);
  v("parallel_min_items", e.parallel_min_items);
  // `threads` is deliberately absent: results are bit-identical for any thread count, so the
  // same run on 1 or 16 threads must have the same identity. The reader leaves it at 1.
}

template <class K, class V>
  requires Record<K, BreakageParams>
void fields(K& b, V& v) {
  v("internal_cohesion", b.internal_cohesion);
  v("internal_friction", b.internal_friction);
  v("mesh_spacing", b.mesh_spacing);
  v("min_line_fraction", b.min_line_fraction);
  v("boundary_band_fraction", b.boundary_band_fraction);
  v("min_fragment_area_fraction", b.min_fragment_area_fraction);
  v("min_fragment_width_fraction", b.min_fragment_width_fraction);
  v("generation_limit", b.generation_limit);
  v("check_interval", b.check_interval);
}

template <class F, class V>
  requires Record<F, Fidelity>
void fields(F& f, V& v) {
  v("preset", f.preset);
  v("mode", f.mode);
  v("time_step", f.time_step);
  v("time_step_fraction", f.time_step_fraction);
  v("shear_rate", f.shear_rate);
  v("breakage_check_interval", f.breakage_check_interval);
  v("mesh_spacing", f.mesh_spacing);
  v("sample_interval", f.sample_interval);
  v("max_shear_displacement", f.max_shear_displacement);
  v("fragment_time_step", f.fragment_time_step);
}

// A field that canonical JSON leaves out at its default (a field added after runs were stored:
// their identities do not change), and reads as the default when absent.
template <class T>
struct Defaulted {
  T& value;
  std::remove_const_t<T> fallback;
};
template <class T>
Defaulted<T> defaulted(T& value, std::remove_const_t<T> fallback) {
  return {value, fallback};
}

template <class P, class V>
  requires Record<P, PackingParams>
void fields(P& p, V& v) {
  v("size_class", p.size_class);
  v("block", p.block);
  v("box_length", p.box_length);
  v("box_height", p.box_height);
  v("layers", defaulted(p.layers, 1));
  v("seed", p.seed);
  v("target_porosity", p.target_porosity);
  v("porosity_tolerance", p.porosity_tolerance);
  v("deposition_friction", p.deposition_friction);
  v("deposition_damping", p.deposition_damping);
  v("vibration_amplitude", p.vibration_amplitude);
  v("vibration_frequency", p.vibration_frequency);
  v("vibration_time", p.vibration_time);
  v("vibration_burst", p.vibration_burst);
  v("vibration_time_limit", p.vibration_time_limit);
  v("deposition_time_limit", p.deposition_time_limit);
  v("settle_time_limit", p.settle_time_limit);
  v("settle_kinetic_energy", p.settle_kinetic_energy);
  v("rest_speed", p.rest_speed);
  v("engine", p.engine);
}

template <class S, class V>
  requires Record<S, ShearRunParams>
void fields(S& s, V& v) {
  v("packing", s.packing);
  v("engine", s.engine);
  v("breakage", s.breakage);
  v("confining_pressure", s.confining_pressure);
  v("load_mode", s.load_mode);
  v("lid_rotation", s.lid_rotation);
  v("lid_mass", s.lid_mass);
  v("lid_thickness", s.lid_thickness);
  v("analysis_window", s.analysis_window);
  v("consolidation_ramp_time", s.consolidation_ramp_time);
  v("consolidation_time_limit", s.consolidation_time_limit);
  v("consolidation_min_time", s.consolidation_min_time);
  v("lid_rest_velocity", s.lid_rest_velocity);
  v("snapshot_interval", s.snapshot_interval);
  v("fidelity", s.fidelity);
}

// The structs that have a field list above: they nest as JSON objects.
template <class T>
concept HasFields = Record<T, BlockSpec> || Record<T, EngineParams> ||
                    Record<T, BreakageParams> || Record<T, Fidelity> ||
                    Record<T, PackingParams> || Record<T, ShearRunParams>;

// JSON has no infinity (c = ∞ is the no-breakage run); non-finite values become strings.
// nlohmann prints finite doubles in the shortest form that parses back to the same bits.
json encode(double x) {
  if (std::isnan(x)) return "nan";
  if (std::isinf(x)) return x > 0 ? "inf" : "-inf";
  return x;
}

const char* load_mode_name(LoadMode m) { return m == LoadMode::area ? "area" : "constant"; }
const char* lid_rotation_name(LidRotation m) { return m == LidRotation::free ? "free" : "fixed"; }

struct JsonWriter {
  json& out;

  void operator()(const char* key, double x) { out[key] = encode(x); }
  void operator()(const char* key, int x) { out[key] = x; }
  template <class T>
  void operator()(const char* key, const Defaulted<T>& d) {
    if (d.value != d.fallback) (*this)(key, d.value);
  }
  void operator()(const char* key, std::uint64_t x) { out[key] = x; }
  void operator()(const char* key, const std::string& s) { out[key] = s; }
  void operator()(const char* key, const Vec2& g) { out[key] = json::array({encode(g.x()), encode(g.y())}); }
  void operator()(const char* key, LoadMode m) { out[key] = load_mode_name(m); }
  void operator()(const char* key, LidRotation m) { out[key] = lid_rotation_name(m); }
  template <HasFields R>
  void operator()(const char* key, const R& record) {
    out[key] = write(record);
  }

  template <HasFields R>
  static json write(const R& record) {
    json j = json::object();
    JsonWriter w{j};
    fields(record, w);
    return j;
  }
};

[[noreturn]] void json_fail(const std::string& message) {
  throw Error(ErrorCode::invalid_input, fmt::format("canonical JSON: {}", message));
}

// Reads one JSON object into a record, field by field; strict both ways (a missing field or an
// unexpected one is an error), since a record from another schema must not pass as this one.
struct JsonReader {
  const json& in;
  std::string prefix;  // "packing.engine." for nested objects
  std::set<std::string, std::less<>> seen{};

  const json& at(const char* key) {
    seen.insert(key);
    const auto it = in.find(key);
    if (it == in.end()) json_fail(fmt::format("field {}{} is missing", prefix, key));
    return *it;
  }
  [[noreturn]] void malformed(const char* key, const json& j, const char* expected) const {
    json_fail(fmt::format("field {}{} = {} is not {}", prefix, key, j.dump(), expected));
  }
  double decode(const char* key, const json& j) const {
    if (j.is_number()) return j.get<double>();
    if (j == "inf") return kInf;
    if (j == "-inf") return -kInf;
    if (j == "nan") return std::numeric_limits<double>::quiet_NaN();
    malformed(key, j, "a number (or \"inf\", \"-inf\", \"nan\")");
  }

  void operator()(const char* key, double& x) { x = decode(key, at(key)); }
  template <class T>
  void operator()(const char* key, Defaulted<T> d) {
    if (in.contains(key)) {
      (*this)(key, d.value);
    } else {
      d.value = d.fallback;
    }
  }
  void operator()(const char* key, int& x) {
    const json& j = at(key);
    if (!j.is_number_integer()) malformed(key, j, "an integer");
    const auto v = j.get<std::int64_t>();
    if (v < std::numeric_limits<int>::min() || v > std::numeric_limits<int>::max())
      malformed(key, j, "a 32-bit integer");
    x = static_cast<int>(v);
  }
  void operator()(const char* key, std::uint64_t& x) {
    const json& j = at(key);
    if (!j.is_number_unsigned()) malformed(key, j, "an unsigned integer");
    x = j.get<std::uint64_t>();
  }
  void operator()(const char* key, std::string& s) {
    const json& j = at(key);
    if (!j.is_string()) malformed(key, j, "a string");
    s = j.get<std::string>();
  }
  void operator()(const char* key, Vec2& g) {
    const json& j = at(key);
    if (!j.is_array() || j.size() != 2) malformed(key, j, "an array [x, y]");
    g = Vec2(decode(key, j[0]), decode(key, j[1]));
  }
  void operator()(const char* key, LoadMode& m) {
    const json& j = at(key);
    if (j == "area") {
      m = LoadMode::area;
    } else if (j == "constant") {
      m = LoadMode::constant;
    } else {
      malformed(key, j, "\"area\" or \"constant\"");
    }
  }
  void operator()(const char* key, LidRotation& m) {
    const json& j = at(key);
    if (j == "free") {
      m = LidRotation::free;
    } else if (j == "fixed") {
      m = LidRotation::fixed;
    } else {
      malformed(key, j, "\"free\" or \"fixed\"");
    }
  }
  template <HasFields R>
  void operator()(const char* key, R& record) {
    const json& j = at(key);
    if (!j.is_object()) malformed(key, j, "an object");
    read(j, record, prefix + key + ".");
  }

  template <HasFields R>
  static void read(const json& j, R& record, const std::string& prefix) {
    JsonReader r{j, prefix};
    fields(record, r);
    for (const auto& [key, value] : j.items())
      if (!r.seen.contains(key)) json_fail(fmt::format("unexpected field {}{}", prefix, key));
  }
};

template <HasFields R>
R from_canonical_json(std::string_view text) {
  json j;
  try {
    j = json::parse(text);
  } catch (const json::parse_error& e) {
    json_fail(fmt::format("not valid JSON: {}", e.what()));
  }
  if (!j.is_object()) json_fail("the record is not a JSON object");
  R record;
  JsonReader::read(j, record, "");
  return record;
}

}  // namespace

// ================================ Public interface ==========================================

namespace {

ShearRunParams parse_run(std::string_view text, Source& src, std::string_view preset_override) {
  const toml::table root = parse_toml(text, src);
  reject_unknown_tables(root, src);

  ShearRunParams p;
  read_box(root, src, p);
  read_particles(root, src, p);
  read_packing(root, src, p);
  read_material(root, src, p);
  read_breakage(root, src, p);
  read_loading(root, src, p);
  const bool window_set = read_analysis(root, src, p);
  read_fidelity(root, src, p);
  // A preset named on the command line replaces the file's whole [fidelity] choice.
  if (!preset_override.empty()) p.fidelity = preset(preset_override);
  read_output(root, src, p);
  read_run(root, src, p);

  // The fidelity knobs that the engine keeps elsewhere. time_step_fraction is resolved by the
  // scene, which knows the stiffest contact.
  p.breakage.check_interval = p.fidelity.breakage_check_interval;
  p.breakage.mesh_spacing = p.fidelity.mesh_spacing;
  p.engine.time_step = p.fidelity.time_step;
  // The packing keeps the study's material and step (it is shared by every configuration with
  // the same size class, L, H and seed); only the thread count follows the run.
  p.packing.engine.threads = p.engine.threads;
  // The study's window (0.3 m) does not fit a coarse preset's shorter test: then the window is
  // the whole test, unless the file says otherwise.
  if (!window_set) p.analysis_window = std::min(default_analysis_window, p.fidelity.max_shear_displacement);

  validate_run(p, src);
  return p;
}

}  // namespace

ShearRunParams parse_run_toml(std::string_view text, std::string_view source, std::string_view preset_override) {
  Source src{std::string(source), {}};
  return parse_run(text, src, preset_override);
}

std::vector<std::string> run_file_keys() {
  std::vector<std::string> keys;
  // An empty file, and one with the keys that only a custom block size reads.
  for (std::string_view text : {std::string_view(""), std::string_view("[particles]\nsize = \"custom\"\nwidth = 0.03\n"
                                                                         "height = 0.02\n")}) {
    Source src{"<keys>", {}, &keys};
    parse_run(text, src, {});
  }
  std::vector<std::string> unique;
  for (const std::string& k : keys)
    if (std::find(unique.begin(), unique.end(), k) == unique.end()) unique.push_back(k);
  return unique;
}

ShearRunParams load_run_file(const std::string& path, std::string_view preset_override) {
  return parse_run_toml(read_file(path, "run file"), path, preset_override);
}

std::string_view presets_toml() { return detail::presets_toml_text; }

std::vector<std::string> preset_names() {
  std::vector<std::string> names;
  for (const auto& f : all_presets()) names.push_back(f.preset);
  return names;
}

Fidelity preset(std::string_view name) {
  if (const Fidelity* f = find_preset(name)) return *f;
  throw Error(ErrorCode::invalid_input,
              fmt::format("unknown fidelity preset \"{}\"; the presets are {}", name,
                          quoted_list(preset_names())));
}

std::string to_canonical_json(const PackingParams& p) { return JsonWriter::write(p).dump(); }
std::string to_canonical_json(const ShearRunParams& p) { return JsonWriter::write(p).dump(); }
std::string to_canonical_json(const Fidelity& f) { return JsonWriter::write(f).dump(); }

PackingParams packing_params_from_json(std::string_view json) {
  return from_canonical_json<PackingParams>(json);
}

ShearRunParams shear_run_params_from_json(std::string_view json) {
  return from_canonical_json<ShearRunParams>(json);
}

}  // namespace rubble

namespace rubble {

std::string run_difference(const ShearRunParams& a, const ShearRunParams& b) {
  const nlohmann::json fa = nlohmann::json::parse(to_canonical_json(a)).flatten();
  const nlohmann::json fb = nlohmann::json::parse(to_canonical_json(b)).flatten();
  if (fa == fb) return "";
  // JSON pointers ("/fidelity/time_step") as the run file's dotted names.
  auto dotted = [](std::string pointer) {
    if (!pointer.empty() && pointer[0] == '/') pointer.erase(0, 1);
    for (char& c : pointer)
      if (c == '/') c = '.';
    return pointer;
  };
  for (const auto& [key, value] : fa.items()) {
    const auto other = fb.find(key);
    if (other == fb.end()) return fmt::format("{}: {} against nothing", dotted(key), value.dump());
    if (*other != value) return fmt::format("{}: {} against {}", dotted(key), value.dump(), other->dump());
  }
  for (const auto& [key, value] : fb.items())
    if (!fa.contains(key)) return fmt::format("{}: nothing against {}", dotted(key), value.dump());
  return "the canonical forms differ";
}

}  // namespace rubble
