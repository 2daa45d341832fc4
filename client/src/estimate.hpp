#pragma once
// The cost model on the client side (estimate.cpp): the calibration it prices with, and the
// cost of a stored run.
#include <string>

#include "rubble/cost_model.hpp"
#include "rubble/v1/rubble.pb.h"

namespace rubble::client {

// The calibration at `path`; without one, cost-calibration.json beside this executable (written
// by rubble-sim calibrate), else the development machine's, built in.
CostCalibration load_calibration(const std::string& path);
// "FILE, measured on HOST at TIME (rubble VERSION)".
std::string describe(const CostCalibration& c);
// Predicted core-seconds of a run (shear run or packing) from its stored parameters.
double run_cost_seconds(const v1::Run& run, const CostCalibration& c);
// The share of a run still to do: 1 unless it is running and shearing (1 − δ/δ_max).
double remaining_fraction(const v1::Run& run);

}  // namespace rubble::client
