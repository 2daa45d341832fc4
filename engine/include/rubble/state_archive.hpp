#pragma once
// StateArchive: named columns of exact numbers, what a checkpoint is made of (docs/hdf5-layout.md,
// "Checkpoint file"). The engine and the shear test put their state in; rubble/h5io.hpp writes an
// archive to HDF5 and reads it back; resuming takes the state out again.
//
// Doubles are kept as they are (their bit patterns survive HDF5's native double), so that a
// resumed run continues bit for bit. A column of doubles has a width (2 for a point in the
// plane, 4 for a box); integer columns hold signed 64-bit values (unsigned ids fit: they stay
// far below 2^63). Getting a column that is absent, or of another width, is an Error(invalid
// input) naming it: a checkpoint that lacks part of the state is refused, never half-resumed.
#include <cstdint>
#include <cstring>
#include <map>
#include <string>
#include <type_traits>
#include <vector>

#include <fmt/format.h>

#include "rubble/error.hpp"

namespace rubble {

class StateArchive {
 public:
  struct Reals {
    std::vector<double> data;
    std::size_t width = 1;
  };

  // --- putting --------------------------------------------------------------------------------
  void put(const std::string& name, std::vector<double> data, std::size_t width = 1) {
    reals_[name] = Reals{std::move(data), width};
  }
  void put_ints(const std::string& name, std::vector<std::int64_t> data) { ints_[name] = std::move(data); }
  void put_text(const std::string& name, const std::string& text) { texts_[name] = text; }
  void put_real(const std::string& name, double value) { put(name, {value}); }
  void put_int(const std::string& name, std::int64_t value) { put_ints(name, {value}); }
  // A vector of values made of doubles only and nothing else (double, Vec2, Aabb2: fixed-size
  // Eigen vectors are plain arrays of doubles), one row each.
  template <class T>
  void put_rows(const std::string& name, const std::vector<T>& rows) {
    static_assert(sizeof(T) % sizeof(double) == 0, "rows are made of doubles");
    std::vector<double> flat(rows.size() * (sizeof(T) / sizeof(double)));
    if (!rows.empty()) std::memcpy(flat.data(), static_cast<const void*>(rows.data()), rows.size() * sizeof(T));
    put(name, std::move(flat), sizeof(T) / sizeof(double));
  }
  // A vector of integers of any integral type (bool included).
  template <class T>
  void put_int_rows(const std::string& name, const std::vector<T>& rows) {
    std::vector<std::int64_t> v;
    v.reserve(rows.size());
    for (const T& x : rows) v.push_back(static_cast<std::int64_t>(x));
    put_ints(name, std::move(v));
  }

  // --- getting --------------------------------------------------------------------------------
  bool has(const std::string& name) const {
    return reals_.count(name) > 0 || ints_.count(name) > 0 || texts_.count(name) > 0;
  }
  const Reals& reals(const std::string& name) const {
    const auto it = reals_.find(name);
    if (it == reals_.end()) missing(name, "numbers");
    return it->second;
  }
  const std::vector<std::int64_t>& ints(const std::string& name) const {
    const auto it = ints_.find(name);
    if (it == ints_.end()) missing(name, "integers");
    return it->second;
  }
  const std::string& text(const std::string& name) const {
    const auto it = texts_.find(name);
    if (it == texts_.end()) missing(name, "text");
    return it->second;
  }
  double real(const std::string& name) const {
    const Reals& r = reals(name);
    if (r.data.size() != 1) wrong(name, fmt::format("{} values, expected one", r.data.size()));
    return r.data[0];
  }
  std::int64_t integer(const std::string& name) const {
    const auto& v = ints(name);
    if (v.size() != 1) wrong(name, fmt::format("{} values, expected one", v.size()));
    return v[0];
  }
  template <class T>
  std::vector<T> rows(const std::string& name) const {
    static_assert(sizeof(T) % sizeof(double) == 0, "rows are made of doubles");
    const Reals& r = reals(name);
    constexpr std::size_t width = sizeof(T) / sizeof(double);
    if (r.width != width || r.data.size() % width != 0)
      wrong(name, fmt::format("{} values of width {}, expected width {}", r.data.size(), r.width, width));
    std::vector<T> out(r.data.size() / width);
    if (!out.empty()) std::memcpy(static_cast<void*>(out.data()), r.data.data(), out.size() * sizeof(T));
    return out;
  }
  template <class T>
  std::vector<T> int_rows(const std::string& name) const {
    const auto& v = ints(name);
    std::vector<T> out;
    out.reserve(v.size());
    for (std::int64_t x : v) out.push_back(static_cast<T>(x));
    return out;
  }
  // Throws unless the column has exactly `n` rows.
  void require_rows(const std::string& name, std::size_t n, std::size_t actual) const {
    if (actual != n) wrong(name, fmt::format("{} rows, expected {}", actual, n));
  }

  const std::map<std::string, Reals>& all_reals() const noexcept { return reals_; }
  const std::map<std::string, std::vector<std::int64_t>>& all_ints() const noexcept { return ints_; }
  const std::map<std::string, std::string>& all_texts() const noexcept { return texts_; }

 private:
  [[noreturn]] static void missing(const std::string& name, const char* kind) {
    throw Error(ErrorCode::invalid_input, fmt::format("the checkpoint lacks its state column '{}' ({})", name, kind));
  }
  [[noreturn]] static void wrong(const std::string& name, const std::string& what) {
    throw Error(ErrorCode::invalid_input, fmt::format("the checkpoint's state column '{}' has {}", name, what));
  }

  std::map<std::string, Reals> reals_;
  std::map<std::string, std::vector<std::int64_t>> ints_;
  std::map<std::string, std::string> texts_;
};

}  // namespace rubble
