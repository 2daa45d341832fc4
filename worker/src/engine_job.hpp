#pragma once
// The engine side of one leased job, without any networking: parameters in, an HDF5 file in
// the work directory and the RunResult that describes it out. Throws rubble::Error like the
// engine does (cancelled when the progress callback asked to stop).
#include <string>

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

// A shear job: `parameters_json` is the canonical JSON of ShearRunParams, `packing_path` the
// packing file it starts from (already downloaded and verified).
JobOutput run_shear_job(const std::string& parameters_json, const std::string& packing_path, int threads,
                        const std::string& output_path, const ProgressCallback& progress);

// The worker's record of "where": the host name (not the worker's name, which has the pid).

}  // namespace rubble::worker
