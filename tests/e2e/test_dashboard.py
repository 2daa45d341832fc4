#!/usr/bin/python3
"""`rubble dashboard` (issue 16) in a real browser: Debian's headless Chromium loads the pages
against a real rubble-server with a real worker on loopback.

  live_campaign  the campaign page while the campaign is active (its worker stopped after the
                 first shear run, so that the numbers hold still): the progress numbers equal
                 the server's, the run table has every run, the plots are drawn; a screenshot is
                 saved under the build directory; after the worker finishes the campaign a
                 second load shows every run succeeded and the fits; the campaign list links it
  bad_input      an unknown campaign id in the URL and a server that is down give readable
                 pages naming the problem; the dashboard refuses a bad --listen

    /usr/bin/python3 tests/e2e/test_dashboard.py --server S --worker W --client C --chromium PATH
        [--screenshots DIR]
"""
import json
import os
import re
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import cluster as e2e  # noqa: E402
from cluster import wait_for  # noqa: E402

CAMPAIGN = e2e.strength_campaign("dashboard", 5, "100e3, inf")


class DashboardCluster(e2e.Cluster):
    def start_dashboard(self):
        port_file = os.path.join(self.tmp, "dashboard.port")
        self._spawn("dashboard", [e2e.ARGS.client, "--server", self.address, "--token-file",
                                  os.path.join(self.tmp, "client.token"), "dashboard", "--listen", "127.0.0.1:0",
                                  "--port-file", port_file])
        wait_for(lambda: os.path.exists(port_file) and open(port_file).read().strip(), 30, "the dashboard's port")
        self.dashboard = f"http://127.0.0.1:{open(port_file).read().strip()}"

    def stop_process(self, name):
        for k, (n, proc, log) in enumerate(self.procs):
            if n == name:
                proc.terminate()
                proc.wait(timeout=30)
                log.close()
                del self.procs[k]
                return
        raise AssertionError(f"no process {name}")


def browse(cluster, path, screenshot=None):
    """The DOM of the page after its script ran (headless Chromium, its own profile)."""
    args = [e2e.ARGS.chromium, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
            f"--user-data-dir={os.path.join(cluster.tmp, 'chromium')}", "--virtual-time-budget=6000",
            "--window-size=1280,1800"]
    args += [f"--screenshot={screenshot}"] if screenshot else ["--dump-dom"]
    p = subprocess.run(args + [cluster.dashboard + path], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, f"chromium exited {p.returncode}: {p.stderr[-2000:]}"
    return p.stdout


def text_of(dom, element_id):
    m = re.search(rf'id="{element_id}"[^>]*>([^<]*)<', dom)
    assert m, f"no element #{element_id} in the page:\n{dom[:3000]}"
    return m.group(1)


def data_points(dom, canvas):
    m = re.search(rf'<canvas id="{canvas}"[^>]*data-points="(\d+)"', dom)
    assert m, f"canvas #{canvas} was not drawn:\n{re.findall(r'<canvas[^>]*>', dom)}"
    return int(m.group(1))


def check_campaign_page(cluster, dom, campaign):
    runs = cluster.runs(campaign)
    shear = [r for r in runs if r["kind"] == "JOB_KIND_SHEAR"]
    counts = {s: sum(1 for r in shear if r["state"] == "RUN_STATE_" + s.upper())
              for s in ("waiting", "queued", "running", "succeeded", "failed", "cancelled")}
    for state, n in counts.items():
        assert int(text_of(dom, f"count-{state}")) == n, (state, text_of(dom, f"count-{state}"), n)
    assert int(text_of(dom, "count-total")) == len(shear)
    rows = re.findall(r'<tr data-run-id="([0-9a-f]+)"', dom)
    assert sorted(rows) == sorted(r["id"] for r in runs), (len(rows), len(runs))
    return counts


def test_live_campaign(cluster):
    cluster.start_server()
    cluster.start_dashboard()
    campaign, _, _ = cluster.submit(CAMPAIGN, "dashboard")
    cluster.start_worker("wd")

    def first_shear_done():
        return any(r["kind"] == "JOB_KIND_SHEAR" and r["state"] == "RUN_STATE_SUCCEEDED" for r in cluster.runs(campaign))
    wait_for(first_shear_done, 300, "the first shear run to succeed")
    cluster.stop_process("wd")  # SIGTERM: the running run goes back to the queue; the numbers hold still
    dom = browse(cluster, f"/campaign/{campaign}")
    counts = check_campaign_page(cluster, dom, campaign)
    assert 1 <= counts["succeeded"] < 6 and 'data-state="active"' in dom, counts
    assert data_points(dom, "chart-record") > 0 and data_points(dom, "chart-breakage") > 0
    assert data_points(dom, "chart-config") >= 2
    shots = e2e.ARGS.screenshots or cluster.tmp
    os.makedirs(shots, exist_ok=True)
    live = os.path.join(shots, "dashboard-live.png")
    browse(cluster, f"/campaign/{campaign}", screenshot=live)
    with open(live, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    print(f"live: {counts}; screenshot {live}")

    # The worker finishes the campaign; a second load shows it complete, with its fits.
    cluster.start_worker("wd2")
    cluster.watch(campaign)
    dom = browse(cluster, f"/campaign/{campaign}")
    counts = check_campaign_page(cluster, dom, campaign)
    assert counts["succeeded"] == 6 and 'data-state="done"' in dom, counts
    assert re.search(r'<table id="fits">', dom) and dom.count("mean_shear_resistance") >= 1, "no fits table"
    assert data_points(dom, "chart-config") == 12
    done = os.path.join(shots, "dashboard-done.png")
    browse(cluster, f"/campaign/{campaign}", screenshot=done)
    print(f"done: {counts}; screenshot {done}")
    # The list of campaigns links it.
    dom = browse(cluster, "/")
    assert f'href="/campaign/{campaign}"' in dom, dom[:2000]


def test_bad_input(cluster):
    cluster.start_server()
    cluster.start_dashboard()
    dom = browse(cluster, "/campaign/no-such-campaign")
    assert 'id="error"' in dom and "Not found" in dom and "no campaign with id" in dom, dom[:2000]
    assert "Traceback" not in dom and "terminate" not in dom
    dom = browse(cluster, "/nothing/here")
    assert "nothing here" in dom, dom[:2000]
    # The server goes away: the page says so, with its address.
    address = cluster.address
    cluster.stop_process("server")
    dom = browse(cluster, "/")
    assert 'id="error"' in dom and "not reachable" in dom and address in dom, dom[:2000]
    # A bad --listen is refused with the reason.
    p = subprocess.run([e2e.ARGS.client, "--server", address, "dashboard", "--listen", "nowhere"], capture_output=True,
                       text=True, timeout=30)
    assert p.returncode == 2 and "--listen nowhere is not HOST:PORT" in p.stderr, (p.returncode, p.stderr)


def flags(p):
    e2e.flags(p)
    p.add_argument("--chromium", default="/usr/bin/chromium")
    p.add_argument("--screenshots", help="directory for the screenshots (default: the test's directory)")


if __name__ == "__main__":
    e2e.harness.main(flags, setup=e2e.setup, keep_failed=True, fixture=e2e.fixture(DashboardCluster))
