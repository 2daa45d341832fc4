// Campaign files -> CampaignSpec (format: docs/client.md; overview: campaign.hpp).
//
// The run-file tables of a campaign ([defaults], [set.defaults], one combination of
// [set.vary], one [[set.cases]] entry) are not parsed here: each is written back out as TOML
// text and handed to wire::from_toml_text, so a campaign accepts exactly what a run file
// accepts and says so in the same words. To keep that parser's "(line N)" true, every value is
// written on the line it had in the campaign file (as a root-level dotted key, which TOML allows
// on any line), padding with blank lines.
#include "rubble/campaign.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <deque>
#include <fstream>
#include <limits>
#include <map>
#include <regex>
#include <set>
#include <sstream>
#include <utility>

#include <fmt/format.h>
#include <toml++/toml.h>

#include "rubble/config.hpp"
#include "rubble/error.hpp"
#include "rubble/read_file.hpp"
#include "rubble/wire.hpp"

namespace rubble::client {
namespace {

using LineMap = std::map<std::string, std::uint32_t, std::less<>>;  // field path -> line

// One value of a run-file table as the campaign file spells it.
struct Leaf {
  std::vector<std::string> keys;  // {"loading", "pressure"}
  std::string path;               // "loading.pressure"
  const toml::node* value = nullptr;
};

// Parameters of one layer (defaults, a set's defaults, one configuration's own values) and the
// campaign-file line of each field it sets.
struct Layer {
  v1::ShearParameters params;
  LineMap lines;
};

struct Draft {
  std::string name, group;
  std::vector<const Layer*> layers;  // applied in order, later ones win
  Layer own;
};

std::uint32_t line_of(const toml::node& n) { return n.source().begin.line; }

std::string join(const std::vector<std::string>& parts, std::string_view sep) {
  std::string out;
  for (const auto& p : parts) {
    if (!out.empty()) out += sep;
    out += p;
  }
  return out;
}

// ---- writing TOML back out ------------------------------------------------------------------

std::string toml_string(std::string_view s) {
  std::string out = "\"";
  for (const char ch : s) {
    const auto c = static_cast<unsigned char>(ch);
    if (c == '"' || c == '\\') {
      out += '\\';
      out += ch;
    } else if (c < 0x20 || c == 0x7f) {
      out += fmt::format("\\u{:04X}", static_cast<unsigned>(c));
    } else {
      out += ch;
    }
  }
  return out + '"';
}

std::string toml_key(std::string_view k) {
  const bool bare = !k.empty() && std::all_of(k.begin(), k.end(), [](char c) {
    return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_' || c == '-';
  });
  return bare ? std::string(k) : toml_string(k);
}

// ---- the reader -----------------------------------------------------------------------------

class Reader {
 public:
  explicit Reader(std::string_view source) : source_(source) {}

  ExpandedCampaign read(std::string_view text);

 private:
  [[noreturn]] void fail(const std::string& message, const toml::node* at = nullptr) const {
    if (at == nullptr) throw Error(ErrorCode::invalid_input, fmt::format("{}: {}", source_, message));
    throw Error(ErrorCode::invalid_input, fmt::format("{}: {} (line {})", source_, message, line_of(*at)));
  }

  toml::table parse(std::string_view text) const;
  void check_keys(const toml::table& t, std::initializer_list<std::string_view> allowed, std::string_view what) const;
  std::string required_name(const toml::table& t, std::string_view what) const;
  void read_header(const toml::table& root, v1::CampaignSpec& spec) const;
  void read_seeds(const toml::table& root, v1::CampaignSpec& spec) const;

  void flatten(const toml::table& t, const std::vector<std::string>& prefix, std::vector<Leaf>& out) const;
  void reject_duplicates(const std::vector<Leaf>& leaves, std::string_view where) const;
  std::string value_text(const Leaf& leaf, std::string_view where) const;
  Layer parse_layer(const std::vector<Leaf>& leaves, std::string_view where) const;
  Layer read_overlay(const toml::node* node, std::string_view where) const;

  void read_set(const toml::table& set, std::size_t index);
  void expand_vary(const toml::table& vary, const std::string& set_name, const Layer& set_defaults);
  void expand_cases(const toml::array& cases, const std::string& set_name, const Layer& set_defaults);

  void validate(ExpandedCampaign& out) const;
  [[noreturn]] void fail_configuration(const Draft& d, const Error& e) const;

  std::string source_;
  Layer defaults_;
  std::deque<Layer> set_defaults_;  // stable addresses: drafts point at them
  std::vector<Draft> drafts_;
  std::vector<CampaignSetInfo> sets_;
};

toml::table Reader::parse(std::string_view text) const {
  try {
    return toml::parse(text, source_);
  } catch (const toml::parse_error& e) {
    fail(fmt::format("TOML syntax error at line {}, column {}: {}", e.source().begin.line, e.source().begin.column,
                     e.description()));
  }
}

void Reader::check_keys(const toml::table& t, std::initializer_list<std::string_view> allowed,
                        std::string_view what) const {
  for (const auto& [key, node] : t) {
    if (std::find(allowed.begin(), allowed.end(), key.str()) != allowed.end()) continue;
    std::vector<std::string> names(allowed.begin(), allowed.end());
    fail(fmt::format("unknown key {} in {}; the keys of {} are {}", key.str(), what, what, join(names, ", ")), &node);
  }
}

std::string Reader::required_name(const toml::table& t, std::string_view what) const {
  const toml::node* n = t.get("name");
  if (n == nullptr) fail(fmt::format("{} has no name (write name = \"...\")", what));
  const auto* s = n->as_string();
  if (s == nullptr || s->get().empty()) fail(fmt::format("the name of {} must be a non-empty string", what), n);
  return s->get();
}

void Reader::read_header(const toml::table& root, v1::CampaignSpec& spec) const {
  spec.set_name(required_name(root, "the campaign"));
  if (const toml::node* d = root.get("description"); d != nullptr && !d->is_string())
    fail("description must be a string", d);
  if (const toml::node* p = root.get("priority")) {
    const auto* i = p->as_integer();
    if (i == nullptr || i->get() < -1000 || i->get() > 1000)
      fail("priority must be an integer in [-1000, 1000] (higher runs first)", p);
    spec.set_priority(static_cast<std::int32_t>(i->get()));
  }
  if (const toml::node* m = root.get("max_attempts")) {
    const auto* i = m->as_integer();
    if (i == nullptr || i->get() < 1 || i->get() > 20) fail("max_attempts must be an integer in [1, 20]", m);
    spec.set_max_attempts(static_cast<std::int32_t>(i->get()));
  }
}

void Reader::read_seeds(const toml::table& root, v1::CampaignSpec& spec) const {
  const toml::node* n = root.get("packing_seeds");
  if (n == nullptr) fail("the campaign has no packing_seeds (write e.g. packing_seeds = [1, 2, 3, 4, 5])");
  const toml::array* a = n->as_array();
  if (a == nullptr || a->empty()) fail("packing_seeds must be a non-empty list of integers", n);
  std::set<std::int64_t> seen;
  for (const toml::node& e : *a) {
    const auto* i = e.as_integer();
    if (i == nullptr || i->get() < 0) fail("packing_seeds must hold integers >= 0", &e);
    if (!seen.insert(i->get()).second) fail(fmt::format("packing seed {} is listed twice", i->get()), &e);
    spec.add_packing_seeds(static_cast<std::uint64_t>(i->get()));
  }
}

// Every value under `t` with its full path. A key may itself hold dots ("loading.pressure" in
// quotes): it is split, so quoted and dotted spellings name the same field.
void Reader::flatten(const toml::table& t, const std::vector<std::string>& prefix, std::vector<Leaf>& out) const {
  for (const auto& [key, node] : t) {
    std::vector<std::string> keys = prefix;
    std::stringstream parts{std::string(key.str())};
    for (std::string part; std::getline(parts, part, '.');) {
      if (part.empty()) fail(fmt::format("\"{}\" is not a field path", key.str()), &node);
      keys.push_back(part);
    }
    if (key.str().empty() || key.str().back() == '.') fail(fmt::format("\"{}\" is not a field path", key.str()), &node);
    if (const toml::table* sub = node.as_table()) {
      flatten(*sub, keys, out);
    } else {
      out.push_back(Leaf{keys, join(keys, "."), &node});
    }
  }
  // File order (a toml::table iterates its keys sorted).
  std::stable_sort(out.begin(), out.end(), [](const Leaf& a, const Leaf& b) {
    const auto& pa = a.value->source().begin;
    const auto& pb = b.value->source().begin;
    return std::pair(pa.line, pa.column) < std::pair(pb.line, pb.column);
  });
}

// The quoted and the dotted spelling of one path are different TOML keys but one field.
void Reader::reject_duplicates(const std::vector<Leaf>& leaves, std::string_view where) const {
  std::map<std::string, const Leaf*> seen;
  for (const Leaf& leaf : leaves)
    if (auto [it, fresh] = seen.emplace(leaf.path, &leaf); !fresh)
      fail(fmt::format("{} sets {} twice (also on line {})", where, leaf.path, line_of(*it->second->value)), leaf.value);
}

std::string Reader::value_text(const Leaf& leaf, std::string_view where) const {
  const toml::node& v = *leaf.value;
  if (const auto* s = v.as_string()) return toml_string(s->get());
  if (const auto* i = v.as_integer()) return fmt::format("{}", i->get());
  if (const auto* b = v.as_boolean()) return b->get() ? "true" : "false";
  if (const auto* f = v.as_floating_point()) {
    const double x = f->get();
    if (std::isnan(x)) return "nan";
    if (std::isinf(x)) return x > 0 ? "inf" : "-inf";
    std::string s = fmt::format("{}", x);  // shortest text that reads back to the same bits
    if (s.find_first_of(".eE") == std::string::npos) s += ".0";
    return s;
  }
  if (v.is_array())
    fail(fmt::format("{} in {} is a list; lists of values to vary go in [set.vary]", leaf.path, where), &v);
  fail(fmt::format("{} in {} must be a number, a string or a boolean", leaf.path, where), &v);
}

Layer Reader::parse_layer(const std::vector<Leaf>& leaves, std::string_view where) const {
  Layer layer;
  std::string text;
  std::uint32_t line = 1;
  for (const Leaf& leaf : leaves) {
    const std::uint32_t want = line_of(*leaf.value);
    for (; line < want; ++line) text += '\n';
    std::vector<std::string> keys;
    for (const auto& k : leaf.keys) keys.push_back(toml_key(k));
    text += fmt::format("{} = {}\n", join(keys, "."), value_text(leaf, where));
    ++line;
    layer.lines[leaf.path] = want;
  }
  layer.params = wire::from_toml_text(text, fmt::format("{}: {}", source_, where));
  return layer;
}

Layer Reader::read_overlay(const toml::node* node, std::string_view where) const {
  if (node == nullptr) return {};
  const toml::table* t = node->as_table();
  if (t == nullptr) fail(fmt::format("{} must be a table", where), node);
  std::vector<Leaf> leaves;
  flatten(*t, {}, leaves);
  reject_duplicates(leaves, where);
  return parse_layer(leaves, where);
}

// ---- sets -----------------------------------------------------------------------------------

// How a field is named in a configuration name: its key ("pressure"), or its whole path when
// two fields of the set share the key.
std::vector<std::string> labels_of(const std::vector<Leaf>& leaves) {
  std::map<std::string, int> count;
  for (const Leaf& l : leaves) ++count[l.keys.back()];
  std::vector<std::string> labels;
  for (const Leaf& l : leaves) labels.push_back(count[l.keys.back()] > 1 ? l.path : l.keys.back());
  return labels;
}

// A value as it appears in a configuration name: 5750, 2.4, inf, small.
std::string label_value(const toml::node& v) {
  if (const auto* s = v.as_string()) return s->get();
  if (const auto* i = v.as_integer()) return fmt::format("{}", i->get());
  if (const auto* f = v.as_floating_point()) return fmt::format("{}", f->get());
  if (const auto* b = v.as_boolean()) return b->get() ? "true" : "false";
  return "?";
}

std::string name_of(const std::string& set_name, const std::vector<Leaf>& leaves) {
  const std::vector<std::string> labels = labels_of(leaves);
  std::string name = set_name;
  for (std::size_t i = 0; i < leaves.size(); ++i) name += fmt::format("/{}={}", labels[i], label_value(*leaves[i].value));
  return name;
}

void Reader::read_set(const toml::table& set, std::size_t index) {
  const std::string what = fmt::format("set {}", index + 1);
  check_keys(set, {"name", "description", "defaults", "vary", "cases"}, "a [[set]]");
  const std::string name = required_name(set, what);
  if (name.find_first_of("/=") != std::string::npos) fail(fmt::format("set name \"{}\" must not contain / or =", name), set.get("name"));
  for (const auto& s : sets_)
    if (s.name == name) fail(fmt::format("two sets are named \"{}\"", name), set.get("name"));
  const std::size_t before = drafts_.size();
  set_defaults_.push_back(read_overlay(set.get("defaults"), fmt::format("set {} [defaults]", name)));
  const toml::node* vary = set.get("vary");
  const toml::node* cases = set.get("cases");
  if ((vary == nullptr) == (cases == nullptr))
    fail(fmt::format("set \"{}\" needs exactly one of [set.vary] (lists to combine) and [[set.cases]]", name),
         set.get("name"));
  if (vary != nullptr) {
    if (!vary->is_table()) fail(fmt::format("vary of set \"{}\" must be a table of lists", name), vary);
    expand_vary(*vary->as_table(), name, set_defaults_.back());
  } else {
    if (!cases->is_array_of_tables() || cases->as_array()->empty())
      fail(fmt::format("cases of set \"{}\" must be a list of tables ([[set.cases]])", name), cases);
    expand_cases(*cases->as_array(), name, set_defaults_.back());
  }
  sets_.push_back({name, drafts_.size() - before});
}

void Reader::expand_vary(const toml::table& vary, const std::string& set_name, const Layer& set_defaults) {
  std::vector<Leaf> axes;
  flatten(vary, {}, axes);
  if (axes.empty()) fail(fmt::format("[set.vary] of set \"{}\" is empty", set_name));
  reject_duplicates(axes, fmt::format("[set.vary] of set \"{}\"", set_name));
  for (const Leaf& a : axes) {
    if (a.keys.size() != 2)
      fail(fmt::format("vary key \"{}\" of set \"{}\" is not a field path table.key (e.g. loading.pressure)", a.path,
                       set_name),
           a.value);
    const toml::array* list = a.value->as_array();
    if (list == nullptr) fail(fmt::format("vary {} of set \"{}\" must be a list of values", a.path, set_name), a.value);
    if (list->empty()) fail(fmt::format("vary {} of set \"{}\" is an empty list", a.path, set_name), a.value);
    for (const toml::node& v : *list)
      if (!v.is_string() && !v.is_number() && !v.is_boolean())
        fail(fmt::format("vary {} of set \"{}\" must list numbers, strings or booleans", a.path, set_name), &v);
  }
  // The cartesian product, the first list outermost; `pick` counts like an odometer.
  std::vector<std::size_t> pick(axes.size(), 0);
  for (;;) {
    std::vector<Leaf> values;
    for (std::size_t i = 0; i < axes.size(); ++i) {
      const toml::node& v = *axes[i].value->as_array()->get(pick[i]);
      values.push_back(Leaf{axes[i].keys, axes[i].path, &v});
    }
    Draft d;
    d.name = name_of(set_name, values);
    d.group = set_name;
    d.layers = {&defaults_, &set_defaults};
    d.own = parse_layer(values, fmt::format("set {} [vary]", set_name));
    drafts_.push_back(std::move(d));
    std::size_t i = axes.size();
    while (i > 0 && ++pick[i - 1] == axes[i - 1].value->as_array()->size()) pick[--i] = 0;
    if (i == 0) break;
  }
}

void Reader::expand_cases(const toml::array& cases, const std::string& set_name, const Layer& set_defaults) {
  for (std::size_t k = 0; k < cases.size(); ++k) {
    const toml::table& c = *cases[k].as_table();
    const std::string where = fmt::format("set {} case {}", set_name, k + 1);
    std::string label;
    if (const toml::node* n = c.get("name")) {
      if (!n->is_string() || n->as_string()->get().empty())
        fail(fmt::format("the name of {} must be a non-empty string", where), n);
      label = n->as_string()->get();
    }
    std::vector<Leaf> leaves;
    flatten(c, {}, leaves);
    std::erase_if(leaves, [](const Leaf& l) { return l.path == "name"; });
    if (leaves.empty()) fail(fmt::format("{} sets no field", where), &cases[k]);
    reject_duplicates(leaves, where);
    Draft d;
    d.name = label.empty() ? name_of(set_name, leaves) : fmt::format("{}/{}", set_name, label);
    d.group = set_name;
    d.layers = {&defaults_, &set_defaults};
    d.own = parse_layer(leaves, where);
    drafts_.push_back(std::move(d));
  }
}

// ---- checks over the whole campaign ---------------------------------------------------------

// The engine's message names the field but counts lines in the generated run file; point it at
// the campaign file's line of that field instead (the last layer that set it), when known.
[[noreturn]] void Reader::fail_configuration(const Draft& d, const Error& e) const {
  static const std::regex trailing_line(R"( \(line \d+\)$)");
  std::string message = std::regex_replace(std::string(e.what()), trailing_line, "");
  LineMap lines;
  for (const Layer* layer : d.layers)
    for (const auto& [path, line] : layer->lines) lines[path] = line;
  for (const auto& [path, line] : d.own.lines) lines[path] = line;
  std::size_t best = std::string::npos;
  std::uint32_t best_line = 0;
  for (const auto& [path, line] : lines) {
    const std::size_t at = message.find(path);
    if (at < best) {
      best = at;
      best_line = line;
    }
  }
  if (best_line > 0) message += fmt::format(" (line {})", best_line);
  throw Error(ErrorCode::invalid_input, message);
}

void Reader::validate(ExpandedCampaign& out) const {
  std::map<std::string, const Draft*> by_name;
  std::map<std::string, const Draft*> by_parameters;
  std::set<std::string> packings;
  for (const Draft& d : drafts_) {
    if (auto [it, fresh] = by_name.emplace(d.name, &d); !fresh)
      fail(fmt::format("two configurations are named \"{}\" (sets {} and {})", d.name, it->second->group, d.group));
    v1::ShearParameters params;
    for (const Layer* layer : d.layers) wire::merge(params, layer->params);
    wire::merge(params, d.own.params);
    const std::string context = fmt::format("{}: configuration {}", source_, d.name);
    for (int s = 0; s < out.spec.packing_seeds_size(); ++s) {
      ShearRunParams engine;
      try {
        engine = wire::to_engine(params, out.spec.packing_seeds(s), context);
      } catch (const Error& e) {
        fail_configuration(d, e);
      }
      packings.insert(to_canonical_json(engine.packing));
      if (s > 0) continue;
      // Two configurations with one parameter set would be one run stored twice over.
      if (auto [it, fresh] = by_parameters.emplace(to_canonical_json(engine), &d); !fresh)
        fail(fmt::format("configurations \"{}\" and \"{}\" have the same parameters", it->second->name, d.name));
    }
    v1::Configuration& c = *out.spec.add_configurations();
    c.set_name(d.name);
    c.set_group(d.group);
    *c.mutable_parameters() = std::move(params);
  }
  out.distinct_packings = packings.size();
}

ExpandedCampaign Reader::read(std::string_view text) {
  const toml::table root = parse(text);
  check_keys(root, {"name", "description", "packing_seeds", "priority", "max_attempts", "defaults", "set"},
             "a campaign");
  ExpandedCampaign out;
  read_header(root, out.spec);
  read_seeds(root, out.spec);
  defaults_ = read_overlay(root.get("defaults"), "[defaults]");
  const toml::node* sets = root.get("set");
  if (sets == nullptr) fail("the campaign has no [[set]]");
  if (!sets->is_array_of_tables() || sets->as_array()->empty()) fail("set must be a list of tables ([[set]])", sets);
  const toml::array& list = *sets->as_array();
  for (std::size_t i = 0; i < list.size(); ++i) read_set(*list[i].as_table(), i);
  validate(out);
  out.sets = sets_;
  return out;
}

}  // namespace

ExpandedCampaign expand_campaign(std::string_view text, std::string_view source) { return Reader(source).read(text); }

ExpandedCampaign load_campaign(const std::string& path) {
  return expand_campaign(read_file(path, "campaign file", ErrorCode::invalid_input), path);
}

}  // namespace rubble::client
