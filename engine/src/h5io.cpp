// HDF5 packing and run files, and the XDMF index beside a run (layout: docs/hdf5-layout.md).
//
// Written with the HDF5 C API. Every handle lives in an `Id`, which closes it when it goes out
// of scope, so an exception anywhere in a write or a read leaks nothing; HDF5's own error
// printing is switched off and each failure becomes Error(io) naming the file, what failed and
// the object, with HDF5's innermost message appended.
//
// A write goes to "<path>.tmp" (and "<stem>.xdmf.tmp"), is closed, and only then renamed into
// place; anything that fails on the way removes the temporary files, so a reader never sees a
// half-written file at `path`.
#include "rubble/h5io.hpp"
#include "rubble/scene_fields.hpp"

#include <hdf5.h>
#include <unistd.h>

#include <cstdint>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <fcntl.h>
#include <limits>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "rubble/config.hpp"
#include "rubble/sha256.hpp"
#include "rubble/error.hpp"
#include "rubble/version.hpp"

namespace rubble {
namespace {

namespace fs = std::filesystem;

constexpr int kFormatVersion = 2;  // 2: «7» (packing rest and strike-off record, fragment time step, events before/during shearing)
constexpr const char* kPackingFormat = "rubble-packing";
constexpr const char* kRunFormat = "rubble-run";

// The C API spells "default property list", "default error stack" and "whole dataspace" as the
// id 0 and "variable-length string" as SIZE_MAX, through C casts that the project's warning set
// rejects; these are the same values.
constexpr hid_t kDefault = 0;
constexpr hid_t kAll = 0;
constexpr std::size_t kVariableLength = std::numeric_limits<std::size_t>::max();

// ---- Errors --------------------------------------------------------------------------------

// HDF5 keeps a stack of what went wrong, most specific entry first when walked upward; that
// entry usually carries the useful part (errno text, "object not found").
herr_t keep_innermost(unsigned n, const H5E_error2_t* entry, void* out) {
  if (n == 0 && entry->desc != nullptr) *static_cast<std::string*>(out) = entry->desc;
  return 0;
}

std::string take_hdf5_message() {
  std::string message;
  H5Ewalk2(kDefault, H5E_WALK_UPWARD, keep_innermost, &message);
  H5Eclear2(kDefault);
  return message;
}

[[noreturn]] void io_error(const std::string& file, const std::string& what) {
  const std::string detail = take_hdf5_message();
  throw Error(ErrorCode::io, detail.empty() ? fmt::format("{}: {}", file, what)
                                            : fmt::format("{}: {} (HDF5: {})", file, what, detail));
}

[[noreturn]] void invalid(const std::string& file, const std::string& what) {
  throw Error(ErrorCode::invalid_input, fmt::format("{}: {}", file, what));
}

// Called at every entry point: automatic printing would put HDF5's stack trace on stderr
// beside our own message. (Per thread in thread-safe builds of HDF5, hence not just once.)
void silence_hdf5() { H5Eset_auto2(kDefault, nullptr, nullptr); }

// ---- Handles -------------------------------------------------------------------------------

// One HDF5 identifier and the function that releases it.
class Id {
 public:
  using Closer = herr_t (*)(hid_t);
  Id() = default;
  Id(hid_t id, Closer closer) noexcept : id_(id), closer_(closer) {}
  Id(Id&& other) noexcept : id_(std::exchange(other.id_, -1)), closer_(other.closer_) {}
  Id& operator=(Id&& other) noexcept {
    if (this != &other) {
      release();
      id_ = std::exchange(other.id_, -1);
      closer_ = other.closer_;
    }
    return *this;
  }
  Id(const Id&) = delete;
  Id& operator=(const Id&) = delete;
  ~Id() { release(); }

  hid_t get() const noexcept { return id_; }
  // Closes now and says whether HDF5 succeeded: closing a file flushes it, so a writer must
  // look at the result rather than leave it to the destructor.
  bool close() noexcept {
    if (id_ < 0) return true;
    const herr_t status = closer_(std::exchange(id_, -1));
    return status >= 0;
  }

 private:
  void release() noexcept {
    if (id_ >= 0) closer_(std::exchange(id_, -1));
  }
  hid_t id_ = -1;
  Closer closer_ = nullptr;
};

// An open file or group with what an error message needs: the user's file name (not the
// temporary one) and the object's path inside the file.
class Node {
 public:
  Node(std::string file, std::string name, Id id)
      : file_(std::move(file)), name_(std::move(name)), id_(std::move(id)) {}
  hid_t id() const noexcept { return id_.get(); }
  const std::string& file() const noexcept { return file_; }
  const std::string& name() const noexcept { return name_; }
  std::string path_of(const std::string& child) const {
    return name_ == "/" ? "/" + child : name_ + "/" + child;
  }
  // "<file>: <what> <object>", e.g. "run.h5: cannot create dataset /series/time".
  [[noreturn]] void fail(const std::string& what, const std::string& object) const {
    io_error(file_, what + " " + object);
  }
  bool close() noexcept { return id_.close(); }

 private:
  std::string file_;
  std::string name_;
  Id id_;
};

Id checked(hid_t id, Id::Closer closer, const Node& at, const std::string& what, const std::string& object) {
  if (id < 0) at.fail(what, object);
  return Id(id, closer);
}

// ---- Types ---------------------------------------------------------------------------------

// Memory types are the machine's; file types are fixed little-endian so that a file means the
// same everywhere. HDF5 converts between the two (a no-op on x86).
template <class T>
hid_t memory_type() {
  if constexpr (std::is_same_v<T, double>) {
    return H5T_NATIVE_DOUBLE;
  } else {
    static_assert(std::is_integral_v<T> && (sizeof(T) == 4 || sizeof(T) == 8));
    if constexpr (std::is_signed_v<T>)
      return sizeof(T) == 4 ? H5T_NATIVE_INT32 : H5T_NATIVE_INT64;
    else
      return sizeof(T) == 4 ? H5T_NATIVE_UINT32 : H5T_NATIVE_UINT64;
  }
}

template <class T>
hid_t file_type() {
  if constexpr (std::is_same_v<T, double>) {
    return H5T_IEEE_F64LE;
  } else {
    if constexpr (std::is_signed_v<T>)
      return sizeof(T) == 4 ? H5T_STD_I32LE : H5T_STD_I64LE;
    else
      return sizeof(T) == 4 ? H5T_STD_U32LE : H5T_STD_U64LE;
  }
}

// Variable-length UTF-8: h5py returns these as str and MATLAB's h5readatt as char, and the JSON
// parameters have no length limit.
Id string_type(const Node& at, const std::string& object) {
  Id type = checked(H5Tcopy(H5T_C_S1), H5Tclose, at, "cannot make the string type for", object);
  if (H5Tset_size(type.get(), kVariableLength) < 0 || H5Tset_cset(type.get(), H5T_CSET_UTF8) < 0)
    at.fail("cannot make the string type for", object);
  return type;
}

// ---- Groups --------------------------------------------------------------------------------

bool has_child(const Node& at, const std::string& name) {
  return H5Lexists(at.id(), name.c_str(), kDefault) > 0;
}

Node create_group(const Node& parent, const std::string& name) {
  const std::string path = parent.path_of(name);
  Id id = checked(H5Gcreate2(parent.id(), name.c_str(), kDefault, kDefault, kDefault), H5Gclose, parent,
                  "cannot create group", path);
  return Node(parent.file(), path, std::move(id));
}

Node open_group(const Node& parent, const std::string& name) {
  const std::string path = parent.path_of(name);
  if (!has_child(parent, name)) parent.fail("missing group", path);
  Id id = checked(H5Gopen2(parent.id(), name.c_str(), kDefault), H5Gclose, parent, "cannot open group", path);
  return Node(parent.file(), path, std::move(id));
}

// ---- Attributes ----------------------------------------------------------------------------

std::string attribute_label(const Node& at, const std::string& name) {
  return fmt::format("{} of {}", name, at.name());
}

void write_scalar_attribute(const Node& at, const std::string& name, hid_t stored_type, hid_t given_type,
                            const void* value) {
  const std::string label = attribute_label(at, name);
  Id space = checked(H5Screate(H5S_SCALAR), H5Sclose, at, "cannot make a dataspace for attribute", label);
  Id attribute = checked(H5Acreate2(at.id(), name.c_str(), stored_type, space.get(), kDefault, kDefault),
                         H5Aclose, at, "cannot create attribute", label);
  if (H5Awrite(attribute.get(), given_type, value) < 0) at.fail("cannot write attribute", label);
}

// Numbers as attributes; a bool is stored as an explicit int32 0/1 by its caller instead.
template <class T>
concept Number = std::is_arithmetic_v<T> && !std::is_same_v<T, bool>;

template <Number T>
void put_attribute(const Node& at, const std::string& name, T value) {
  write_scalar_attribute(at, name, file_type<T>(), memory_type<T>(), &value);
}

void put_attribute(const Node& at, const std::string& name, const std::string& value) {
  Id type = string_type(at, attribute_label(at, name));
  const char* text = value.c_str();
  write_scalar_attribute(at, name, type.get(), type.get(), &text);
}

Id open_attribute(const Node& at, const std::string& name) {
  if (H5Aexists(at.id(), name.c_str()) <= 0) at.fail("missing attribute", attribute_label(at, name));
  return checked(H5Aopen(at.id(), name.c_str(), kDefault), H5Aclose, at, "cannot open attribute",
                 attribute_label(at, name));
}

// Frees the buffers HDF5 allocated for a variable-length string read, whatever happens next.
class VariableLengthRead {
 public:
  VariableLengthRead(hid_t type, hid_t space) : type_(type), space_(space) {}
  VariableLengthRead(const VariableLengthRead&) = delete;
  VariableLengthRead& operator=(const VariableLengthRead&) = delete;
  ~VariableLengthRead() {
    if (text != nullptr) H5Dvlen_reclaim(type_, space_, kDefault, &text);
  }
  char* text = nullptr;

 private:
  hid_t type_, space_;
};

// Either kind of HDF5 string: variable length (ours, h5py's) or fixed length (MATLAB's).
std::string read_string_attribute(const Node& at, const std::string& name) {
  const std::string label = attribute_label(at, name);
  Id attribute = open_attribute(at, name);
  Id stored = checked(H5Aget_type(attribute.get()), H5Tclose, at, "cannot get the type of attribute", label);
  if (H5Tget_class(stored.get()) != H5T_STRING) at.fail("not a string: attribute", label);
  Id space =
      checked(H5Aget_space(attribute.get()), H5Sclose, at, "cannot get the dataspace of attribute", label);
  if (H5Sget_simple_extent_npoints(space.get()) != 1) at.fail("not a single string: attribute", label);

  if (H5Tis_variable_str(stored.get()) > 0) {
    Id type = string_type(at, label);
    VariableLengthRead read(type.get(), space.get());
    if (H5Aread(attribute.get(), type.get(), &read.text) < 0) at.fail("cannot read attribute", label);
    return read.text == nullptr ? std::string() : std::string(read.text);
  }
  // One byte more than stored: a null-padded or space-padded string of full length would lose
  // its last character to the terminator of a same-size null-terminated memory type.
  const std::size_t size = H5Tget_size(stored.get()) + 1;
  Id type = checked(H5Tcopy(H5T_C_S1), H5Tclose, at, "cannot make the string type for", label);
  if (H5Tset_size(type.get(), size) < 0) at.fail("cannot make the string type for", label);
  std::string text(size, '\0');
  if (H5Aread(attribute.get(), type.get(), text.data()) < 0) at.fail("cannot read attribute", label);
  text.resize(text.find('\0'));
  return text;
}

// Reads an integer attribute into an integer or a float attribute into a double; HDF5 converts
// between widths (an int32 format_version reads fine into an int, a uint64 into a size_t).
template <class T>
T read_number_attribute(const Node& at, const std::string& name) {
  const std::string label = attribute_label(at, name);
  Id attribute = open_attribute(at, name);
  Id stored = checked(H5Aget_type(attribute.get()), H5Tclose, at, "cannot get the type of attribute", label);
  const H5T_class_t kind = H5Tget_class(stored.get());
  const H5T_class_t wanted = std::is_floating_point_v<T> ? H5T_FLOAT : H5T_INTEGER;
  if (kind != wanted)
    at.fail(
        std::is_floating_point_v<T> ? "not a floating-point number: attribute" : "not an integer: attribute",
        label);
  Id space =
      checked(H5Aget_space(attribute.get()), H5Sclose, at, "cannot get the dataspace of attribute", label);
  if (H5Sget_simple_extent_npoints(space.get()) != 1) at.fail("not a single value: attribute", label);
  T value{};
  if (H5Aread(attribute.get(), memory_type<T>(), &value) < 0) at.fail("cannot read attribute", label);
  return value;
}

// ---- Datasets ------------------------------------------------------------------------------

// A dataset of n values (columns == 0) or n rows of `columns` values, row-major as in h5py and
// as XDMF expects; zero rows make a zero-sized dataset (HDF5 allows it), so a column that can be
// empty is still present with its unit.
template <class T>
void put_dataset(const Node& at, const std::string& name, const std::vector<T>& values, std::size_t columns,
                 const std::string& unit, const std::string& description) {
  const std::string path = at.path_of(name);
  const std::size_t width = columns == 0 ? 1 : columns;
  if (values.size() % width != 0)
    invalid(at.file(), fmt::format("{}: {} values do not fill rows of {}", path, values.size(), width));
  const hsize_t dims[2] = {values.size() / width, columns};
  Id space = checked(H5Screate_simple(columns == 0 ? 1 : 2, dims, nullptr), H5Sclose, at,
                     "cannot make the dataspace of dataset", path);
  Id dataset =
      checked(H5Dcreate2(at.id(), name.c_str(), file_type<T>(), space.get(), kDefault, kDefault, kDefault),
              H5Dclose, at, "cannot create dataset", path);
  if (!values.empty() && H5Dwrite(dataset.get(), memory_type<T>(), kAll, kAll, kDefault, values.data()) < 0)
    at.fail("cannot write dataset", path);
  const Node node(at.file(), path, std::move(dataset));
  put_attribute(node, "unit", unit);
  if (!description.empty()) put_attribute(node, "description", description);
}

Id open_dataset(const Node& at, const std::string& name) {
  const std::string path = at.path_of(name);
  if (!has_child(at, name)) at.fail("missing dataset", path);
  return checked(H5Dopen2(at.id(), name.c_str(), kDefault), H5Dclose, at, "cannot open dataset", path);
}

// Rows of a 1-D dataset, or of a 2-D one with `columns` columns; anything else is refused.
hsize_t dataset_rows(const Node& at, const std::string& name, hid_t dataset, std::size_t columns) {
  const std::string path = at.path_of(name);
  Id space = checked(H5Dget_space(dataset), H5Sclose, at, "cannot get the dataspace of dataset", path);
  const int rank = H5Sget_simple_extent_ndims(space.get());
  const int wanted = columns == 0 ? 1 : 2;
  if (rank != wanted) at.fail(fmt::format("rank {} (expected {}) of dataset", rank, wanted), path);
  hsize_t dims[2] = {0, 0};
  H5Sget_simple_extent_dims(space.get(), dims, nullptr);
  if (columns != 0 && dims[1] != columns)
    at.fail(fmt::format("{} columns (expected {}) in dataset", dims[1], columns), path);
  return dims[0];
}

template <class T>
std::vector<T> read_dataset(const Node& at, const std::string& name, std::size_t columns) {
  const std::string path = at.path_of(name);
  Id dataset = open_dataset(at, name);
  Id stored = checked(H5Dget_type(dataset.get()), H5Tclose, at, "cannot get the type of dataset", path);
  const H5T_class_t wanted = std::is_floating_point_v<T> ? H5T_FLOAT : H5T_INTEGER;
  if (H5Tget_class(stored.get()) != wanted)
    at.fail(std::is_floating_point_v<T> ? "not floating-point: dataset" : "not integer: dataset", path);
  const hsize_t rows = dataset_rows(at, name, dataset.get(), columns);
  std::vector<T> values(static_cast<std::size_t>(rows) * (columns == 0 ? 1 : columns));
  if (!values.empty() && H5Dread(dataset.get(), memory_type<T>(), kAll, kAll, kDefault, values.data()) < 0)
    at.fail("cannot read dataset", path);
  return values;
}

// ---- Files ---------------------------------------------------------------------------------

// Closing fails while any object of the file is still open (H5F_CLOSE_SEMI), so a handle that
// escaped its owner shows up as an error instead of a file that silently stays open.
Id file_access(const std::string& file) {
  Id fapl(H5Pcreate(H5P_FILE_ACCESS), H5Pclose);
  if (fapl.get() < 0 || H5Pset_fclose_degree(fapl.get(), H5F_CLOSE_SEMI) < 0)
    io_error(file, "cannot make the file access properties");
  return fapl;
}

// `userblock`: bytes HDF5 leaves to the application at the start of the file (0, or a power of
// two of at least 512).
Node create_file(const std::string& temporary, const std::string& file, hsize_t userblock = 0) {
  Id fapl = file_access(file);
  Id fcpl(H5Pcreate(H5P_FILE_CREATE), H5Pclose);
  if (fcpl.get() < 0 || (userblock > 0 && H5Pset_userblock(fcpl.get(), userblock) < 0))
    io_error(file, "cannot make the file creation properties");
  const hid_t id = H5Fcreate(temporary.c_str(), H5F_ACC_TRUNC, fcpl.get(), fapl.get());
  if (id < 0) io_error(file, fmt::format("cannot create {}", temporary));
  return Node(file, "/", Id(id, H5Fclose));
}

void close_file(Node& root) {
  if (!root.close()) io_error(root.file(), "cannot close (flush) the file");
}

Node open_file(const std::string& file) {
  std::error_code ec;
  if (!fs::exists(file, ec)) throw Error(ErrorCode::io, fmt::format("{}: no such file", file));
  if (fs::is_directory(file, ec))
    throw Error(ErrorCode::io, fmt::format("{}: is a directory, not an HDF5 file", file));
  if (H5Fis_hdf5(file.c_str()) <= 0) {
    take_hdf5_message();
    throw Error(ErrorCode::io, fmt::format("{}: not an HDF5 file", file));
  }
  Id fapl = file_access(file);
  const hid_t id = H5Fopen(file.c_str(), H5F_ACC_RDONLY, fapl.get());
  if (id < 0) io_error(file, "cannot open the file");
  return Node(file, "/", Id(id, H5Fclose));
}

// /meta's format and format_version say what the file is; anything else is refused before a
// single dataset is read.
Node open_meta(const Node& root, const char* format) {
  if (!has_child(root, "meta"))
    throw Error(ErrorCode::io, fmt::format("{}: not a {} file (no /meta group)", root.file(), format));
  Node meta = open_group(root, "meta");
  if (H5Aexists(meta.id(), "format") <= 0)
    throw Error(ErrorCode::io,
                fmt::format("{}: not a {} file (/meta has no format attribute)", root.file(), format));
  const std::string found = read_string_attribute(meta, "format");
  if (found != format)
    throw Error(ErrorCode::io,
                fmt::format("{}: not a {} file (/meta format is '{}')", root.file(), format, found));
  const int version = read_number_attribute<int>(meta, "format_version");
  if (version != kFormatVersion)
    throw Error(ErrorCode::io, fmt::format("{}: {} format_version {} is not supported (this build reads {})",
                                           root.file(), format, version, kFormatVersion));
  return meta;
}

// Deletes the files it holds unless the write completed and released it.
class RemoveOnFailure {
 public:
  RemoveOnFailure() = default;
  RemoveOnFailure(const RemoveOnFailure&) = delete;
  RemoveOnFailure& operator=(const RemoveOnFailure&) = delete;
  ~RemoveOnFailure() {
    for (const fs::path& p : paths_) {
      std::error_code ec;
      fs::remove(p, ec);
    }
  }
  void add(fs::path p) { paths_.push_back(std::move(p)); }
  void release() noexcept { paths_.clear(); }

 private:
  std::vector<fs::path> paths_;
};

std::string temporary_name(const std::string& path) { return path + ".tmp"; }

void move_into_place(const std::string& from, const std::string& to, const std::string& file) {
  std::error_code ec;
  fs::rename(from, to, ec);
  if (ec)
    throw Error(ErrorCode::io, fmt::format("{}: cannot rename {} to {}: {}", file, from, to, ec.message()));
}

// ---- Shared values -------------------------------------------------------------------------

void put_provenance(const Node& meta, const char* format) {
  put_attribute(meta, "format", std::string(format));
  put_attribute(meta, "format_version", std::int32_t{kFormatVersion});
  put_attribute(meta, "engine_version", std::string(engine_version()));
  put_attribute(meta, "git_revision", std::string(git_revision()));
}

std::vector<double> flatten(const std::vector<Vec2>& points) {
  std::vector<double> flat;
  flat.reserve(2 * points.size());
  for (const Vec2& p : points) {
    flat.push_back(p.x());
    flat.push_back(p.y());
  }
  return flat;
}

// XDMF vectors have three components.
std::vector<double> flatten_xyz(const std::vector<Vec2>& points) {
  std::vector<double> flat;
  flat.reserve(3 * points.size());
  for (const Vec2& p : points) {
    flat.push_back(p.x());
    flat.push_back(p.y());
    flat.push_back(0.0);
  }
  return flat;
}

std::vector<double> flatten(const std::vector<Vec3>& points) {
  std::vector<double> flat;
  flat.reserve(3 * points.size());
  for (const Vec3& p : points) flat.insert(flat.end(), {p.x(), p.y(), p.z()});
  return flat;
}

std::vector<Vec2> unflatten(const std::vector<double>& flat) {
  std::vector<Vec2> points(flat.size() / 2);
  for (std::size_t k = 0; k < points.size(); ++k) points[k] = Vec2(flat[2 * k], flat[2 * k + 1]);
  return points;
}

// ---- Packing -------------------------------------------------------------------------------

std::vector<std::uint32_t> packing_offsets(const std::string& file, const Packing& packing) {
  std::vector<std::uint32_t> offsets{0};
  std::uint64_t total = 0;
  for (std::size_t k = 0; k < packing.particles.size(); ++k) {
    const std::size_t count = packing.particles[k].vertices.size();
    if (count < 3) invalid(file, fmt::format("packing particle {} has {} vertices (at least 3)", k, count));
    // Bodies in 3D for all particles or for none; at least a tetrahedron each.
    const PackedParticle& p = packing.particles[k];
    if (p.in_3d() != packing.particles.front().in_3d() || (p.in_3d() && p.solid.corners.size() < 4))
      invalid(file, fmt::format("packing particle {} has {} corners in 3D, particle 0 has {} (all or none, at least 4)",
                                k, p.solid.corners.size(), packing.particles.front().solid.corners.size()));
    total += count;
    if (total > std::numeric_limits<std::uint32_t>::max())
      invalid(file, "packing has more vertices than a uint32 vertex_offset can index");
    offsets.push_back(static_cast<std::uint32_t>(total));
  }
  return offsets;
}

void put_packing_meta(const Node& root, const Packing& p, const std::string& parameters_json) {
  const Node meta = create_group(root, "meta");
  put_provenance(meta, kPackingFormat);
  put_attribute(meta, "parameters", parameters_json);
  put_attribute(meta, "seed", std::uint64_t{p.params.seed});
  put_attribute(meta, "target_porosity", p.params.target_porosity);
  put_attribute(meta, "porosity", p.porosity);
  put_attribute(meta, "surface_height", p.surface_height);
  put_attribute(meta, "porosity_after_deposition", p.porosity_after_deposition);
  put_attribute(meta, "deposition_time", p.deposition_time);
  put_attribute(meta, "vibration_time", p.vibration_time);
  put_attribute(meta, "settle_time", p.settle_time);
  put_attribute(meta, "rest_time", p.rest_time);
  put_attribute(meta, "rest_speed", p.rest_speed);
  put_attribute(meta, "rest_releases", std::uint64_t{p.rest_releases});
  put_attribute(meta, "rest_drift", p.rest_drift);
  put_attribute(meta, "blocks_placed", std::uint64_t{p.blocks_placed});
  put_attribute(meta, "blocks_removed", std::uint64_t{p.blocks_removed});
  put_attribute(meta, "reached_target", std::int32_t{p.reached_target ? 1 : 0});
  put_attribute(meta, "steps", std::uint64_t{p.steps});
  put_attribute(meta, "particle_steps", std::uint64_t{p.particle_steps});
  put_attribute(meta, "particle_count", std::uint64_t{p.particles.size()});
}

void put_packing_particles(const Node& root, const Packing& p, const std::vector<std::uint32_t>& offsets) {
  const Node particles = create_group(root, "particles");
  std::vector<Vec2> vertices, velocity;
  std::vector<double> angular;
  vertices.reserve(offsets.back());
  for (const PackedParticle& particle : p.particles) {
    vertices.insert(vertices.end(), particle.vertices.begin(), particle.vertices.end());
    velocity.push_back(particle.velocity);
    angular.push_back(particle.angular_velocity);
  }
  put_dataset(particles, "vertex_offset", offsets, 0, "1",
              "particle k's vertices are rows vertex_offset[k] to vertex_offset[k+1]-1 of vertices");
  put_dataset(particles, "vertices", flatten(vertices), 2, "m", "outline, world frame, counter-clockwise");
  put_dataset(particles, "velocity", flatten(velocity), 2, "m/s", "centroid velocity");
  put_dataset(particles, "angular_velocity", angular, 0, "rad/s", "counter-clockwise");
  // Only in a packing deposited in 3D (box.layers > 1), so that every other packing file is as
  // before.
  if (!p.particles.empty() && p.particles.front().in_3d()) {
    const Node solid = create_group(particles, "solid");
    std::vector<std::uint32_t> corner_offset{0};
    std::vector<Vec3> corners, velocity3, spin3, base;
    for (const PackedParticle& particle : p.particles) {
      corners.insert(corners.end(), particle.solid.corners.begin(), particle.solid.corners.end());
      corner_offset.push_back(static_cast<std::uint32_t>(corners.size()));
      velocity3.push_back(particle.solid.velocity);
      spin3.push_back(particle.solid.angular_velocity);
      base.push_back(particle.solid.base);
    }
    put_dataset(solid, "vertex_offset", corner_offset, 0, "1",
                "particle k's corners are rows vertex_offset[k] to vertex_offset[k+1]-1 of vertices");
    put_dataset(solid, "vertices", flatten(corners), 3, "m", "corners, world frame (the body is their convex hull)");
    put_dataset(solid, "velocity", flatten(velocity3), 3, "m/s", "centroid velocity");
    put_dataset(solid, "angular_velocity", flatten(spin3), 3, "rad/s", "world frame");
    put_dataset(solid, "base_normal", flatten(base), 3, "1", "unit normal of the base plane, world frame");
  }
}

// Offsets must start at 0, never decrease and end at the number of vertex rows.
void check_offsets(const Node& at, const std::string& name, const std::vector<std::uint32_t>& offsets,
                   std::size_t vertex_rows) {
  const std::string path = at.path_of(name);
  if (offsets.empty() || offsets.front() != 0) at.fail("does not start at 0:", path);
  for (std::size_t k = 1; k < offsets.size(); ++k)
    if (offsets[k] < offsets[k - 1]) at.fail(fmt::format("decreases at entry {}:", k), path);
  if (offsets.back() != vertex_rows)
    at.fail(fmt::format("ends at {} but there are {} vertices:", offsets.back(), vertex_rows), path);
}

void read_packing_meta(const Node& meta, Packing& p) {
  p.porosity = read_number_attribute<double>(meta, "porosity");
  p.surface_height = read_number_attribute<double>(meta, "surface_height");
  p.porosity_after_deposition = read_number_attribute<double>(meta, "porosity_after_deposition");
  p.deposition_time = read_number_attribute<double>(meta, "deposition_time");
  p.vibration_time = read_number_attribute<double>(meta, "vibration_time");
  p.settle_time = read_number_attribute<double>(meta, "settle_time");
  p.rest_time = read_number_attribute<double>(meta, "rest_time");
  p.rest_speed = read_number_attribute<double>(meta, "rest_speed");
  p.rest_releases = read_number_attribute<std::uint64_t>(meta, "rest_releases");
  p.rest_drift = read_number_attribute<double>(meta, "rest_drift");
  p.blocks_placed = read_number_attribute<std::uint64_t>(meta, "blocks_placed");
  p.blocks_removed = read_number_attribute<std::uint64_t>(meta, "blocks_removed");
  p.reached_target = read_number_attribute<std::int32_t>(meta, "reached_target") != 0;
  p.steps = read_number_attribute<std::uint64_t>(meta, "steps");
  p.particle_steps = read_number_attribute<std::uint64_t>(meta, "particle_steps");
}

std::vector<Vec3> unflatten3(const std::vector<double>& flat) {
  std::vector<Vec3> points(flat.size() / 3);
  for (std::size_t k = 0; k < points.size(); ++k) points[k] = Vec3(flat[3 * k], flat[3 * k + 1], flat[3 * k + 2]);
  return points;
}

void read_packing_solids(const Node& particles, Packing& p) {
  const std::size_t n = p.particles.size();
  if (!has_child(particles, "solid"))
    particles.fail(fmt::format("has no group solid, but box.layers is {} (a packing deposited in 3D):", p.params.layers),
                   particles.path_of("solid"));
  const Node group = open_group(particles, "solid");
  const auto offsets = read_dataset<std::uint32_t>(group, "vertex_offset", 0);
  const auto corners = unflatten3(read_dataset<double>(group, "vertices", 3));
  check_offsets(group, "vertex_offset", offsets, corners.size());
  if (offsets.size() != n + 1)
    group.fail(fmt::format("has {} entries for {} particles:", offsets.size(), n), group.path_of("vertex_offset"));
  const char* names[] = {"velocity", "angular_velocity", "base_normal"};
  std::vector<Vec3> columns[3];
  for (int c = 0; c < 3; ++c) {
    columns[c] = unflatten3(read_dataset<double>(group, names[c], 3));
    if (columns[c].size() != n)
      group.fail(fmt::format("has {} rows, not {}:", columns[c].size(), n), group.path_of(names[c]));
  }
  for (std::size_t k = 0; k < n; ++k) {
    if (offsets[k + 1] < offsets[k] + 4)
      group.fail(fmt::format("particle {} has {} corners (at least 4):", k, offsets[k + 1] - offsets[k]),
                 group.path_of("vertex_offset"));
    PackedParticle::Solid& s = p.particles[k].solid;
    s.corners.assign(corners.begin() + offsets[k], corners.begin() + offsets[k + 1]);
    s.velocity = columns[0][k];
    s.angular_velocity = columns[1][k];
    s.base = columns[2][k];
    if (!(std::abs(s.base.norm() - 1.0) < 1e-9))
      group.fail(fmt::format("row {} is not a unit vector:", k), group.path_of("base_normal"));
  }
}

void read_packing_particles(const Node& root, std::uint64_t particle_count, Packing& p) {
  const Node group = open_group(root, "particles");
  const auto offsets = read_dataset<std::uint32_t>(group, "vertex_offset", 0);
  const auto vertices = unflatten(read_dataset<double>(group, "vertices", 2));
  const auto velocity = unflatten(read_dataset<double>(group, "velocity", 2));
  const auto angular = read_dataset<double>(group, "angular_velocity", 0);
  check_offsets(group, "vertex_offset", offsets, vertices.size());
  const std::size_t n = offsets.size() - 1;
  if (n != particle_count)
    group.fail(fmt::format("has {} particles but /meta particle_count is {}:", n, particle_count),
               group.path_of("vertex_offset"));
  if (velocity.size() != n)
    group.fail(fmt::format("has {} rows, not {}:", velocity.size(), n), group.path_of("velocity"));
  if (angular.size() != n)
    group.fail(fmt::format("has {} values, not {}:", angular.size(), n), group.path_of("angular_velocity"));
  p.particles.resize(n);
  for (std::size_t k = 0; k < n; ++k) {
    PackedParticle& particle = p.particles[k];
    particle.vertices.assign(vertices.begin() + offsets[k], vertices.begin() + offsets[k + 1]);
    particle.velocity = velocity[k];
    particle.angular_velocity = angular[k];
  }
  if (p.params.layers > 1 || has_child(group, "solid")) read_packing_solids(group, p);
}

// ---- Run: series and summary ---------------------------------------------------------------

void put_run_meta(const Node& root, const ShearRunResult& r, const RunMeta& m) {
  const Node meta = create_group(root, "meta");
  put_provenance(meta, kRunFormat);
  put_attribute(meta, "parameters", m.parameters_json);
  put_attribute(meta, "fidelity", m.fidelity_json);
  put_attribute(meta, "preset", r.params.fidelity.preset);
  put_attribute(meta, "seed", std::uint64_t{r.params.packing.seed});
  put_attribute(meta, "host", m.host);
  put_attribute(meta, "started", m.started);
  put_attribute(meta, "wall_time", m.wall_time);
  put_attribute(meta, "particle_steps_per_second", m.particle_steps_per_second);
  put_attribute(meta, "threads", std::int32_t{m.threads});
  put_attribute(meta, "resumed_steps", std::uint64_t{m.resumed_steps});
  put_attribute(meta, "resumed_from", m.resumed_from);
}

void put_series(const Node& root, const ShearSeries& series) {
  const Node group = create_group(root, "series");
  for_each_series(series,
                  [&](const char* name, const char* unit, const char* description, const auto& values) {
                    put_dataset(group, name, values, 0, unit, description);
                  });
}

void put_summary(const Node& root, const ShearRunSummary& summary) {
  const Node group = create_group(root, "summary");
  nlohmann::ordered_json units;
  for_each_summary_value(summary, [&](const char* name, const char* unit, const auto& value) {
    using T = std::remove_cvref_t<decltype(value)>;
    if constexpr (std::is_floating_point_v<T>)
      put_attribute(group, name, double{value});
    else
      put_attribute(group, name, std::uint64_t{value});
    units[name] = unit;
  });
  put_attribute(group, "fragment_time_step", summary.fragment_time_step);
  // Attributes cannot carry attributes; the units travel as one JSON object instead.
  put_attribute(group, "units", units.dump());
}

// ---- Run: breakage events ------------------------------------------------------------------

template <class T, class Get>
std::vector<T> column(const std::vector<BreakageEvent<PrismMode>>& events, Get get) {
  std::vector<T> values;
  values.reserve(events.size());
  for (const auto& e : events) values.push_back(static_cast<T>(get(e)));
  return values;
}

template <class Get>
std::vector<double> vector_column(const std::vector<BreakageEvent<PrismMode>>& events, Get get) {
  std::vector<Vec2> points;
  points.reserve(events.size());
  for (const auto& e : events) points.push_back(get(e));
  return flatten(points);
}

void put_breakage(const Node& root, const std::vector<BreakageEvent<PrismMode>>& events) {
  using Event = BreakageEvent<PrismMode>;
  const Node group = create_group(root, "breakage");
  put_attribute(group, "count", std::uint64_t{events.size()});
  put_dataset(group, "time", column<double>(events, [](const Event& e) { return e.time; }), 0, "s",
              "simulated time of the split");
  put_dataset(group, "shear_displacement",
              column<double>(events, [](const Event& e) { return e.shear_displacement; }), 0, "m",
              "δ at the split");
  put_dataset(group, "parent_id", column<std::uint64_t>(events, [](const Event& e) { return e.parent_id; }),
              0, "1", "id of the particle that broke");
  put_dataset(group, "parent_generation",
              column<std::int32_t>(events, [](const Event& e) { return e.parent_generation; }), 0, "1",
              "generation of the parent (0: original block)");
  std::vector<std::uint64_t> fragments;
  for (const Event& e : events) fragments.insert(fragments.end(), {e.fragment_ids[0], e.fragment_ids[1]});
  put_dataset(group, "fragment_ids", fragments, 2, "1",
              "ids of the two fragments; [0] keeps the parent's index");
  put_dataset(group, "plane_point", vector_column(events, [](const Event& e) { return e.plane_point; }), 2,
              "m", "O_i: the load point the failure plane passes through");
  put_dataset(group, "plane_end", vector_column(events, [](const Event& e) { return e.plane_end; }), 2, "m",
              "K_j: the boundary mesh point that ends the plane");
  put_dataset(group, "plane_normal", vector_column(events, [](const Event& e) { return e.plane_normal; }), 2,
              "1", "unit normal of the plane's trace, into fragment [0]");
  put_dataset(group, "shear_stress", column<double>(events, [](const Event& e) { return e.shear_stress; }), 0,
              "Pa", "τ on the plane");
  put_dataset(group, "normal_stress", column<double>(events, [](const Event& e) { return e.normal_stress; }),
              0, "Pa", "σ on the plane, compression positive");
  put_dataset(group, "failure", column<double>(events, [](const Event& e) { return e.failure; }), 0, "Pa",
              "F = |τ| − (c + μ σ)");
  put_dataset(group, "contact_particle",
              column<std::int64_t>(events, [](const Event& e) { return e.contact_particle; }), 0, "1",
              "id of the particle in contact at O_i, or -1");
  put_dataset(group, "contact_boundary",
              column<std::int32_t>(events, [](const Event& e) { return e.contact_boundary; }), 0, "1",
              "index of the boundary in contact at O_i, or -1");
}

// ---- Run: snapshots ------------------------------------------------------------------------

std::string snapshot_name(std::size_t k) { return fmt::format("{:06d}", k); }

// XDMF's mixed topology as one int64 list: each polygon is 3 (the polygon type), its vertex
// count, then its vertex rows. Offsets are already validated.
std::vector<std::int64_t> mixed_polygons(const std::vector<std::uint32_t>& offsets) {
  std::vector<std::int64_t> topology;
  for (std::size_t k = 0; k + 1 < offsets.size(); ++k) {
    topology.push_back(3);
    topology.push_back(offsets[k + 1] - offsets[k]);
    for (std::uint32_t v = offsets[k]; v < offsets[k + 1]; ++v) topology.push_back(v);
  }
  return topology;
}

// Offsets written are never empty: a snapshot without boundaries gets {0}.
std::vector<std::uint32_t> offsets_or_zero(const std::vector<std::uint32_t>& offsets) {
  return offsets.empty() ? std::vector<std::uint32_t>{0} : offsets;
}

std::size_t boundary_count(const ParticleSnapshot& s) {
  return s.boundary_offset.empty() ? 0 : s.boundary_offset.size() - 1;
}

// XDMF's mixed topology of polyhedra: per particle 16 (the polyhedron type), its face count,
// then per face its corner count and corner rows. Offsets are already validated.
std::vector<std::int64_t> mixed_polyhedra(const ParticleSnapshot::Solid& s) {
  std::vector<std::int64_t> topology;
  for (std::size_t k = 0; k + 1 < s.face_offset.size(); ++k) {
    topology.push_back(16);
    topology.push_back(s.face_offset[k + 1] - s.face_offset[k]);
    for (std::uint32_t f = s.face_offset[k]; f < s.face_offset[k + 1]; ++f) {
      topology.push_back(s.loop_offset[f + 1] - s.loop_offset[f]);
      for (std::uint32_t v = s.loop_offset[f]; v < s.loop_offset[f + 1]; ++v) topology.push_back(s.loop[v]);
    }
  }
  return topology;
}

void put_solids(const Node& parent, const ParticleSnapshot::Solid& s) {
  const Node group = create_group(parent, "solid");
  std::vector<double> orientation;
  orientation.reserve(4 * s.orientation.size());
  for (const auto& q : s.orientation) orientation.insert(orientation.end(), q.begin(), q.end());
  put_dataset(group, "position", flatten(s.position), 3, "m", "centroid");
  put_dataset(group, "velocity", flatten(s.velocity), 3, "m/s", "centroid velocity");
  put_dataset(group, "angular_velocity", flatten(s.angular_velocity), 3, "rad/s", "world frame");
  put_dataset(group, "orientation", orientation, 4, "1",
              "unit quaternion (w, x, y, z) turning the body's principal frame into the world frame");
  put_dataset(group, "vertex_offset", s.vertex_offset, 0, "1",
              "particle k's corners are rows vertex_offset[k] to vertex_offset[k+1]-1 of vertices");
  put_dataset(group, "vertices", flatten(s.vertices), 3, "m", "corners, world frame");
  put_dataset(group, "face_offset", s.face_offset, 0, "1",
              "particle k's faces are face_offset[k] to face_offset[k+1]-1");
  put_dataset(group, "loop_offset", s.loop_offset, 0, "1",
              "face f's corners are loop[loop_offset[f]] to loop[loop_offset[f+1]-1]");
  put_dataset(group, "loop", s.loop, 0, "1",
              "rows of vertices, each face counter-clockwise seen from outside");
  put_dataset(group, "xdmf_topology", mixed_polyhedra(s), 0, "1",
              "XDMF mixed topology: per particle 16 (polyhedron), face count, per face its corner count "
              "and corner rows");
}

void put_snapshot(const Node& parent, std::size_t k, const ParticleSnapshot& s) {
  const Node group = create_group(parent, snapshot_name(k));
  put_attribute(group, "shear_displacement", s.shear_displacement);
  put_attribute(group, "time", s.time);
  const std::vector<std::int32_t> generation(s.generation.begin(), s.generation.end());
  const auto offsets = offsets_or_zero(s.vertex_offset);
  const auto boundary_offsets = offsets_or_zero(s.boundary_offset);
  put_dataset(group, "id", s.id, 0, "1", "particle id (unique, never reused)");
  put_dataset(group, "generation", generation, 0, "1",
              "0 for an original block, parent's + 1 for a fragment");
  put_dataset(group, "position", flatten(s.position), 2, "m", "centroid");
  put_dataset(group, "velocity", flatten(s.velocity), 2, "m/s", "centroid velocity");
  put_dataset(group, "angular_velocity", s.angular_velocity, 0, "rad/s", "counter-clockwise");
  put_dataset(group, "mean_stress", s.mean_stress, 0, "Pa",
              "p = −trace(σ̄)/2, Love–Weber over the contacts, compression positive");
  put_dataset(group, "vertex_offset", offsets, 0, "1",
              "particle k's vertices are rows vertex_offset[k] to vertex_offset[k+1]-1 of vertices");
  put_dataset(group, "vertices", flatten(s.vertices), 2, "m",
              "particle outlines, world frame, counter-clockwise");
  put_dataset(
      group, "boundary_offset", boundary_offsets, 0, "1",
      "boundary b's vertices are rows boundary_offset[b] to boundary_offset[b+1]-1 of boundary_vertices");
  put_dataset(group, "boundary_vertices", flatten(s.boundary_vertices), 2, "m",
              "outlines of walls, flanges and lid");
  put_dataset(group, "velocity3", flatten_xyz(s.velocity), 3, "m/s",
              "velocity with z = 0, for XDMF (its vectors have 3 components)");
  put_dataset(group, "xdmf_topology", mixed_polygons(offsets), 0, "1",
              "XDMF mixed topology: per particle 3 (polygon), vertex count, vertex rows");
  if (boundary_count(s) > 0)
    put_dataset(group, "xdmf_boundary_topology", mixed_polygons(boundary_offsets), 0, "1",
                "XDMF mixed topology of the boundary outlines");
  if (!s.solid.empty()) put_solids(group, s.solid);
}

void put_snapshots(const Node& root, const std::vector<ParticleSnapshot>& snapshots) {
  if (snapshots.empty()) return;
  const Node group = create_group(root, "snapshots");
  put_attribute(group, "count", std::uint64_t{snapshots.size()});
  for (std::size_t k = 0; k < snapshots.size(); ++k) put_snapshot(group, k, snapshots[k]);
}

// ---- Run: validation before anything is written --------------------------------------------

void check_series(const std::string& file, const ShearSeries& series) {
  const std::size_t n = series.shear_displacement.size();
  for_each_series(series, [&](const char* name, const char*, const char*, const auto& values) {
    if (values.size() != n)
      invalid(file,
              fmt::format("series {} has {} samples but shear_displacement has {}", name, values.size(), n));
  });
}

void check_outline_offsets(const std::string& file, const std::string& what,
                           const std::vector<std::uint32_t>& offsets, std::size_t vertices,
                           std::size_t items) {
  if (offsets.empty() && vertices == 0 && items == 0) return;
  if (offsets.size() != items + 1)
    invalid(file, fmt::format("{}: {} offsets for {} outlines (expected {})", what, offsets.size(), items,
                              items + 1));
  if (offsets.front() != 0 || offsets.back() != vertices)
    invalid(file, fmt::format("{}: offsets run from {} to {} but there are {} vertices", what,
                              offsets.front(), offsets.back(), vertices));
  for (std::size_t k = 0; k + 1 < offsets.size(); ++k)
    if (offsets[k + 1] < offsets[k] + 3)
      invalid(file, fmt::format("{}: outline {} has {} vertices (at least 3)", what, k,
                                static_cast<std::int64_t>(offsets[k + 1]) - offsets[k]));
}

// An offset list over `items` items into `total` rows: starts at 0, ends at total, each item at
// least `least` rows.
void check_offsets(const std::string& file, const std::string& what, const std::vector<std::uint32_t>& offsets,
                   std::size_t items, std::size_t total, std::uint32_t least) {
  if (offsets.size() != items + 1 || offsets.front() != 0 || offsets.back() != total)
    invalid(file, fmt::format("{}: {} offsets for {} items of {} rows", what, offsets.size(), items, total));
  for (std::size_t k = 0; k + 1 < offsets.size(); ++k)
    if (offsets[k + 1] < offsets[k] + least)
      invalid(file, fmt::format("{}: item {} has {} rows (at least {})", what, k,
                                static_cast<std::int64_t>(offsets[k + 1]) - offsets[k], least));
}

void check_solids(const std::string& file, const std::string& what, const ParticleSnapshot::Solid& s,
                  std::size_t n) {
  const std::pair<const char*, std::size_t> sizes[] = {{"position", s.position.size()},
                                                       {"velocity", s.velocity.size()},
                                                       {"angular_velocity", s.angular_velocity.size()},
                                                       {"orientation", s.orientation.size()}};
  for (const auto& [name, size] : sizes)
    if (size != n) invalid(file, fmt::format("{}: {} has {} entries for {} particles", what, name, size, n));
  if (s.loop_offset.empty()) invalid(file, fmt::format("{}: loop_offset is empty", what));
  check_offsets(file, what + " vertex_offset", s.vertex_offset, n, s.vertices.size(), 4);
  check_offsets(file, what + " face_offset", s.face_offset, n, s.loop_offset.size() - 1, 4);
  check_offsets(file, what + " loop_offset", s.loop_offset, s.loop_offset.size() - 1, s.loop.size(), 3);
  // Each face's corners belong to its own particle.
  for (std::size_t k = 0; k < n; ++k)
    for (std::uint32_t f = s.face_offset[k]; f < s.face_offset[k + 1]; ++f)
      for (std::uint32_t v = s.loop_offset[f]; v < s.loop_offset[f + 1]; ++v)
        if (s.loop[v] < s.vertex_offset[k] || s.loop[v] >= s.vertex_offset[k + 1])
          invalid(file, fmt::format("{}: face {} of particle {} names corner {} of another particle", what, f, k,
                                    s.loop[v]));
}

void check_snapshot(const std::string& file, std::size_t k, const ParticleSnapshot& s) {
  const std::string what = "snapshot " + snapshot_name(k);
  const std::size_t n = s.id.size();
  const std::pair<const char*, std::size_t> sizes[] = {{"generation", s.generation.size()},
                                                       {"position", s.position.size()},
                                                       {"velocity", s.velocity.size()},
                                                       {"angular_velocity", s.angular_velocity.size()},
                                                       {"mean_stress", s.mean_stress.size()}};
  for (const auto& [name, size] : sizes)
    if (size != n) invalid(file, fmt::format("{}: {} has {} entries but id has {}", what, name, size, n));
  check_outline_offsets(file, what + " particles", s.vertex_offset, s.vertices.size(), n);
  if (s.boundary_offset.empty() && !s.boundary_vertices.empty())
    invalid(file, fmt::format("{}: boundary_vertices without boundary_offset", what));
  check_outline_offsets(file, what + " boundaries", s.boundary_offset, s.boundary_vertices.size(),
                        boundary_count(s));
  if (!s.solid.empty()) check_solids(file, what + " solid", s.solid, n);
}

// ---- XDMF ----------------------------------------------------------------------------------

std::string xml_escape(const std::string& text) {
  std::string out;
  for (const char c : text) {
    switch (c) {
      case '&':
        out += "&amp;";
        break;
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '"':
        out += "&quot;";
        break;
      default:
        out += c;
    }
  }
  return out;
}

// A reference to a dataset of the .h5, by its basename so that the pair can be moved together.
struct HeavyData {
  std::string file;   // the .h5's basename, already escaped
  std::string group;  // "/snapshots/000000"

  std::string item(const std::string& dims, const char* number_type, int precision,
                   const std::string& dataset) const {
    return fmt::format(
        "<DataItem Dimensions=\"{}\" NumberType=\"{}\" Precision=\"{}\" Format=\"HDF\">{}:{}/{}</DataItem>",
        dims, number_type, precision, file, group, dataset);
  }
};

std::string cell_attribute(const HeavyData& h5, const char* name, const char* kind, const std::string& dims,
                           const char* number_type, int precision, const char* dataset) {
  return fmt::format(
      "          <Attribute Name=\"{}\" AttributeType=\"{}\" Center=\"Cell\">\n            {}\n          "
      "</Attribute>\n",
      name, kind, h5.item(dims, number_type, precision, dataset));
}

// A uniform grid of polygon cells: a Mixed topology list (2 entries per cell plus one per
// vertex) and XY vertices.
std::string polygon_grid_head(const HeavyData& h5, const char* name, std::size_t cells, std::size_t vertices,
                              const char* topology, const char* vertex_dataset) {
  return fmt::format(
      "        <Grid Name=\"{}\" GridType=\"Uniform\">\n"
      "          <Topology TopologyType=\"Mixed\" NumberOfElements=\"{}\">\n            {}\n          "
      "</Topology>\n"
      "          <Geometry GeometryType=\"XY\">\n            {}\n          </Geometry>\n",
      name, cells, h5.item(std::to_string(2 * cells + vertices), "Int", 8, topology),
      h5.item(fmt::format("{} 2", vertices), "Float", 8, vertex_dataset));
}

// Polyhedron mode: a uniform grid of polyhedron cells (XDMF 3; VTK's vtkXdmf3Reader, ParaView's
// "Xdmf3 Reader") on XYZ corners.
std::string polyhedron_grid_head(const HeavyData& h5, const ParticleSnapshot::Solid& s) {
  const std::size_t cells = s.position.size();
  const std::size_t entries = 2 * cells + (s.loop_offset.size() - 1) + s.loop.size();
  return fmt::format(
      "        <Grid Name=\"particles\" GridType=\"Uniform\">\n"
      "          <Topology TopologyType=\"Mixed\" NumberOfElements=\"{}\">\n            {}\n          "
      "</Topology>\n"
      "          <Geometry GeometryType=\"XYZ\">\n            {}\n          </Geometry>\n",
      cells, h5.item(std::to_string(entries), "Int", 8, "solid/xdmf_topology"),
      h5.item(fmt::format("{} 3", s.vertices.size()), "Float", 8, "solid/vertices"));
}

std::string particle_grid(const HeavyData& h5, const ParticleSnapshot& s) {
  const std::size_t n = s.id.size();
  const std::string cells = std::to_string(n);
  std::string xml;
  if (s.solid.empty()) {
    xml = polygon_grid_head(h5, "particles", n, s.vertices.size(), "xdmf_topology", "vertices");
    xml += cell_attribute(h5, "velocity", "Vector", cells + " 3", "Float", 8, "velocity3");
    xml += cell_attribute(h5, "angular_velocity", "Scalar", cells, "Float", 8, "angular_velocity");
  } else {
    xml = polyhedron_grid_head(h5, s.solid);
    xml += cell_attribute(h5, "velocity", "Vector", cells + " 3", "Float", 8, "solid/velocity");
    xml += cell_attribute(h5, "angular_velocity", "Vector", cells + " 3", "Float", 8, "solid/angular_velocity");
  }
  xml += cell_attribute(h5, "generation", "Scalar", cells, "Int", 4, "generation");
  xml += cell_attribute(h5, "mean_stress", "Scalar", cells, "Float", 8, "mean_stress");
  // Ids stay far below 2^63, so the uint64 dataset reads exactly as XDMF's signed Int 8.
  xml += cell_attribute(h5, "id", "Scalar", cells, "Int", 8, "id");
  // Grid-centred (field data in VTK): the δ of this state travels with it.
  xml += fmt::format(
      "          <Attribute Name=\"shear_displacement\" AttributeType=\"Scalar\" Center=\"Grid\">\n"
      "            <DataItem Dimensions=\"1\" NumberType=\"Float\" Precision=\"8\" "
      "Format=\"XML\">{}</DataItem>\n"
      "          </Attribute>\n",
      s.shear_displacement);
  xml += "        </Grid>\n";
  return xml;
}

std::string boundary_grid(const HeavyData& h5, const ParticleSnapshot& s) {
  const std::size_t b = boundary_count(s);
  std::string xml = polygon_grid_head(h5, "boundaries", b, s.boundary_vertices.size(),
                                      "xdmf_boundary_topology", "boundary_vertices");
  xml += "        </Grid>\n";
  return xml;
}

// A temporal collection with, per snapshot, a spatial collection of the particles and (when
// recorded) the boundaries, each a grid of polygon cells.
std::string xdmf_document(const std::string& h5_basename, const std::vector<ParticleSnapshot>& snapshots) {
  std::string xml =
      "<?xml version=\"1.0\" encoding=\"utf-8\"?>\n"
      "<Xdmf Version=\"3.0\">\n"
      "  <Domain>\n"
      "    <Grid Name=\"shear_box\" GridType=\"Collection\" CollectionType=\"Temporal\">\n";
  for (std::size_t k = 0; k < snapshots.size(); ++k) {
    const ParticleSnapshot& s = snapshots[k];
    const HeavyData h5{xml_escape(h5_basename), "/snapshots/" + snapshot_name(k)};
    xml +=
        fmt::format("      <Grid Name=\"snapshot_{}\" GridType=\"Collection\" CollectionType=\"Spatial\">\n",
                    snapshot_name(k));
    xml += fmt::format("        <Time Value=\"{}\"/>\n", s.time);
    if (!s.id.empty()) xml += particle_grid(h5, s);
    if (boundary_count(s) > 0) xml += boundary_grid(h5, s);
    xml += "      </Grid>\n";
  }
  xml += "    </Grid>\n  </Domain>\n</Xdmf>\n";
  return xml;
}

void write_text(const std::string& temporary, const std::string& text, const std::string& file) {
  std::ofstream out(temporary, std::ios::binary | std::ios::trunc);
  if (!out) throw Error(ErrorCode::io, fmt::format("{}: cannot create {}", file, temporary));
  out << text;
  out.close();
  if (!out) throw Error(ErrorCode::io, fmt::format("{}: cannot write {}", file, temporary));
}

std::string xdmf_path(const std::string& h5_path) {
  return fs::path(h5_path).replace_extension(".xdmf").string();
}

void write_run_h5(const std::string& temporary, const std::string& file, const ShearRunResult& result,
                  const RunMeta& meta) {
  Node root = create_file(temporary, file);
  put_run_meta(root, result, meta);
  put_series(root, result.series);
  put_breakage(root, result.events);
  put_summary(root, result.summary);
  put_snapshots(root, result.snapshots);
  close_file(root);
}

}  // namespace

// ---- Checkpoints ---------------------------------------------------------------------------

namespace {

constexpr const char* kCheckpointFormat = "rubble-checkpoint";
constexpr int kCheckpointVersion = 1;
constexpr std::size_t kUserBlock = 512;
constexpr std::string_view kDigestTag = "rubble-checkpoint sha256 ";

void refuse(const std::string& file, const std::string& why) {
  throw Error(ErrorCode::invalid_input, fmt::format("{}: checkpoint refused: {}", file, why));
}

// SHA-256 of the bytes after the user block.
std::string digest_after_userblock(const std::string& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) io_error(file, "cannot open to compute its digest");
  in.seekg(static_cast<std::streamoff>(kUserBlock));
  Sha256 sha;
  std::vector<char> buf(1 << 16);
  while (in) {
    in.read(buf.data(), static_cast<std::streamsize>(buf.size()));
    if (in.gcount() > 0) sha.update(buf.data(), static_cast<std::size_t>(in.gcount()));
  }
  return sha.hex_digest();
}

void fsync_path(const std::string& path, bool directory, const std::string& file) {
  const int fd = ::open(path.c_str(), directory ? O_RDONLY | O_DIRECTORY : O_RDONLY);
  if (fd < 0) io_error(file, fmt::format("cannot open {} to flush it", path));
  const int rc = ::fsync(fd);
  ::close(fd);
  if (rc != 0) io_error(file, fmt::format("cannot flush {} to disk", path));
}

void put_state(const Node& root, const StateArchive& a) {
  const Node state = create_group(root, "state");
  for (const auto& [name, r] : a.all_reals()) put_dataset(state, name, r.data, r.width, "", "");
  for (const auto& [name, v] : a.all_ints()) put_dataset(state, name, v, 0, "", "");
  for (const auto& [name, text] : a.all_texts()) put_attribute(state, name, text);
}

herr_t collect_name(hid_t, const char* name, const H5L_info_t*, void* out) {
  static_cast<std::vector<std::string>*>(out)->emplace_back(name);
  return 0;
}
herr_t collect_attribute(hid_t, const char* name, const H5A_info_t*, void* out) {
  static_cast<std::vector<std::string>*>(out)->emplace_back(name);
  return 0;
}

StateArchive read_state(const Node& root) {
  const Node state = open_group(root, "state");
  std::vector<std::string> names, attributes;
  hsize_t at = 0;
  if (H5Literate(state.id(), H5_INDEX_NAME, H5_ITER_INC, &at, collect_name, &names) < 0)
    state.fail("cannot list", "/state");
  at = 0;
  if (H5Aiterate2(state.id(), H5_INDEX_NAME, H5_ITER_INC, &at, collect_attribute, &attributes) < 0)
    state.fail("cannot list the attributes of", "/state");
  StateArchive a;
  for (const std::string& name : names) {
    const std::string path = state.path_of(name);
    Id dataset = open_dataset(state, name);
    Id type = checked(H5Dget_type(dataset.get()), H5Tclose, state, "cannot get the type of dataset", path);
    Id space = checked(H5Dget_space(dataset.get()), H5Sclose, state, "cannot get the dataspace of dataset", path);
    const int rank = H5Sget_simple_extent_ndims(space.get());
    hsize_t dims[2] = {0, 0};
    if (rank < 1 || rank > 2) state.fail(fmt::format("rank {} of dataset", rank), path);
    H5Sget_simple_extent_dims(space.get(), dims, nullptr);
    if (H5Tget_class(type.get()) == H5T_FLOAT && rank == 2) {
      a.put(name, read_dataset<double>(state, name, static_cast<std::size_t>(dims[1])),
            static_cast<std::size_t>(dims[1]));
    } else if (H5Tget_class(type.get()) == H5T_INTEGER && rank == 1) {
      a.put_ints(name, read_dataset<std::int64_t>(state, name, 0));
    } else {
      state.fail("an unexpected type or shape of dataset", path);
    }
  }
  for (const std::string& name : attributes) a.put_text(name, read_string_attribute(state, name));
  return a;
}

CheckpointHeader read_header(const Node& root, const std::string& digest) {
  CheckpointHeader h;
  const Node meta = open_group(root, "meta");
  if (H5Aexists(meta.id(), "format") <= 0 || read_string_attribute(meta, "format") != kCheckpointFormat)
    refuse(root.file(), fmt::format("/meta's format is not '{}'", kCheckpointFormat));
  const int version = read_number_attribute<int>(meta, "checkpoint_version");
  if (version != kCheckpointVersion)
    refuse(root.file(), fmt::format("its layout version is {}, this build reads {}", version, kCheckpointVersion));
  h.meta.engine_version = read_string_attribute(meta, "engine_version");
  h.meta.git_revision = read_string_attribute(meta, "git_revision");
  h.meta.parameters_json = read_string_attribute(meta, "parameters");
  h.meta.host = read_string_attribute(meta, "host");
  h.meta.created = read_string_attribute(meta, "created");
  h.meta.wall_time = read_number_attribute<double>(meta, "wall_time");
  h.meta.digest = digest;
  h.phase = read_string_attribute(meta, "phase");
  h.steps = read_number_attribute<std::uint64_t>(meta, "steps");
  h.time = read_number_attribute<double>(meta, "time");
  h.shear_displacement = read_number_attribute<double>(meta, "shear_displacement");
  h.particles = read_number_attribute<std::uint64_t>(meta, "particles");
  h.breakage_events = read_number_attribute<std::uint64_t>(meta, "breakage_events");
  return h;
}

// The digest check before HDF5 sees a byte: a damaged file is refused as damaged, not as
// whatever HDF5 makes of it.
std::string check_digest(const std::string& path) {
  std::error_code ec;
  if (!fs::exists(path, ec)) throw Error(ErrorCode::io, fmt::format("{}: no such file", path));
  const auto size = fs::file_size(path, ec);
  if (ec || size <= kUserBlock) refuse(path, fmt::format("it is {} bytes long: not a checkpoint, or truncated", size));
  std::string head(kUserBlock, '\0');
  {
    std::ifstream in(path, std::ios::binary);
    in.read(head.data(), static_cast<std::streamsize>(kUserBlock));
    if (!in) io_error(path, "cannot read its first 512 bytes");
  }
  if (head.compare(0, kDigestTag.size(), kDigestTag) != 0)
    refuse(path, "it does not start with a rubble checkpoint header (not a checkpoint, or damaged)");
  const std::string stored = head.substr(kDigestTag.size(), 64);
  // The rest of the user block is a newline and zeros: no byte of the file goes unchecked.
  const std::size_t end = kDigestTag.size() + 64;
  if (head[end] != '\n' || head.find_first_not_of('\0', end + 1) != std::string::npos)
    refuse(path, "its header is damaged (the user block after the digest is not a newline and zeros)");
  const std::string computed = digest_after_userblock(path);
  if (stored != computed)
    refuse(path, fmt::format("its SHA-256 is {} but its header says {}: the file is damaged or truncated", computed,
                             stored));
  return computed;
}

}  // namespace

void write_checkpoint(const std::string& path, const ShearCheckpoint& ck, const CheckpointMeta& meta) {
  silence_hdf5();
  const std::string temporary = temporary_name(path);
  RemoveOnFailure cleanup;
  cleanup.add(temporary);
  {
    Node root = create_file(temporary, path, kUserBlock);
    {
      const Node m = create_group(root, "meta");
      put_attribute(m, "format", std::string(kCheckpointFormat));
      put_attribute(m, "checkpoint_version", std::int32_t{kCheckpointVersion});
      put_attribute(m, "engine_version", std::string(engine_version()));
      put_attribute(m, "git_revision", std::string(git_revision()));
      put_attribute(m, "parameters", to_canonical_json(ck.params));
      put_attribute(m, "phase", ck.phase);
      put_attribute(m, "steps", std::uint64_t{ck.steps});
      put_attribute(m, "time", ck.time);
      put_attribute(m, "shear_displacement", ck.shear_displacement);
      put_attribute(m, "particles", std::uint64_t{ck.particles});
      put_attribute(m, "breakage_events", std::uint64_t{ck.breakage_events});
      put_attribute(m, "host", meta.host);
      put_attribute(m, "created", meta.created);
      put_attribute(m, "wall_time", meta.wall_time);
    }
    put_state(root, ck.state);
    close_file(root);
  }
  {
    std::string head(kUserBlock, '\0');
    const std::string line = std::string(kDigestTag) + digest_after_userblock(temporary) + "\n";
    head.replace(0, line.size(), line);
    std::fstream out(temporary, std::ios::binary | std::ios::in | std::ios::out);
    out.write(head.data(), static_cast<std::streamsize>(head.size()));
    out.close();
    if (!out) io_error(path, fmt::format("cannot write the header of {}", temporary));
  }
  fsync_path(temporary, false, path);
  move_into_place(temporary, path, path);
  cleanup.release();
  const fs::path dir = fs::path(path).parent_path();
  fsync_path(dir.empty() ? std::string(".") : dir.string(), true, path);
}

CheckpointHeader read_checkpoint_header(const std::string& path) {
  silence_hdf5();
  const std::string digest = check_digest(path);
  const Node root = open_file(path);
  return read_header(root, digest);
}

ShearCheckpoint read_checkpoint(const std::string& path, CheckpointMeta* meta) {
  silence_hdf5();
  const std::string digest = check_digest(path);
  const Node root = open_file(path);
  const CheckpointHeader h = read_header(root, digest);
  if (h.meta.engine_version != engine_version() || h.meta.git_revision != git_revision())
    refuse(path, fmt::format("it was written by rubble {} ({}), this is rubble {} ({}); a run continues bit for bit "
                             "only on the engine that began it",
                             h.meta.engine_version, h.meta.git_revision, engine_version(), git_revision()));
  ShearCheckpoint ck;
  try {
    ck.params = shear_run_params_from_json(h.meta.parameters_json);
  } catch (const Error& e) {
    refuse(path, fmt::format("its /meta parameters are not valid run parameters: {}", e.what()));
  }
  ck.phase = h.phase;
  ck.steps = h.steps;
  ck.time = h.time;
  ck.shear_displacement = h.shear_displacement;
  ck.particles = h.particles;
  ck.breakage_events = h.breakage_events;
  ck.state = read_state(root);
  if (meta != nullptr) *meta = h.meta;
  return ck;
}

// ---- Public API ----------------------------------------------------------------------------

void write_packing(const std::string& path, const Packing& packing, const std::string& parameters_json) {
  silence_hdf5();
  const auto offsets = packing_offsets(path, packing);
  const std::string temporary = temporary_name(path);
  RemoveOnFailure cleanup;
  cleanup.add(temporary);
  {
    Node root = create_file(temporary, path);
    put_packing_meta(root, packing, parameters_json);
    put_packing_particles(root, packing, offsets);
    close_file(root);
  }
  move_into_place(temporary, path, path);
  cleanup.release();
}

Packing read_packing(const std::string& path, std::string* parameters_json) {
  silence_hdf5();
  Packing packing;
  const Node root = open_file(path);
  std::uint64_t particle_count = 0;
  {
    const Node meta = open_meta(root, kPackingFormat);
    const std::string json = read_string_attribute(meta, "parameters");
    try {
      packing.params = packing_params_from_json(json);
    } catch (const Error& e) {
      io_error(path, fmt::format("its /meta parameters are not valid packing parameters: {}", e.what()));
    }
    if (parameters_json != nullptr) *parameters_json = json;
    read_packing_meta(meta, packing);
    particle_count = read_number_attribute<std::uint64_t>(meta, "particle_count");
  }
  read_packing_particles(root, particle_count, packing);
  return packing;
}

void write_run(const std::string& path, const ShearRunResult& result, const RunMeta& meta) {
  silence_hdf5();
  check_series(path, result.series);
  for (std::size_t k = 0; k < result.snapshots.size(); ++k) check_snapshot(path, k, result.snapshots[k]);
  const bool with_xdmf = !result.snapshots.empty();
  const std::string xdmf = xdmf_path(path);
  if (with_xdmf && xdmf == path)
    invalid(path, "a run file may not end in .xdmf (the XDMF index goes beside it)");

  const std::string h5_temporary = temporary_name(path);
  const std::string xdmf_temporary = temporary_name(xdmf);
  RemoveOnFailure cleanup;
  cleanup.add(h5_temporary);
  write_run_h5(h5_temporary, path, result, meta);
  if (with_xdmf) {
    cleanup.add(xdmf_temporary);
    write_text(xdmf_temporary, xdmf_document(fs::path(path).filename().string(), result.snapshots), path);
  }
  move_into_place(h5_temporary, path, path);
  // From here the pair is all or nothing: an XDMF that cannot be placed takes the .h5 with it.
  cleanup.add(path);
  if (with_xdmf) {
    move_into_place(xdmf_temporary, xdmf, path);
  } else {
    // An index left from an earlier run of the same name would point into this file's (absent)
    // snapshots.
    std::error_code ec;
    fs::remove(xdmf, ec);
  }
  cleanup.release();
}

StoredRunSummary read_run_summary(const std::string& path) {
  silence_hdf5();
  StoredRunSummary stored;
  const Node root = open_file(path);
  {
    const Node meta = open_meta(root, kRunFormat);
    stored.parameters_json = read_string_attribute(meta, "parameters");
    stored.fidelity_json = read_string_attribute(meta, "fidelity");
    stored.preset = read_string_attribute(meta, "preset");
    stored.engine_version = read_string_attribute(meta, "engine_version");
    stored.git_revision = read_string_attribute(meta, "git_revision");
    stored.wall_time = read_number_attribute<double>(meta, "wall_time");
    stored.particle_steps_per_second = read_number_attribute<double>(meta, "particle_steps_per_second");
  }
  {
    const Node summary = open_group(root, "summary");
    for_each_summary_value(stored.summary, [&](const char* name, const char*, auto& value) {
      using T = std::remove_cvref_t<decltype(value)>;
      if constexpr (std::is_floating_point_v<T>)
        value = read_number_attribute<double>(summary, name);
      else
        value = static_cast<T>(read_number_attribute<std::uint64_t>(summary, name));
    });
    stored.summary.fragment_time_step = read_string_attribute(summary, "fragment_time_step");
  }
  {
    const Node series = open_group(root, "series");
    const Id dataset = open_dataset(series, "shear_displacement");
    stored.samples = static_cast<std::size_t>(dataset_rows(series, "shear_displacement", dataset.get(), 0));
  }
  if (has_child(root, "snapshots")) {
    const Node snapshots = open_group(root, "snapshots");
    stored.snapshots = static_cast<std::size_t>(read_number_attribute<std::uint64_t>(snapshots, "count"));
  }
  return stored;
}

RunSeries read_run_series(const std::string& path) {
  silence_hdf5();
  RunSeries out;
  const Node root = open_file(path);
  { const Node meta = open_meta(root, kRunFormat); }
  {
    const Node series = open_group(root, "series");
    for_each_series(out.series, [&](const char* name, const char*, const char*, auto& values) {
      using T = typename std::remove_cvref_t<decltype(values)>::value_type;
      values = read_dataset<T>(series, name, 0);
      if (values.size() != out.series.shear_displacement.size())
        series.fail(fmt::format("{} samples (shear_displacement has {}) in dataset", values.size(),
                                out.series.shear_displacement.size()),
                    series.path_of(name));
    });
  }
  {
    const Node summary = open_group(root, "summary");
    out.breakage_events_before_shearing = read_number_attribute<std::uint64_t>(summary, "breakage_events_before_shearing");
  }
  return out;
}

std::string utc_timestamp() {
  const std::time_t t = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return buf;
}

std::string host_name() {
  char buf[256] = {};
  if (gethostname(buf, sizeof buf - 1) != 0) return "unknown";
  return buf;
}

}  // namespace rubble
