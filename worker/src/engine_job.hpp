#pragma once
// The engine side of one leased job, without any networking: parameters in, an HDF5 file in
// the work directory and the RunResult that describes it out. Throws rubble::Error like the
// engine does (cancelled when the progress callback asked to stop).
#include <string>

#include "rubble/h5io.hpp"
#include "rubble/shear_box.hpp"
#include "rubble/v1/rubble.pb.h"

namespace rubble::worker {

struct JobOutput {
  std::string artifact_path;  // the HDF5 file written
  v1::RunResult result;       // everything but artifact_size, artifact_sha256 and worker
};

// A packing job: `parameters_json` is the canonical JSON of PackingParams.
JobOutput run_packing_job(const std::string& parameters_json, int threads, const std::string& output_path,
                          const ProgressCallback& progress);

// A shear job: `parameters_json` is the canonical JSON of ShearRunParams; it starts from the
// packing file `packing_path` (already downloaded and verified) or, when `resume` is set, goes on
// from that checkpoint (read and checked: rubble/h5io.hpp read_checkpoint). `control` carries
// the progress callback and the checkpoints.
struct ShearJob {
  std::string parameters_json;
  std::string packing_path;
  const ShearCheckpoint* resume = nullptr;
  CheckpointMeta resume_meta;  // of `resume`: the wall time before, its digest
  int threads = 1;
  std::string output_path;
  ShearRunControl control;
};
JobOutput run_shear_job(const ShearJob& job);

// The worker's record of "where": the host name (not the worker's name, which has the pid).

}  // namespace rubble::worker
