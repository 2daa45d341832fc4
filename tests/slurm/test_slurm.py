"""Beyond one machine, for real: a single-node Slurm cluster on 127.0.0.1 runs rubble workers
as a job array of pilot jobs (deploy/slurm/rubble-workers.sbatch), and the systemd units of
deploy/systemd/ pass `systemd-analyze verify` and their commands run.

  units     the server unit and an instance of the worker template, with their ExecStart
            binaries pointed at this build, verify without a warning (when systemd-analyze is
            installed); their ExecStart lines, expanded as systemd would, run: the server with
            TLS and tokens, a worker instance that connects, finds nothing and leaves
  slurm     munged, slurmctld and slurmd from Debian's packages, started here as background
            processes with their keys, sockets, state, spool, logs and configuration in a
            temporary directory (nothing under /etc, no systemd), on free loopback ports; a
            rubble-server; a small campaign (one packing, one long shear run, two quick ones);
            `sbatch --array=1-3%2` of the batch script: at most two pilot jobs at a time.
            While the long run is shearing its worker gets the wall-time warning (SIGTERM to the
            batch shell only, as `--signal=B:TERM@...` delivers it): it releases the lease and
            exits 0, the run is queued again at once and the third pilot starts. While the run
            shears again its new worker is cancelled outright (`scancel`): the same. The last
            pilot finishes everything and leaves by itself (--until-drained). The warned and
            the cancelled worker each checkpoint and upload before they release; each next pilot
            resumes from the latest checkpoint (issue 14). Every run
            SUCCEEDED exactly once (one success in the logs, one artifact, one counted
            attempt).

Run with Debian's /usr/bin/python3:
  test_slurm.py --server rubble-server --worker rubble-worker --client rubble
                --sbatch-script deploy/slurm/rubble-workers.sbatch --units deploy/systemd [--keep] [-k TEST]
Every process started here (daemons, jobs and their workers) is stopped at the end, by process
id, whatever happens. Exit 77 (ctest: skipped) only when Slurm cannot run here at all.
"""
import contextlib
import json
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
import unittest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import harness  # noqa: E402  (tests/harness.py)

SKIP = 77
ARGS = None
LEASE_SECONDS = 4
CLIENT_TOKEN = "client-secret-slurm"
WORKER_TOKEN = "worker-secret-slurm"
DEADLINE = time.monotonic() + 240  # every wait below also stops here (ctest's TIMEOUT is 360 s)

# One packing of large blocks, one shear run of about 10 s (at 1 thread) to be caught in the
# middle, and two of well under a second.
CAMPAIGN = """
name = "slurm-pilots"
packing_seeds = [7]
[defaults.particles]
size = "large"
[defaults.fidelity]
preset = "smoke"
max_shear_displacement = 0.02
[[set]]
name = "slurm"
[[set.cases]]
name = "long"
fidelity.shear_rate = 0.05
fidelity.max_shear_displacement = 0.35
[[set.cases]]
name = "quick-a"
loading.pressure = 5.75e3
[[set.cases]]
name = "quick-b"
loading.pressure = 11.03e3
"""


class Skip(unittest.SkipTest):
    """Slurm cannot run on this machine (the message says why)."""


def wait_for(predicate, timeout, what, interval=0.2, overall=True):
    """harness.wait_for, also bounded by the whole test's DEADLINE unless `overall` is false."""
    return harness.wait_for(predicate, timeout, what, interval, deadline=DEADLINE if overall else None)


def free_ports(n):
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def read(path):
    try:
        with open(path, errors="replace") as f:
            return f.read()
    except FileNotFoundError:
        return ""


class Cluster:
    """munged, slurmctld, slurmd and rubble-server of one test in a temporary directory."""

    def __init__(self, tmp):
        self.tmp = tmp
        self.daemons = []  # (name, Popen, log file), in start order
        self.jobs = []     # Slurm job ids submitted
        self.marker = f"RUBBLE_SLURM_TEST={tmp}"
        self.conf = os.path.join(tmp, "slurm", "slurm.conf")
        self.munge_socket = os.path.join(tmp, "munge", "munge.socket")
        for name, token in (("client.token", CLIENT_TOKEN), ("worker.token", WORKER_TOKEN)):
            with open(os.path.join(tmp, name), "w") as f:
                f.write(token + "\n")
        self.address = None
        # The environment of the daemons, the Slurm commands and (through sbatch's --export=ALL)
        # the jobs: nothing inherited from a Slurm job this test might itself run in.
        env = {k: v for k, v in os.environ.items() if not k.startswith(("SLURM_", "SBATCH_", "SQUEUE_", "SALLOC_", "SRUN_"))}
        env.update(SLURM_CONF=self.conf, RUBBLE_SLURM_TEST=tmp, TMPDIR=os.path.join(tmp, "scratch"))
        self.env = env
        os.makedirs(env["TMPDIR"])

    # ---- processes -------------------------------------------------------------------------
    def spawn(self, name, args):
        log = open(os.path.join(self.tmp, name + ".log"), "w")
        proc = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=self.env, cwd=self.tmp,
                                start_new_session=True)
        self.daemons.append((name, proc, log))
        return proc

    def log(self, name):
        return read(os.path.join(self.tmp, name + ".log"))

    def command(self, *args, timeout=30, check=True):
        r = subprocess.run(list(args), capture_output=True, text=True, env=self.env, cwd=self.tmp, timeout=timeout)
        if check and r.returncode != 0:
            raise AssertionError(f"{' '.join(args)}: exit {r.returncode}\nstdout:\n{r.stdout}\nstderr:\n{r.stderr}")
        return r

    # ---- munge and Slurm -------------------------------------------------------------------
    def start_munge(self):
        d = os.path.join(self.tmp, "munge")
        os.makedirs(d)
        # munged checks the socket's directory and its parents: world-executable, not writable.
        os.chmod(self.tmp, 0o755)
        os.chmod(d, 0o755)
        key = os.path.join(d, "munge.key")
        with open(key, "wb") as f:
            f.write(os.urandom(1024))
        os.chmod(key, 0o600)
        proc = self.spawn("munged", ["munged", "--foreground", f"--socket={self.munge_socket}", f"--key-file={key}",
                                     f"--pid-file={d}/munged.pid", f"--log-file={d}/munged.log",
                                     f"--seed-file={d}/munged.seed"])

        def up():
            if proc.poll() is not None:
                died("munged", proc, self.log("munged") + read(d + "/munged.log"))
            return os.path.exists(self.munge_socket) and self.command("munge", "-S", self.munge_socket, "-n",
                                                                      check=False).returncode == 0
        wait_for(up, 20, "munged to answer")

    def write_slurm_conf(self):
        d = os.path.join(self.tmp, "slurm")
        for sub in ("state", "spool", "log"):
            os.makedirs(os.path.join(d, sub), mode=0o755)
        # The node's layout as slurmd sees it; a node configured with more than it has is drained.
        probe = self.command("slurmd", "-C").stdout
        hw = dict(re.findall(r"(\w+)=(\S+)", probe.splitlines()[0]))
        cpus = int(hw["CPUs"])
        sockets = int(hw.get("Boards", 1)) * int(hw.get("SocketsPerBoard", hw.get("Sockets", 1)))
        cores, threads = int(hw["CoresPerSocket"]), int(hw["ThreadsPerCore"])
        overrides = ""
        if cpus < 2:  # two pilots at once need two CPUs: claim them, and tell slurmd to believe us
            cpus, sockets, cores, threads = 2, 1, 2, 1
            overrides = "SlurmdParameters=config_overrides\n"
        ctld_port, slurmd_port = free_ports(2)
        # "localhost" is the controller's and the node's name on any host (slurmctld accepts it
        # as its own name); NoInAddrAny/NoCtldInAddrAny bind both daemons to what it resolves to
        # (127.0.0.1) instead of every address.
        conf = f"""\
ClusterName=rubbletest
SlurmctldHost=localhost
SlurmctldPort={ctld_port}
SlurmdPort={slurmd_port}
CommunicationParameters=NoInAddrAny,NoCtldInAddrAny
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={self.munge_socket}
StateSaveLocation={d}/state
SlurmdSpoolDir={d}/spool
SlurmctldPidFile={d}/slurmctld.pid
SlurmdPidFile={d}/slurmd.pid
SlurmctldLogFile={d}/log/slurmctld.log
SlurmdLogFile={d}/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
MailProg=/bin/true
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
KillWait=5
MinJobAge=600
{overrides}NodeName=localhost NodeAddr=127.0.0.1 CPUs={cpus} Sockets={sockets} CoresPerSocket={cores} ThreadsPerCore={threads} State=UNKNOWN
PartitionName=rubble Nodes=localhost Default=YES MaxTime=INFINITE State=UP
"""
        with open(self.conf, "w") as f:
            f.write(conf)
        return cpus

    def start_slurm(self):
        cpus = self.write_slurm_conf()
        ctld = self.spawn("slurmctld", ["slurmctld", "-D"])
        slurmd = self.spawn("slurmd", ["slurmd", "-D", "-N", "localhost"])

        def idle():
            for name, proc in (("slurmctld", ctld), ("slurmd", slurmd)):
                if proc.poll() is not None:
                    died(name, proc, self.log(name))
            r = self.command("sinfo", "-h", "-N", "-o", "%T", check=False, timeout=10)
            return r.returncode == 0 and r.stdout.strip() == "idle"
        start = time.monotonic()
        try:
            wait_for(idle, 45, "the Slurm node to be idle", interval=0.3)
        except AssertionError as e:
            raise AssertionError(f"{e}\n---- slurmctld\n{self.log('slurmctld')[-3000:]}\n---- slurmd\n{self.log('slurmd')[-3000:]}")
        print(f"      slurm: controller and node up in {time.monotonic() - start:.1f} s ({cpus} CPUs)", flush=True)

    def start_server(self):
        port_file = os.path.join(self.tmp, "server.port")
        proc = self.spawn("server", [ARGS.server, "--listen", "127.0.0.1:0", "--port-file", port_file,
                                     "--data-dir", os.path.join(self.tmp, "data"),
                                     "--client-token-file", os.path.join(self.tmp, "client.token"),
                                     "--worker-token-file", os.path.join(self.tmp, "worker.token"),
                                     "--lease-seconds", str(LEASE_SECONDS)])

        def listening():
            if proc.poll() is not None:
                raise AssertionError(f"rubble-server exited with {proc.returncode}:\n{self.log('server')}")
            return read(port_file).strip()
        self.address = "127.0.0.1:" + wait_for(listening, 30, "rubble-server's port file", interval=0.05)

    # ---- the client and the queue ----------------------------------------------------------
    def rubble(self, *args, timeout=60):
        return self.command(ARGS.client, "--server", self.address, "--token-file",
                            os.path.join(self.tmp, "client.token"), *args, timeout=timeout).stdout

    def runs(self, campaign):
        return json.loads(self.rubble("runs", "--campaign", campaign, "--format", "json"))

    def sbatch(self, *args):
        env = dict(self.env, RUBBLE_SERVER=self.address, RUBBLE_WORKER_BIN=ARGS.worker,
                   RUBBLE_WORKER_TOKEN_FILE=os.path.join(self.tmp, "worker.token"))
        r = subprocess.run(["sbatch", "--parsable", *args], capture_output=True, text=True, env=env, cwd=self.tmp,
                           timeout=30)
        assert r.returncode == 0, f"sbatch: exit {r.returncode}\n{r.stdout}\n{r.stderr}"
        job = r.stdout.strip().split(";")[0]
        self.jobs.append(job)
        return job

    def tasks(self, job):
        """{array task id: (state, exit code)} from scontrol (finished tasks stay MinJobAge)."""
        r = self.command("scontrol", "-o", "show", "job", job, check=False, timeout=10)
        out = {}
        for line in r.stdout.splitlines():
            f = dict(re.findall(r"(\w+)=(\S*)", line))
            if "ArrayTaskId" in f and f["ArrayTaskId"].isdigit():
                out[int(f["ArrayTaskId"])] = (f.get("JobState"), f.get("ExitCode"))
        return out

    def queued(self):
        r = self.command("squeue", "-h", "-o", "%i", check=False, timeout=10)
        return [l for l in r.stdout.split() if l] if r.returncode == 0 else None

    # ---- stopping everything ---------------------------------------------------------------
    def stop(self):
        problems = []
        # 1. The jobs (their workers release their leases on SIGTERM); slurmd must still be up.
        if self.jobs and self.queued():
            self.command("scancel", *self.jobs, check=False, timeout=20)
            try:
                wait_for(lambda: self.queued() in ([], None), 30, "the jobs to end", overall=False)
            except AssertionError as e:
                problems.append(str(e))
        # 2. The daemons, last started first (slurmd before slurmctld before munged).
        for name, proc, log in reversed(self.daemons):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    problems.append(f"{name} (pid {proc.pid}) ignored SIGTERM: killed")
                    proc.kill()
                    proc.wait()
            log.close()
        self.daemons = []
        # 3. Anything of ours still alive (a slurmstepd or a job's process, which slurmd does not
        #    parent): found by the marker in its environment, killed by its process id.
        for pid in marked_processes(self.marker):
            problems.append(f"left behind: pid {pid} {cmdline(pid)}: killed")
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        return problems


def died(name, proc, log):
    """A daemon that exited at start: a skip when this machine denies it a privilege it needs
    (the message says which), a failure otherwise."""
    tail = "\n".join(log.splitlines()[-30:])
    if re.search(r"operation not permitted|permission denied|EPERM|EACCES", log, re.I):
        raise Skip(f"{name} cannot run here (exit {proc.returncode}):\n{tail}")
    raise AssertionError(f"{name} exited with {proc.returncode}:\n{tail}")


def cmdline(pid):
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return "?"


def marked_processes(marker):
    mine = os.getpid()
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == mine:
            continue
        try:
            with open(f"/proc/{entry}/environ", "rb") as f:
                env = f.read().split(b"\0")
            with open(f"/proc/{entry}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    continue  # a zombie is already dead
        except OSError:
            continue
        if marker.encode() in env:
            found.append(int(entry))
    return found


# ---- the systemd units ------------------------------------------------------------------------

def check_units(tmp):
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        print("      (systemd-analyze not found: the systemd units were not verified)", flush=True)
        return
    units = os.path.join(tmp, "units")
    os.makedirs(units)
    checked = []
    for source, target in (("rubble-server.service", "rubble-server.service"),
                           ("rubble-worker@.service", "rubble-worker@1.service")):
        with open(os.path.join(ARGS.units, source)) as f:
            text = f.read()
        assert "/usr/local/bin/" in text, f"{source}: its ExecStart should name /usr/local/bin"
        # The binaries of this build stand in for the installed ones (verify checks they exist).
        text = text.replace("/usr/local/bin/rubble-server", os.path.abspath(ARGS.server))
        text = text.replace("/usr/local/bin/rubble-worker", os.path.abspath(ARGS.worker))
        path = os.path.join(units, target)
        with open(path, "w") as f:
            f.write(text)
        r = subprocess.run([analyze, "verify", path], capture_output=True, text=True, timeout=60)
        out = (r.stdout + r.stderr).strip()
        # Unknown keys and unparsable values are warnings with exit status 0: none may appear.
        ours = [l for l in out.splitlines() if "rubble" in l]
        assert r.returncode == 0 and not ours, f"systemd-analyze verify {source}: exit {r.returncode}\n{out}"
        if out:
            print(f"      (systemd-analyze, about other units: {out})", flush=True)
        checked.append(source)
    print(f"      systemd-analyze verify: {', '.join(checked)} clean", flush=True)


def unit_command(text, instance, env_file):
    """What systemd would run for this unit: (argv, environment), with the Environment= lines,
    then the EnvironmentFile's, the %H/%i specifiers and $VAR (split into words) / ${VAR} (one
    word) expanded in ExecStart as systemd.service(5) describes."""
    text = text.replace("\\\n", " ")
    spec = lambda v: re.sub(r"%([Hi%])", lambda m: {"H": socket.gethostname(), "i": instance, "%": "%"}[m.group(1)], v)
    env = {}
    for line in text.splitlines():
        if line.startswith("Environment="):
            for item in shlex.split(line[len("Environment="):]):
                k, _, v = item.partition("=")
                env[k] = spec(v)
    for line in read(env_file).splitlines():
        if line.strip() and not line.startswith("#"):
            k, _, v = line.partition("=")
            env[k.strip()] = v.strip().strip('"')
    exec_start = next(l for l in text.splitlines() if l.startswith("ExecStart="))[len("ExecStart="):]
    argv = []
    for word in shlex.split(spec(exec_start)):
        m = re.fullmatch(r"\$(\w+)", word)
        if m:
            argv += env.get(m.group(1), "").split()
        else:
            argv.append(re.sub(r"\$\{(\w+)\}", lambda m: env.get(m.group(1), ""), word))
    return argv, env


def run_units(tmp):
    """The two units' commands, run as systemd would run them (files under /etc/rubble and
    /var/lib/rubble moved into the temporary directory): the server starts with TLS and tokens,
    a worker instance reaches it, finds nothing to do and leaves (--until-drained), the server
    stops on SIGTERM with status 0."""
    etc, var = os.path.join(tmp, "etc-rubble"), os.path.join(tmp, "var-lib-rubble")
    os.makedirs(etc)
    for name in ("client", "worker"):
        with open(os.path.join(etc, name + ".token"), "w") as f:
            f.write(f"{name}-token-units\n")
    tls = shutil.which("openssl") is not None
    if tls:
        subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
                        "-keyout", f"{etc}/server.key", "-out", f"{etc}/server.pem", "-subj", "/CN=localhost",
                        "-addext", "subjectAltName=IP:127.0.0.1,DNS:localhost"], check=True, capture_output=True,
                       timeout=60)
        shutil.copy(f"{etc}/server.pem", f"{etc}/ca.pem")
    port_file = os.path.join(tmp, "unit-server.port")
    with open(f"{etc}/server.env", "w") as f:
        f.write(f"RUBBLE_LISTEN=127.0.0.1:0\nRUBBLE_SERVER_OPTIONS=--port-file {port_file} --lease-seconds 5\n")
        if not tls:
            f.write("RUBBLE_TLS_OPTIONS=\n")

    def load(name):
        with open(os.path.join(ARGS.units, name)) as f:
            text = f.read()
        text = text.replace("/usr/local/bin/rubble-server", ARGS.server).replace("/usr/local/bin/rubble-worker", ARGS.worker)
        return text.replace("/etc/rubble", etc).replace("/var/lib/rubble", var)

    base = {"PATH": "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin", "LANG": "C.UTF-8",
            "TMPDIR": tmp}
    argv, env = unit_command(load("rubble-server.service"), "", f"{etc}/server.env")
    log = open(os.path.join(tmp, "unit-server.log"), "w")
    server = subprocess.Popen(argv, env=dict(base, **env), stdout=log, stderr=subprocess.STDOUT)
    try:
        def listening():
            if server.poll() is not None:
                raise AssertionError(f"the server unit's command {argv} exited with {server.returncode}:\n"
                                     + read(log.name))
            return read(port_file).strip()
        port = wait_for(listening, 30, "the server unit's command to listen", interval=0.05)
        with open(f"{etc}/worker.env", "w") as f:
            f.write(f"RUBBLE_SERVER=127.0.0.1:{port}\nRUBBLE_WORKER_THREADS=2\n"
                    "RUBBLE_WORKER_OPTIONS=--until-drained --poll-seconds 0.2\n")
            if not tls:
                f.write("RUBBLE_TLS_CA=\n")
        wargv, wenv = unit_command(load("rubble-worker@.service"), "3", f"{etc}/worker.env")
        w = subprocess.run(wargv, env=dict(base, **wenv), capture_output=True, text=True, timeout=60)
        name = f"{socket.gethostname()}-3"
        assert w.returncode == 0 and f"worker {name} polling 127.0.0.1:{port} (2 threads" in w.stderr \
            and "nothing left to run" in w.stderr, f"the worker unit's command {wargv}: exit {w.returncode}\n{w.stderr}"
        server.send_signal(signal.SIGTERM)
        assert server.wait(timeout=30) == 0, f"the server unit's command exited with {server.returncode}"
        text = read(log.name)
        assert f"TLS {'on' if tls else 'off'}, auth on" in text, text
        assert os.path.exists(os.path.join(var, "rubble.sqlite3")), os.listdir(var)
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()
        log.close()
    print(f"      the units' ExecStart lines, expanded as systemd does: server (TLS {'on' if tls else 'off'}, tokens) "
          f"and worker@3 run and stop cleanly", flush=True)


def test_units(tmp):
    check_units(tmp)
    run_units(tmp)


# ---- the Slurm test ---------------------------------------------------------------------------

def prerequisites():
    missing = [p for p in ("munged", "munge", "slurmctld", "slurmd", "sbatch", "scancel", "squeue", "sinfo",
                           "scontrol") if shutil.which(p) is None]
    if missing:
        raise AssertionError(f"not installed: {' '.join(missing)} (deploy/setup.sh installs Debian's "
                             "slurmctld, slurmd, slurm-client and munge)")
    if os.geteuid() != 0:
        raise Skip("needs root: slurmd runs every job as its user (setuid) and this test runs the daemons as "
                   "SlurmUser=root")


def holder(cluster, run_id):
    """The worker (Slurm array task) whose lease the run has now, from the server's log."""
    leases = re.findall(rf"leased shear run {run_id} \(attempt \d+\) to (\S+)\n", cluster.log("server"))
    if not leases:
        return None
    m = re.match(r"slurm-\d+_(\d+)@", leases[-1])
    assert m, f"worker name {leases[-1]!r} does not name its array task"
    return int(m.group(1)), leases[-1], len(leases)


def worker_log(cluster, job, task):
    return read(os.path.join(cluster.tmp, f"pilot-{job}_{task}.log"))


def test_slurm(cluster):
    prerequisites()
    cluster.start_munge()
    cluster.start_slurm()
    cluster.start_server()

    path = os.path.join(cluster.tmp, "campaign.toml")
    with open(path, "w") as f:
        f.write(CAMPAIGN)
    out = cluster.rubble("submit", path)
    campaign = re.search(r"^campaign ([0-9a-f]+) ", out, re.M).group(1)
    assert "4 new runs" in out, out
    runs = cluster.runs(campaign)
    long_run = next(r["id"] for r in runs if r["configuration"].endswith("long"))
    short = long_run[:12]

    with open(ARGS.sbatch_script) as f:
        script = f.read()
    assert re.search(r"^#SBATCH --signal=B:TERM@\d+$", script, re.M), "the script should ask for a B:TERM warning"
    assert re.search(r'^exec "\$worker" .*--until-drained', script, re.M), "the script should exec the worker"
    # 3 pilots, 2 at a time, 1 CPU (= 1 engine thread) each; the script's own --signal and
    # --time stay (the 30 min limit is far away: the warning is sent by hand below).
    job = cluster.sbatch("--array=1-3%2", "--cpus-per-task=1", "--time=30", "--job-name=rubble-test",
                         f"--output={cluster.tmp}/pilot-%A_%a.log", f"--chdir={cluster.tmp}", ARGS.sbatch_script,
                         "--poll-seconds", "0.3")
    started = time.monotonic()
    most_running = 0
    seen = set()

    def sample():
        nonlocal most_running
        running = {t for t, (state, _) in cluster.tasks(job).items() if state == "RUNNING"}
        most_running = max(most_running, len(running))
        seen.update(running)
        return running

    def shearing_under(exclude):
        sample()
        r = next(r for r in cluster.runs(campaign) if r["id"] == long_run)
        assert r["state"] != "RUN_STATE_SUCCEEDED", "the long run finished before it could be interrupted"
        p = r.get("progress", {})
        if r["state"] != "RUN_STATE_RUNNING" or p.get("phase") != "shearing" or int(p.get("steps", "0")) == 0:
            return None
        h = holder(cluster, long_run)
        if h is None or h[0] in exclude:
            return None
        return r, h

    # 1. The wall-time warning: SIGTERM to the batch shell of the pilot holding the long run.
    running, (first, first_name, leases) = wait_for(lambda: shearing_under(()), 120, "the long run to shear")
    attempts = running["attempts"]
    print(f"      long run {short} shearing under {first_name} after {time.monotonic() - started:.1f} s: "
          f"the wall-time warning to task {first}", flush=True)
    signalled = time.monotonic()
    cluster.command("scancel", "--batch", "--signal=TERM", f"{job}_{first}")

    def requeued():
        r = next(r for r in cluster.runs(campaign) if r["id"] == long_run)
        h = holder(cluster, long_run)
        return r if (r["state"] == "RUN_STATE_QUEUED" or (h and h[2] > leases)) else None
    r = wait_for(requeued, 10, "the long run to be queued again")
    print(f"      requeued {time.monotonic() - signalled:.2f} s after the signal (lease {LEASE_SECONDS} s)", flush=True)
    wait_for(lambda: cluster.tasks(job).get(first, ("",))[0] == "COMPLETED", 30, f"task {first} to end")
    log = worker_log(cluster, job, first)
    assert f"run {short}: stopped (the worker is stopping); lease released" in log, log
    assert cluster.tasks(job)[first] == ("COMPLETED", "0:0"), cluster.tasks(job)[first]
    # The warned pilot checkpointed and uploaded before it released (issue 14): the run's record
    # holds that checkpoint, and the next pilot resumes from it.
    m = re.search(rf"run {short}: checkpoint at step (\d+) uploaded", log)
    assert m, f"the warned pilot uploaded no checkpoint: {log}"
    warned_steps = int(m.group(1))
    r = next(r for r in cluster.runs(campaign) if r["id"] == long_run)
    assert int(r.get("checkpoint", {}).get("steps", "0")) >= warned_steps, r
    print(f"      the warned pilot's checkpoint: step {warned_steps}", flush=True)

    # 2. Outright cancellation of the pilot that took the long run over (the third, or the
    #    other first one).
    _, (second, second_name, leases) = wait_for(lambda: shearing_under((first,)), 120,
                                                "the long run to shear under another pilot")
    print(f"      long run shearing again under {second_name}: scancel task {second}", flush=True)
    cluster.command("scancel", f"{job}_{second}")
    wait_for(requeued, 10, "the long run to be queued again")
    wait_for(lambda: cluster.tasks(job).get(second, ("",))[0] not in ("RUNNING", "COMPLETING"), 30,
             f"task {second} to end")
    log = worker_log(cluster, job, second)
    assert f"run {short}: stopped (the worker is stopping); lease released" in log, log
    assert cluster.tasks(job)[second][0] == "CANCELLED", cluster.tasks(job)[second]
    assert f"run {short}: resuming from its checkpoint at step {warned_steps}" in log, log

    # 3. The remaining pilot drains the queue and leaves; nothing is left in Slurm's queue.
    def drained():
        sample()
        return cluster.queued() == []
    wait_for(drained, 150, "every pilot to leave")
    elapsed = time.monotonic() - started
    states = cluster.tasks(job)
    print(f"      drained {elapsed:.1f} s after sbatch; tasks: {states}", flush=True)
    assert sorted(states) == [1, 2, 3], states
    assert seen == {1, 2, 3}, f"every pilot should have run: {seen}"
    assert most_running <= 2, f"--array=...%2 should run at most 2 pilots at once, saw {most_running}"
    last = ({1, 2, 3} - {first, second}).pop()
    assert states[last] == ("COMPLETED", "0:0"), states
    last_log = worker_log(cluster, job, last)
    assert "nothing left to run; exiting (--until-drained)" in last_log, last_log

    # Every run succeeded exactly once: one success in all the workers' logs, one artifact, and
    # no attempt lost (a release does not count one; an expired lease would).
    runs = cluster.runs(campaign)
    assert len(runs) == 4, runs
    logs = "".join(worker_log(cluster, job, t) for t in (1, 2, 3))
    artifacts = os.listdir(os.path.join(cluster.tmp, "data", "artifacts"))
    for r in runs:
        assert r["state"] == "RUN_STATE_SUCCEEDED", r
        assert r["attempts"] == 1, (r["configuration"], r["attempts"])
        n = len(re.findall(rf"run {r['id'][:12]}: (?:shear run|packing) succeeded", logs))
        assert n == 1, f"run {r['id']} succeeded {n} times in the logs"
        assert len([a for a in artifacts if a.startswith(r["id"] + ".")]) == 1, (r["id"], artifacts)
        assert re.match(r"slurm-\d+_\d@", r["result"]["worker"]), r["result"]["worker"]
    assert len(artifacts) == 4 and not [a for a in artifacts if a.endswith(".tmp")], artifacts
    done = next(r for r in runs if r["id"] == long_run)
    assert done["result"]["worker"] not in (first_name, second_name), done["result"]["worker"]
    assert done["result"]["window"]["mean_shear_force"] > 0, done["result"]
    # It ended from a checkpoint, not from the start, and none is kept once it succeeded.
    assert int(done.get("resumed_steps", "0")) > warned_steps, done
    assert "checkpoint" not in done, done
    assert ": done, " in cluster.rubble("status", campaign, "--watch", timeout=30)


SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


def flags(p):
    for flag in ("--server", "--worker", "--client", "--sbatch-script", "--units"):
        p.add_argument(flag, required=True)
    p.add_argument("--keep", action="store_true", help="keep the temporary directories")


def setup(args):
    global ARGS
    ARGS = args
    for name in ("server", "worker", "client", "sbatch_script", "units"):
        setattr(ARGS, name, os.path.abspath(getattr(ARGS, name)))

    # SIGTERM/SIGINT/SIGHUP (ctest, Ctrl-C) unwind through the fixture's clean-up.
    def interrupted(signum, _frame):
        raise KeyboardInterrupt(f"signal {signum}")
    for s in SIGNALS:
        signal.signal(s, interrupted)


@contextlib.contextmanager
def fixture(test, tmp):
    """test_slurm gets a Cluster, stopped after it (a failure when something had to be killed);
    the other tests get the temporary directory."""
    if test is not test_slurm:
        yield (tmp,)
        return
    cluster = Cluster(tmp)
    failed = False
    try:
        yield (cluster,)
    except Skip:
        raise
    except BaseException:
        failed = True
        for name in ["server", "slurmctld", "slurmd"]:
            print(f"---- {name}.log (last lines)\n" + "\n".join(cluster.log(name).splitlines()[-25:]))
        for entry in sorted(os.listdir(tmp)):
            if entry.startswith("pilot-"):
                print(f"---- {entry} (last lines)\n" + "\n".join(read(os.path.join(tmp, entry)).splitlines()[-15:]))
        raise
    finally:
        handlers = [signal.signal(s, signal.SIG_IGN) for s in SIGNALS]  # a second signal must not cut it short
        problems = cluster.stop()
        for s, h in zip(SIGNALS, handlers):
            signal.signal(s, h)
        if problems:
            print("      cleanup:\n        " + "\n        ".join(problems), flush=True)
            if not failed:
                raise AssertionError("the clean-up had to kill processes: " + "; ".join(problems))
    print("      daemons and jobs stopped", flush=True)


if __name__ == "__main__":
    harness.main(flags, setup=setup, fixture=fixture, keep_failed=True, skip_code=SKIP)
