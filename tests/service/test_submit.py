"""Submission: runs and shared packings, idempotent resubmission, validation (nothing stored on
error, the server keeps serving), limits, listing and pagination."""
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import harness  # noqa: E402  (tests/harness.py)
import svc  # noqa: E402
from svc import expect_error, new_server, submit  # noqa: E402


def test_small_campaign_and_resubmission(tmp, servers):
    pb = svc.pb
    s = new_server(tmp, servers)
    spec = svc.small_spec("two-by-two", configs=2, seeds=(1, 2))
    r = submit(s, spec)
    assert r.created and r.new_runs == 6, r
    c = r.campaign
    assert c.state == pb.CAMPAIGN_STATE_ACTIVE
    assert (c.configuration_count, c.packing_seed_count) == (2, 2)
    # Both configurations share box and block size: one packing per seed.
    assert (c.shear_runs.total, c.shear_runs.waiting) == (4, 4), c.shear_runs
    assert (c.packings.total, c.packings.queued) == (2, 2), c.packings
    runs = svc.all_runs(s, c.id)
    shear = [x for x in runs if x.kind == pb.JOB_KIND_SHEAR]
    packs = [x for x in runs if x.kind == pb.JOB_KIND_PACKING]
    assert len(shear) == 4 and len(packs) == 2
    assert {x.packing_id for x in shear} == {x.id for x in packs}
    for x in shear:
        assert x.state == pb.RUN_STATE_WAITING and x.campaign_id == c.id and x.group == "g"
        assert x.configuration in ("two-by-two/c0", "two-by-two/c1")
        assert len(x.id) == 32 and x.parameters_json.startswith("{")
        assert x.max_attempts == 3 and x.attempts == 0
    assert {x.packing_seed for x in shear} == {1, 2}

    again = submit(s, spec)
    assert not again.created and again.new_runs == 0 and again.campaign.id == c.id, again
    assert sorted(x.id for x in svc.all_runs(s, c.id)) == sorted(x.id for x in runs)

    # A second campaign sharing a configuration reuses its runs and packings.
    spec2 = svc.small_spec("two-by-two", configs=3, seeds=(1, 2))
    spec2.name = "three-by-two"
    r2 = submit(s, spec2)
    assert r2.created and r2.new_runs == 2, r2  # only c2's two shear runs are new
    assert r2.campaign.shear_runs.total == 6 and r2.campaign.packings.total == 2
    # Identity is the parameters, not the campaign: the same run ids.
    ids2 = {x.id for x in svc.all_runs(s, r2.campaign.id)}
    assert {x.id for x in runs} <= ids2
    lc = s.campaigns.ListCampaigns(pb.ListCampaignsRequest(), metadata=s.client_md())
    assert [x.id for x in lc.campaigns] == [r2.campaign.id, c.id]  # newest first
    assert svc.get_campaign(s, c.id).name == "two-by-two"
    expect_error(svc.grpc.StatusCode.NOT_FOUND, svc.get_campaign, s, "0" * 32)
    expect_error(svc.grpc.StatusCode.NOT_FOUND, svc.get_run, s, "f" * 32)


def bad_specs():
    """(what, spec, expected pieces of the message)."""
    pb = svc.pb
    out = []

    def one(what, mutate, *pieces, configs=1):
        spec = svc.small_spec("bad", configs=configs, seeds=(1,))
        mutate(spec)
        out.append((what, spec, pieces))

    one("size huge", lambda s: setattr(s.configurations[0].parameters.particles, "size", "huge"),
        "bad/c0", "particles.size", "huge")
    one("negative pressure", lambda s: setattr(s.configurations[0].parameters.loading, "pressure", -5.0),
        "bad/c0", "loading.pressure", "-5", "Pa")
    one("NaN pressure", lambda s: setattr(s.configurations[0].parameters.loading, "pressure", math.nan),
        "bad/c0", "loading.pressure", "nan")
    one("porosity 1.5", lambda s: setattr(s.configurations[0].parameters.packing, "porosity", 1.5),
        "bad/c0", "packing.porosity", "1.5")
    one("infinite box", lambda s: setattr(s.configurations[0].parameters.box, "length", math.inf),
        "bad/c0", "box.length")
    one("unknown preset", lambda s: setattr(s.configurations[0].parameters.fidelity, "preset", "ultra"),
        "bad/c0", "ultra")
    one("no seeds", lambda s: s.ClearField("packing_seeds"), "packing_seeds", "empty")
    one("seed 2^63", lambda s: s.packing_seeds.append(2 ** 63), "packing_seeds[1]", "9223372036854775808")
    one("repeated seed", lambda s: s.packing_seeds.extend([1]), "packing_seeds[1] = 1", "repeats")
    one("too many seeds", lambda s: s.packing_seeds.extend(range(2, 102)), "packing_seeds", "101", "100")
    one("duplicate names", lambda s: setattr(s.configurations[1], "name", "bad/c0"), "bad/c0", "unique", configs=2)
    one("empty name", lambda s: setattr(s, "name", ""), "spec.name", "empty")
    one("long name", lambda s: setattr(s, "name", "x" * 201), "spec.name", "201", "200")
    one("empty configuration name", lambda s: setattr(s.configurations[0], "name", ""), "configurations[0].name")
    one("no configurations", lambda s: s.ClearField("configurations"), "spec.configurations", "empty")
    one("max_attempts 25", lambda s: setattr(s, "max_attempts", 25), "max_attempts = 25", "[1, 20]")
    one("max_attempts -1", lambda s: setattr(s, "max_attempts", -1), "max_attempts = -1")
    one("priority 5000", lambda s: setattr(s, "priority", 5000), "priority = 5000", "[-1000, 1000]")
    one("bad second configuration", lambda s: setattr(s.configurations[1].parameters.loading, "pressure", -1.0),
        "bad/c1", "loading.pressure", configs=2)

    big = pb.CampaignSpec(name="huge", packing_seeds=[1])
    for i in range(20000):
        big.configurations.add(name=f"c{i}").parameters.fidelity.preset = "smoke"
    out.append(("20000 configurations", big, ("spec.configurations", "20000", "10000")))
    return out


def test_validation_stores_nothing(tmp, servers):
    pb, grpc = svc.pb, svc.grpc
    s = new_server(tmp, servers)
    for what, spec, pieces in bad_specs():
        details = expect_error(grpc.StatusCode.INVALID_ARGUMENT, submit, s, spec, contains=pieces)
        print(f"  {what}: {details}")
    lc = s.campaigns.ListCampaigns(pb.ListCampaignsRequest(), metadata=s.client_md())
    assert len(lc.campaigns) == 0, lc
    assert svc.all_runs(s) == []
    # Too many runs (configurations x seeds above 100000): RESOURCE_EXHAUSTED.
    spec = pb.CampaignSpec(name="wide", packing_seeds=list(range(1, 101)))
    for i in range(1001):
        spec.configurations.add(name=f"c{i}").parameters.fidelity.preset = "smoke"
    expect_error(grpc.StatusCode.RESOURCE_EXHAUSTED, submit, s, spec, contains=("100100", "100000"))
    # Requests bigger than the receive limit (16 MiB): RESOURCE_EXHAUSTED by gRPC itself.
    spec = pb.CampaignSpec(name="x" * (17 << 20), packing_seeds=[1])
    expect_error(grpc.StatusCode.RESOURCE_EXHAUSTED, submit, s, spec)
    assert s.health() == "SERVING"
    assert s.proc.poll() is None
    # Fields the server does not know, at the top and deep in a configuration's parameters:
    # refused (they would otherwise be dropped silently), nothing stored.
    raw = s.channel.unary_unary("/rubble.v1.CampaignService/SubmitCampaign", request_serializer=lambda x: x,
                                response_deserializer=pb.SubmitCampaignResponse.FromString)
    field99 = bytes([0x98, 0x06, 0x01])  # field 99, varint 1
    top = pb.SubmitCampaignRequest(spec=svc.small_spec("unknown-top")).SerializeToString() + field99
    loading = pb.LoadingParameters(pressure=5750).SerializeToString() + field99
    params = pb.ShearParameters().SerializeToString() + bytes([0x32, len(loading)]) + loading  # field 6
    config = pb.Configuration(name="c").SerializeToString() + bytes([0x1a, len(params)]) + params  # field 3
    spec = pb.CampaignSpec(name="unknown-deep", packing_seeds=[1]).SerializeToString() + bytes([0x12, len(config)]) + config
    deep = bytes([0x0a, len(spec)]) + spec
    for payload, where in ((top, "the request"), (deep, "spec.configurations[0].parameters.loading")):
        try:
            raw(payload, metadata=s.client_md(), timeout=10)
            raise AssertionError("a request with an unknown field was accepted")
        except grpc.RpcError as e:
            assert e.code() == grpc.StatusCode.INVALID_ARGUMENT, e
            assert where in e.details() and "99" in e.details(), e.details()
            print(f"  unknown field: {e.details()}")
    assert svc.all_runs(s) == []
    # A valid campaign still goes in afterwards.
    assert submit(s, svc.small_spec("fine")).created


def test_pagination(tmp, servers):
    pb, grpc = svc.pb, svc.grpc
    s = new_server(tmp, servers)
    c = submit(s, svc.small_spec("pages", configs=15, seeds=(3, 4))).campaign
    assert c.shear_runs.total == 30
    for campaign_id in (c.id, ""):
        seen, token, pages = [], "", 0
        while True:
            r = s.runs.ListRuns(pb.ListRunsRequest(campaign_id=campaign_id, kind=pb.JOB_KIND_SHEAR, page_size=7,
                                                   page_token=token), metadata=s.client_md())
            assert r.total_size == 30, r.total_size
            assert len(r.runs) <= 7
            seen += [x.id for x in r.runs]
            pages += 1
            token = r.next_page_token
            if not token:
                break
            assert pages < 10
        assert pages == 5 and len(seen) == 30 and len(set(seen)) == 30, (pages, len(seen))
    # Filters.
    r = s.runs.ListRuns(pb.ListRunsRequest(campaign_id=c.id, configuration="pages/c3"), metadata=s.client_md())
    assert r.total_size == 2 and {x.configuration for x in r.runs} == {"pages/c3"}
    r = s.runs.ListRuns(pb.ListRunsRequest(state=pb.RUN_STATE_QUEUED), metadata=s.client_md())
    assert r.total_size == 2 and all(x.kind == pb.JOB_KIND_PACKING for x in r.runs)
    r = s.runs.ListRuns(pb.ListRunsRequest(configuration="pages/c3"), metadata=s.client_md())
    assert r.total_size == 2 and {x.configuration for x in r.runs} == {"pages/c3"}
    # Bad tokens and sizes.
    for token in ("nonsense", "zz", "723a31", "7a3a31", "6c3a"):  # r:1 is a token of the other listing
        expect_error(grpc.StatusCode.INVALID_ARGUMENT, s.runs.ListRuns,
                     pb.ListRunsRequest(campaign_id=c.id, page_token=token), metadata=s.client_md(),
                     contains="page_token")
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, s.runs.ListRuns, pb.ListRunsRequest(page_size=1001),
                 metadata=s.client_md(), contains="1000")
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, s.runs.ListRuns, pb.ListRunsRequest(page_size=-1),
                 metadata=s.client_md(), contains="negative")
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, s.campaigns.ListCampaigns, pb.ListCampaignsRequest(page_size=5000),
                 metadata=s.client_md())
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, s.campaigns.ListCampaigns,
                 pb.ListCampaignsRequest(page_token="abc"), metadata=s.client_md())
    expect_error(grpc.StatusCode.NOT_FOUND, s.runs.ListRuns, pb.ListRunsRequest(campaign_id="nope"),
                 metadata=s.client_md())
    # Campaign pages.
    for i in range(4):
        submit(s, svc.small_spec(f"more{i}", configs=1, seeds=(1,)))
    ids, token = [], ""
    while True:
        r = s.campaigns.ListCampaigns(pb.ListCampaignsRequest(page_size=2, page_token=token), metadata=s.client_md())
        ids += [x.id for x in r.campaigns]
        token = r.next_page_token
        if not token:
            break
    assert len(ids) == 5 and len(set(ids)) == 5


def test_garbage_requests(tmp, servers):
    """Random bytes as requests of every method: errors, never a crash."""
    import random
    grpc = svc.grpc
    s = new_server(tmp, servers)
    rnd = random.Random(42)
    methods = {
        "/rubble.v1.CampaignService/": ["SubmitCampaign", "GetCampaign", "ListCampaigns", "CancelCampaign",
                                        "GetAnalysis"],
        "/rubble.v1.RunService/": ["GetRun", "ListRuns", "CancelRun"],
        "/rubble.v1.WorkerService/": ["Lease", "Heartbeat", "Fail", "Release"],
    }
    codes = {}
    for prefix, names in methods.items():
        for name in names:
            call = s.channel.unary_unary(prefix + name, request_serializer=lambda x: x,
                                         response_deserializer=lambda b: b)
            for _ in range(30):
                payload = bytes(rnd.getrandbits(8) for _ in range(rnd.randint(0, 200)))
                try:
                    call(payload, timeout=10)
                    codes["OK"] = codes.get("OK", 0) + 1
                except grpc.RpcError as e:
                    assert e.code() != grpc.StatusCode.UNAVAILABLE, (name, e)
                    codes[e.code().name] = codes.get(e.code().name, 0) + 1
    print(f"  {codes}")
    assert s.proc.poll() is None and s.health() == "SERVING"


if __name__ == "__main__":
    harness.main(svc.flags, setup=svc.setup, fixture=svc.fixture)
