"""GetAnalysis on a finished campaign whose fake results follow τ̄_R = c_R + P tan φ_R exactly
(c_R = 1000 Pa, φ_R = 30°; τ_Rᵐ = 1.25 τ̄_R) and, for the strength set, y(c) = a − (a − b) e^(−c/c0)
with b = a / 2, c0 = 5e5 Pa: the fits recover them; groups that cannot be fitted are skipped."""
import math
import sys

import svc
from svc import FakeWorker, new_server, submit


def test_fits_recover_parameters(tmp, servers):
    pb, grpc = svc.pb, svc.grpc
    s = new_server(tmp, servers)
    spec = pb.CampaignSpec(name="analysis", packing_seeds=[1, 2])
    # Mohr-Coulomb sets: two pressures x two seeds (4 points) for two box sizes, three for one.
    for size in ("large", "small"):
        for P in (2000.0, 8000.0):
            svc.configuration(spec, f"mc/{size}/P{P:g}", group="mohr", size=size, pressure=P)
    for P in (3000.0, 6000.0, 9000.0):
        svc.configuration(spec, f"mc/long/P{P:g}", group="mohr", pressure=P, box__length=1.2)
    # Strength set at one pressure.
    P0 = 5750.0
    for c in (math.inf, 1e5, 3e5, 1e6, 3e6):
        svc.configuration(spec, f"strength/c{c:g}", group="strength", pressure=P0, cohesion=c)
    # A lone configuration: nothing to fit.
    svc.configuration(spec, "lone", group="other", pressure=4000.0, size="small")
    c = submit(s, spec).campaign
    # Analysis of an unfinished campaign: summaries with n = 0, no fits, no error.
    a0 = s.campaigns.GetAnalysis(pb.GetAnalysisRequest(id=c.id), metadata=s.client_md())
    assert len(a0.configurations) == 13 and not a0.mohr_coulomb and not a0.strength_effect
    assert all(x.succeeded == 0 and x.mean_shear_resistance.n == 0 for x in a0.configurations)
    FakeWorker(s).drain(timeout=60)
    assert svc.get_campaign(s, c.id).state == pb.CAMPAIGN_STATE_DONE

    a = s.campaigns.GetAnalysis(pb.GetAnalysisRequest(id=c.id), metadata=s.client_md())
    assert a.campaign_id == c.id and len(a.configurations) == 13
    tan = math.tan(math.radians(svc.PHI_DEG))
    by_name = {x.configuration: x for x in a.configurations}
    x = by_name["mc/large/P2000"]
    assert x.group == "mohr" and x.size == "large" and x.pressure == 2000.0 and math.isinf(x.cohesion)
    assert x.succeeded == 2 and x.mean_shear_resistance.n == 2 and x.mean_shear_resistance.sd == 0
    assert abs(x.mean_shear_resistance.mean - (svc.C_R + 2000 * tan)) < 1e-9
    assert abs(x.max_shear_strength.mean - svc.MAX_FACTOR * (svc.C_R + 2000 * tan)) < 1e-9
    assert x.box_length == 0.6 and by_name["mc/long/P3000"].box_length == 1.2
    assert by_name["strength/c100000"].breakage_events.mean == 7

    mc = {(f.key, f.quantity): f for f in a.mohr_coulomb}
    for f in a.mohr_coulomb:
        print(f"  MC {f.key} [{f.quantity}]: n={f.points} c={f.cohesion:.3f} Pa phi={f.friction_angle:.6f} "
              f"deg R2={f.r_squared:.6f}")
    for f in a.strength_effect:
        print(f"  SE {f.key} [{f.quantity}]: n={f.points} a={f.a:.2f} b={f.b:.3f} c0={f.c0:.1f} converged={f.converged}")
    mohr = [f for f in a.mohr_coulomb if f.key.startswith("mohr")]
    assert len(mohr) == 6 and len(a.mohr_coulomb) == 6, list(mc)  # 3 sets x 2 quantities; strength/lone skipped
    for f in mohr:
        factor = svc.MAX_FACTOR if f.quantity == "max_shear_strength" else 1.0
        assert f.points in (4, 6), f
        assert abs(f.cohesion - factor * svc.C_R) < 1e-6 * factor * svc.C_R, f
        assert abs(f.friction_angle - math.degrees(math.atan(factor * tan))) < 1e-7, f
        assert f.r_squared > 0.999999 and f.cohesion_se < 1e-6 and f.friction_angle_se < 1e-9
    keys = sorted({f.key for f in mohr})
    assert any("particles.size=small" in k for k in keys) and any("box.length=1.2" in k for k in keys), keys

    se = [f for f in a.strength_effect]
    assert len(se) == 2, [f.key for f in se]
    a_exact = svc.C_R + P0 * tan
    for f in se:
        factor = svc.MAX_FACTOR if f.quantity == "max_shear_strength" else 1.0
        assert f.key.startswith("strength") and f.points == 8 and f.converged, f
        assert abs(f.a - factor * a_exact) < 1e-9 * a_exact
        assert abs(f.b - factor * svc.STRENGTH_B_FRACTION * a_exact) < 1e-6 * a_exact, f
        assert abs(f.c0 - svc.STRENGTH_C0) < 1e-6 * svc.STRENGTH_C0, f
        assert len(f.cohesion) == 8 and len(f.normalised) == 8
        for cc, y in zip(f.cohesion, f.normalised):
            expect = 1 - (1 - svc.STRENGTH_B_FRACTION) * math.exp(-cc / svc.STRENGTH_C0)
            assert abs(y - expect) < 1e-12, (cc, y, expect)
    svc.expect_error(grpc.StatusCode.NOT_FOUND, s.campaigns.GetAnalysis, pb.GetAnalysisRequest(id="nope"))


if __name__ == "__main__":
    svc.parse_args()
    sys.exit(svc.run_tests(globals()))
