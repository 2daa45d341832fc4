#pragma once
// GetAnalysis: per-configuration statistics over packings and the campaign's fits, computed from
// the stored run summaries (no HDF5 is read).
#include <vector>

#include "rubble/v1/rubble.pb.h"
#include "store.hpp"

namespace rubble::service {

// Configurations in campaign order. Fit groups:
//   Mohr-Coulomb:     configurations of one group whose parameters differ only in loading.pressure;
//                     every succeeded run is a point (P, τ); needs >= 3 points, >= 2 pressures.
//   strength effect:  configurations of one group whose parameters differ only in breakage.cohesion;
//                     a = mean over the runs with c = inf, points = runs with finite c > 0;
//                     needs a finite, non-zero a and >= 3 points with >= 2 cohesions.
// Groups where a fit is impossible are left out. Keys name the group and the parameters that
// vary across the campaign ("strength: particles.size=large, box.length=0.6").
v1::CampaignAnalysis analyse(const std::string& campaign_id, const std::vector<AnalysisConfiguration>& configurations);

}  // namespace rubble::service
