#pragma once
// HDF5 files of packings and runs, and XDMF beside them for ParaView. The layout is documented
// in docs/hdf5-layout.md and is readable with h5py or MATLAB without this project's code.
//
// Packing file:
//   /meta        attributes: format = "rubble-packing", format_version, engine_version,
//                git_revision, parameters (canonical JSON of PackingParams), seed, porosity, ...
//   /particles/  vertex_offset (uint32, n+1), vertices (double, m x 2, m), velocity (n x 2, m/s),
//                angular_velocity (n, rad/s)
//
// Run file:
//   /meta        attributes: format = "rubble-run", format_version, parameters (canonical JSON of
//                ShearRunParams), fidelity (canonical JSON), preset, seed, engine_version,
//                git_revision, host, wall_time (s), particle_steps_per_second, threads, started,
//                resumed_steps, resumed_from
//   /series/     one dataset per ShearSeries member, each with a `unit` attribute
//   /breakage/   one dataset per BreakageEvent member (columns), each with a `unit` attribute
//   /summary     attributes: the window statistics, counts, work counters
//   /snapshots/NNNNNN/  optional particle states (vertices, offsets, position, velocity,
//                generation, id, mean_stress) with attributes shear_displacement and time; in
//                polyhedron mode also solid/ (3D poses, quaternions, corners and face loops)
// and, when there are snapshots, FILE.xdmf beside FILE.h5 (a temporal collection of polygon
// grids, or polyhedron grids in polyhedron mode, referring to the datasets in the .h5).
//
// Checkpoint file:
//   user block   512 bytes: "rubble-checkpoint sha256 <64 hex digits>\n", zero-padded; the digest
//                is of every byte after the user block (HDF5 ignores user blocks; h5py reads
//                the file as it is)
//   /meta        attributes: format = "rubble-checkpoint", checkpoint_version, engine_version,
//                git_revision, parameters (canonical JSON of ShearRunParams), phase, steps,
//                time, shear_displacement, particles, breakage_events, host, created, wall_time
//   /state/      one dataset per StateArchive column: doubles as rows x width, integers as
//                int64; texts as attributes of /state
//
// Writes go to a temporary name in the same directory and are renamed into place, so a failed
// run leaves no partial file. Errors throw Error(io) naming the file and the object.
#include <cstdint>
#include <string>

#include "rubble/scene_data.hpp"

namespace rubble {

void write_packing(const std::string& path, const Packing& packing, const std::string& parameters_json);
// Reads the particles, the measured values and the parameters the packing was made with
// (packing.params, decoded from /meta's parameters attribute; a file whose parameters do not
// decode is refused as an io error). `parameters_json`, when given, receives that attribute as
// stored (the server compares it with the run's). Bit-exact doubles.
Packing read_packing(const std::string& path, std::string* parameters_json = nullptr);

struct RunMeta {
  std::string parameters_json;      // canonical JSON of ShearRunParams
  std::string fidelity_json;        // canonical JSON of the resolved Fidelity
  std::string host;
  std::string started;              // ISO 8601 UTC
  double wall_time = 0.0;           // s
  double particle_steps_per_second = 0.0;  // of this attempt
  int threads = 1;
  // The resume record: the steps the run began from (0: from the packing) and the SHA-256 of
  // the checkpoint it resumed ("" when none). wall_time counts every attempt.
  std::uint64_t resumed_steps = 0;
  std::string resumed_from;
};
// Provenance for RunMeta: the current UTC time as ISO 8601 ("2026-12-14T05:39:45Z") and this
// machine's host name ("unknown" when it has none).
std::string utc_timestamp();
std::string host_name();

// Writes FILE.h5 and, when the result has snapshots, FILE.xdmf (same stem) beside it.
void write_run(const std::string& path, const ShearRunResult& result, const RunMeta& meta);

// What `rubble-sim summary` prints, read back from a run file.
struct StoredRunSummary {
  std::string parameters_json;
  std::string fidelity_json;
  std::string preset;
  std::string engine_version;
  std::string git_revision;
  double wall_time = 0.0;
  double particle_steps_per_second = 0.0;
  ShearRunSummary summary;
  std::size_t samples = 0;
  std::size_t snapshots = 0;
};
StoredRunSummary read_run_summary(const std::string& path);

// The δ-sampled series of a run file (every dataset of /series, checked for one length) and the
// events before shearing from /summary. The format and version are checked as by every reader
// here: a run file of another layout version is refused (Error(io) naming the file).
struct RunSeries {
  ShearSeries series;
  std::uint64_t breakage_events_before_shearing = 0;
};
RunSeries read_run_series(const std::string& path);

// ---- Checkpoints ---------------------------------------------------------------------------

struct CheckpointMeta {
  std::string host;             // where it was written
  std::string created;          // ISO 8601 UTC
  double wall_time = 0.0;       // s of computing behind this state, over every attempt
  // Read back only.
  std::string engine_version;
  std::string git_revision;
  std::string parameters_json;  // as stored (canonical JSON of the run's ShearRunParams)
  std::string digest;           // SHA-256 (hex) of the file after its user block
};

// Written to a temporary name beside `path`, flushed to disk (fsync) and renamed into place:
// `path` holds either the previous checkpoint or the new one, complete, never a part.
void write_checkpoint(const std::string& path, const ShearCheckpoint& checkpoint, const CheckpointMeta& meta);

// What a checkpoint is, after the checks every reader makes: the digest (a damaged or truncated
// file), the format and its version. Error(invalid input) naming the file and why; a missing
// file is Error(io). The state is not decoded (what the server runs on an upload).
struct CheckpointHeader {
  CheckpointMeta meta;
  std::string phase;
  std::uint64_t steps = 0;
  double time = 0.0;
  double shear_displacement = 0.0;
  std::uint64_t particles = 0;
  std::uint64_t breakage_events = 0;
};
CheckpointHeader read_checkpoint_header(const std::string& path);

// The header's checks, then that this engine wrote it (engine_version and git_revision equal
// this build's: another engine would not continue bit for bit), then the parameters and the
// state. Every refusal is Error(invalid input) with the reason.
ShearCheckpoint read_checkpoint(const std::string& path, CheckpointMeta* meta = nullptr);

}  // namespace rubble
