"""GetAnalysis on a finished campaign whose fake results follow τ̄_R = c_R + P tan φ_R exactly
(c_R = 1000 Pa, φ_R = 30°; τ_Rᵐ = 1.25 τ̄_R) and, for the strength set, y(c) = a − (a − b) e^(−c/c0)
with b = a / 2, c0 = 5e5 Pa: the fits recover them; groups that cannot be fitted are skipped.
The box-length study: fake results with c_R(x) = A − (A − B) e^(−k x) and φ_R(x) linear in x = L / w;
the fits over the box lengths recover them, and appear only with enough box lengths."""
import json
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import harness  # noqa: E402  (tests/harness.py)
import svc  # noqa: E402
from svc import FakeWorker, new_server, submit  # noqa: E402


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
    broken = by_name["strength/c100000"]
    assert broken.breakage_events.mean == svc.BREAKAGE_BEFORE + svc.BREAKAGE_DURING
    for stat, value in ((broken.breakage_events_before_shearing, svc.BREAKAGE_BEFORE),
                        (broken.breakage_events_during_shearing, svc.BREAKAGE_DURING)):
        assert stat.n == 2 and stat.mean == value and stat.sd == 0, stat
    intact = by_name["strength/cinf"]
    assert intact.breakage_events_before_shearing.n == 2 and intact.breakage_events_before_shearing.mean == 0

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


# The box-length fake results: c_R(x) = A − (A − B) e^(−k x) and φ_R(x) = φ0 + s x (degrees), x = L / w.
BOX_A, BOX_B, BOX_K = 3000.0, 1000.0, 0.04
BOX_PHI0, BOX_PHI_SLOPE = 25.0, 0.1
LARGE_WIDTH = 0.06  # m, the large blocks' w


def box_length_result(job, data):
    r = svc.fake_result(job, data)
    if job.kind != svc.pb.JOB_KIND_SHEAR:
        return r
    params = json.loads(job.parameters_json)
    L = params["packing"]["box_length"]
    x = L / params["packing"]["block"]["width"]
    c_r = BOX_A - (BOX_A - BOX_B) * math.exp(-BOX_K * x)
    tau = c_r + params["confining_pressure"] * math.tan(math.radians(BOX_PHI0 + BOX_PHI_SLOPE * x))
    r.window.mean_shear_resistance = tau
    r.window.max_shear_strength = svc.MAX_FACTOR * tau
    return r


def line_fit(x, y):
    """Closed-form least squares y = intercept + slope x."""
    n = len(x)
    xm, ym = sum(x) / n, sum(y) / n
    sxx = sum((a - xm) ** 2 for a in x)
    slope = sum((a - xm) * (b - ym) for a, b in zip(x, y)) / sxx
    return ym - slope * xm, slope


def test_box_length_fit(tmp, servers):
    pb = svc.pb
    s = new_server(tmp, servers)
    spec = pb.CampaignSpec(name="box-length", packing_seeds=[1, 2])
    # Families told apart by their cohesion, not by their set: the first family's L = 0.6 m
    # configurations are in a set of their own ("ref", as the box-length set of
    # docs/model.md, "Campaign" takes its L = 0.6 m points from the strength and confinement sets)
    # and still join its fit.
    sets = {"box+ref": (0.6, 1.2, 1.8, 2.4, 3.0), "few": (0.6, 1.2, 1.8), "two": (0.6, 1.2), "one": (0.6,)}
    cohesion = {"box+ref": 100e3, "few": 200e3, "two": 300e3, "one": 400e3}
    placed = []
    for family, lengths in sets.items():
        for L in lengths:
            group = "ref" if family == "box+ref" and L == 0.6 else family.split("+")[0]
            placed.append((group, family, L))
    placed.sort(key=lambda e: e[0] == "ref")  # the "ref" set comes last in the campaign
    for group, family, L in placed:
        for P in (5000.0, 10000.0):
            svc.configuration(spec, f"{group}/L{L:g}/P{P:g}", group=group, pressure=P, box__length=L,
                              cohesion=cohesion[family])
    # Lengths at a single pressure: no Mohr-Coulomb fit, so no box-length points either.
    for L in (0.6, 1.2, 1.8):
        svc.configuration(spec, f"onep/L{L:g}", group="onep", pressure=5000.0, box__length=L, cohesion=500e3)
    c = submit(s, spec).campaign
    w = FakeWorker(s)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        l = w.lease()
        if not l.granted:
            break
        if l.job.kind == pb.JOB_KIND_SHEAR:
            w.download_packing(l)
        data = svc.artifact_for(l.job)
        assert w.complete(l, data=data, result=box_length_result(l.job, data)).accepted
    assert svc.get_campaign(s, c.id).state == pb.CAMPAIGN_STATE_DONE

    a = s.campaigns.GetAnalysis(pb.GetAnalysisRequest(id=c.id), metadata=s.client_md())
    for f in a.box_length_effect:
        print(f"  BL {f.key} [{f.quantity}]: n={f.points} x={list(f.x)} cohesion_fit={f.HasField('cohesion_fit')} "
              f"friction_fit={f.HasField('friction_fit')}")
    fits = {(f.key.split(":")[0], f.quantity): f for f in a.box_length_effect}
    assert sorted(fits) == sorted((g, q) for g in ("box+ref", "few", "two")
                                  for q in ("mean_shear_resistance", "max_shear_strength")), sorted(fits)
    # Every Mohr-Coulomb fit names its configurations; each box-length point is one of them.
    mc = {(f.key, f.quantity): f for f in a.mohr_coulomb}
    for f in a.mohr_coulomb:
        assert len(f.configurations) == 2 and f.points == 4, f
    for (group, qn), f in fits.items():
        lengths = sets[group]
        factor = svc.MAX_FACTOR if qn == "max_shear_strength" else 1.0
        assert f.points == len(lengths) and list(f.box_length) == list(lengths), f
        assert "box.length" not in f.key and "loading.pressure" not in f.key, f.key
        assert abs(f.block_width - LARGE_WIDTH) < 1e-15
        x = [L / LARGE_WIDTH for L in lengths]
        assert all(abs(u - v) < 1e-12 for u, v in zip(f.x, x)), (list(f.x), x)
        for k, xi in enumerate(x):
            m = mc[(f.mohr_coulomb_key[k], qn)]
            assert m.cohesion == f.cohesion[k] and m.friction_angle == f.friction_angle[k], (m, f)
            assert m.cohesion_se == f.cohesion_se[k] and m.friction_angle_se == f.friction_angle_se[k]
            assert f"{lengths[k]:g}" in ",".join(m.configurations), (m.configurations, lengths[k])
            c_r = factor * (BOX_A - (BOX_A - BOX_B) * math.exp(-BOX_K * xi))
            assert abs(f.cohesion[k] - c_r) < 1e-6 * c_r, (f.cohesion[k], c_r)
        # φ_R(x): a line with >= 3 lengths, equal to a closed-form fit of the reported points.
        assert f.HasField("friction_fit") == (len(lengths) >= 3), f
        if f.HasField("friction_fit"):
            intercept, slope = line_fit(list(f.x), list(f.friction_angle))
            ff = f.friction_fit
            assert abs(ff.intercept - intercept) < 1e-9 * abs(intercept) and abs(ff.slope - slope) < 1e-9 * abs(slope), ff
            if qn == "mean_shear_resistance":  # exactly linear in x: recovered, with R² = 1
                assert abs(ff.intercept - BOX_PHI0) < 1e-7 and abs(ff.slope - BOX_PHI_SLOPE) < 1e-9, ff
                assert ff.r_squared > 1 - 1e-12 and ff.slope_se < 1e-9, ff
            else:
                assert 0.9 < ff.r_squared < 1 and ff.slope_se > 0, ff
        # c_R(x): the exponential with >= 4 lengths recovers A, B, k (scaled for τ_Rᵐ).
        assert f.HasField("cohesion_fit") == (len(lengths) >= 4), f
        if f.HasField("cohesion_fit"):
            cf = f.cohesion_fit
            assert cf.converged, cf
            assert abs(cf.a - factor * BOX_A) < 1e-6 * BOX_A and abs(cf.b - factor * BOX_B) < 1e-6 * BOX_A, cf
            assert abs(cf.k - BOX_K) < 1e-6 * BOX_K and cf.residual_sd < 1e-6 * BOX_A, cf


if __name__ == "__main__":
    harness.main(svc.flags, setup=svc.setup, fixture=svc.fixture)
