"""Bearer tokens: CampaignService and RunService need the client token, WorkerService the worker
token; health needs none; the token is never echoed; half-configured auth refuses to start."""
import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import harness  # noqa: E402  (tests/harness.py)
import svc  # noqa: E402
from svc import expect_error, new_server  # noqa: E402

CLIENT = "client-secret-0123456789"
WORKER = "worker-secret-9876543210"


def test_tokens(tmp, servers):
    pb, grpc = svc.pb, svc.grpc
    s = new_server(tmp, servers, client_token=CLIENT, worker_token=WORKER)
    assert "authentication is OFF" not in s.stderr()
    U = grpc.StatusCode.UNAUTHENTICATED
    spec = svc.small_spec("auth")
    req = pb.SubmitCampaignRequest(spec=spec)
    cases = [
        ("no token", [], "missing"),
        ("wrong token", [("authorization", "Bearer nope")], "invalid token"),
        ("worker token", [("authorization", f"Bearer {WORKER}")], "client token"),
        ("no scheme", [("authorization", CLIENT)], "malformed"),
        ("basic scheme", [("authorization", f"Basic {CLIENT}")], "malformed"),
        ("empty bearer", [("authorization", "Bearer ")], "malformed"),
        ("token prefix", [("authorization", f"Bearer {CLIENT[:-1]}")], "invalid token"),
        ("token plus", [("authorization", f"Bearer {CLIENT}x")], "invalid token"),
    ]
    for what, md, piece in cases:
        d = expect_error(U, s.campaigns.SubmitCampaign, req, metadata=md, contains=piece)
        assert CLIENT not in d and WORKER not in d, d
        print(f"  {what}: {d}")
    expect_error(U, s.campaigns.ListCampaigns, pb.ListCampaignsRequest())
    expect_error(U, s.runs.ListRuns, pb.ListRunsRequest(), metadata=[("authorization", f"Bearer {WORKER}")])
    expect_error(U, lambda: list(s.runs.DownloadArtifact(pb.DownloadArtifactRequest(run_id="x"))))
    expect_error(U, lambda: list(s.campaigns.WatchCampaign(pb.WatchCampaignRequest(id="x"))))
    # The client token on the worker service, and no token at all.
    for md in ([("authorization", f"Bearer {CLIENT}")], []):
        d = expect_error(U, s.workers.Lease, pb.LeaseRequest(worker="w"), metadata=md, contains="worker token")
        assert CLIENT not in d
        expect_error(U, s.workers.Heartbeat, pb.HeartbeatRequest(run_id="a", lease_id="b"), metadata=md)
        expect_error(U, s.workers.Complete, iter([pb.CompleteRequest(header=pb.CompleteHeader())]), metadata=md)
        expect_error(U, lambda: list(s.workers.DownloadPacking(pb.DownloadPackingRequest(lease_id="a", packing_id="b"),
                                                               metadata=md)))
    # Nothing got in.
    assert len(s.campaigns.ListCampaigns(pb.ListCampaignsRequest(), metadata=s.client_md()).campaigns) == 0
    # Health needs no token; reflection (no token either) is not served unless --reflection.
    assert s.health() == "SERVING"
    expect_error(grpc.StatusCode.UNIMPLEMENTED, s.reflection_services)
    # The right tokens work.
    c = svc.submit(s, spec)
    assert c.created
    l = svc.FakeWorker(s).lease()
    assert l.granted and l.job.kind == pb.JOB_KIND_PACKING
    assert CLIENT not in s.stderr() and WORKER not in s.stderr()


def test_half_configured_auth_refuses_to_start(tmp, servers):
    tf = os.path.join(tmp, "t")
    with open(tf, "w") as f:
        f.write("abc\n")
    for extra in (["--client-token-file", tf], ["--worker-token-file", tf],
                  ["--client-token-file", tf, "--worker-token-file", os.path.join(tmp, "missing")],
                  ["--tls-cert", tf]):
        p = subprocess.run([svc.ARGS.server, "--listen", "127.0.0.1:0", "--data-dir", os.path.join(tmp, "d")] + extra,
                           capture_output=True, text=True, timeout=20)
        assert p.returncode != 0, (extra, p)
        print(f"  {' '.join(a for a in extra if a.startswith('--'))}: {p.stderr.strip().splitlines()[-1]}")
    empty = os.path.join(tmp, "empty")
    open(empty, "w").close()
    p = subprocess.run([svc.ARGS.server, "--listen", "127.0.0.1:0", "--data-dir", os.path.join(tmp, "d"),
                        "--client-token-file", empty, "--worker-token-file", tf], capture_output=True, text=True,
                       timeout=20)
    assert p.returncode != 0 and "empty" in p.stderr, p.stderr
    # A missing --data-dir is a usage error.
    p = subprocess.run([svc.ARGS.server], capture_output=True, text=True, timeout=20)
    assert p.returncode != 0 and "data-dir" in p.stderr + p.stdout


def test_tls(tmp, servers):
    """With --tls-cert/--tls-key the server speaks TLS (a self-signed certificate from openssl)."""
    import shutil
    if not shutil.which("openssl"):
        print("  openssl not installed: skipped")
        return
    grpc, pb = svc.grpc, svc.pb
    key, cert = os.path.join(tmp, "key.pem"), os.path.join(tmp, "cert.pem")
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", key, "-out", cert,
                    "-days", "1", "-subj", "/CN=localhost", "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1"],
                   check=True, capture_output=True, timeout=60)
    s = svc.Server(tmp, client_token=CLIENT, worker_token=WORKER, extra=["--tls-cert", cert, "--tls-key", key])
    servers.append(s)
    # start() opens an insecure channel: do it by hand here.
    s.starts += 1
    s.port_file = os.path.join(tmp, "tls.port")
    s.stdout_path, s.stderr_path = os.path.join(tmp, "tls.out"), os.path.join(tmp, "tls.err")
    s.proc = subprocess.Popen(s.args + ["--port-file", s.port_file], stdout=open(s.stdout_path, "w"),
                              stderr=open(s.stderr_path, "w"))
    svc.wait_for(lambda: os.path.exists(s.port_file), 10, what="port file")
    port = int(open(s.port_file).read())
    creds = grpc.ssl_channel_credentials(root_certificates=open(cert, "rb").read())
    call_creds = grpc.access_token_call_credentials(CLIENT)  # sends "authorization: Bearer <token>"
    ch = grpc.secure_channel(f"127.0.0.1:{port}", grpc.composite_channel_credentials(creds, call_creds))
    stub = svc.rpc.CampaignServiceStub(ch)
    r = stub.ListCampaigns(pb.ListCampaignsRequest(), timeout=10)
    assert len(r.campaigns) == 0
    ch.close()
    # Plain text against the TLS port fails.
    plain = grpc.insecure_channel(f"127.0.0.1:{port}")
    expect_error(grpc.StatusCode.UNAVAILABLE, svc.rpc.CampaignServiceStub(plain).ListCampaigns,
                 pb.ListCampaignsRequest(), timeout=5)
    plain.close()


if __name__ == "__main__":
    harness.main(svc.flags, setup=svc.setup, fixture=svc.fixture)
