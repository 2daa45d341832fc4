"""The client: a gRPC channel to a rubble-server with the client token, and what it answers as
pandas DataFrames (see rubble/__init__.py and docs/python.md)."""
import datetime
import hashlib
import os
import shutil
import subprocess
import tempfile

import grpc
import pandas as pd
from google.protobuf import json_format

from .v1 import rubble_pb2 as pb
from .v1 import rubble_pb2_grpc as rpc

DEFAULT_SERVER = "127.0.0.1:50051"
STATES = ("waiting", "queued", "running", "succeeded", "failed", "cancelled")
KINDS = ("packing", "shear")


# ---- errors ---------------------------------------------------------------------------------

class RubbleError(Exception):
    """An error from the server or the connection. `code` is the grpc.StatusCode, `details` the
    server's own message."""

    code = None

    def __init__(self, message, details=""):
        super().__init__(message)
        self.details = details


def _error_class(code):
    name = "".join(part.capitalize() for part in code.name.split("_"))
    return type(name, (RubbleError,), {"code": code, "__doc__": f"The server answered {code.name}."})


_BY_CODE = {code: _error_class(code) for code in grpc.StatusCode if code != grpc.StatusCode.OK}
Aborted = _BY_CODE[grpc.StatusCode.ABORTED]
AlreadyExists = _BY_CODE[grpc.StatusCode.ALREADY_EXISTS]
Cancelled = _BY_CODE[grpc.StatusCode.CANCELLED]
DeadlineExceeded = _BY_CODE[grpc.StatusCode.DEADLINE_EXCEEDED]
FailedPrecondition = _BY_CODE[grpc.StatusCode.FAILED_PRECONDITION]
Internal = _BY_CODE[grpc.StatusCode.INTERNAL]
InvalidArgument = _BY_CODE[grpc.StatusCode.INVALID_ARGUMENT]
NotFound = _BY_CODE[grpc.StatusCode.NOT_FOUND]
PermissionDenied = _BY_CODE[grpc.StatusCode.PERMISSION_DENIED]
ResourceExhausted = _BY_CODE[grpc.StatusCode.RESOURCE_EXHAUSTED]
Unauthenticated = _BY_CODE[grpc.StatusCode.UNAUTHENTICATED]
Unavailable = _BY_CODE[grpc.StatusCode.UNAVAILABLE]
Unimplemented = _BY_CODE[grpc.StatusCode.UNIMPLEMENTED]
Unknown = _BY_CODE[grpc.StatusCode.UNKNOWN]


def _choice(name, value, allowed):
    if value is None:
        return None
    if not isinstance(value, str) or value.lower() not in allowed:
        raise ValueError(f"{name} = {value!r} is not one of {', '.join(allowed)}")
    return value.lower()


# ---- the connection -------------------------------------------------------------------------

def connect(server=None, token_file=None, tls_ca=None, timeout=30.0, cli=None):
    """A Client of the rubble-server at `server` ("HOST:PORT"; default $RUBBLE_SERVER or
    127.0.0.1:50051), authenticated with the client token in `token_file` (default
    $RUBBLE_TOKEN_FILE), over TLS verified against the PEM roots in `tls_ca` (default
    $RUBBLE_TLS_CA; unset: plaintext, for loopback). Waits up to `timeout` s for the server and
    raises rubble.Unavailable if it does not answer. `cli` is the `rubble` executable that
    expands campaign files for submit() (default $RUBBLE_CLI, the build's, or `rubble` on PATH)."""
    return Client(server, token_file, tls_ca, timeout, cli)


class Client:
    """A connection to one rubble-server. Every call takes at most `timeout` seconds."""

    def __init__(self, server=None, token_file=None, tls_ca=None, timeout=30.0, cli=None):
        self.server = server or os.environ.get("RUBBLE_SERVER") or DEFAULT_SERVER
        host, sep, port = self.server.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"server = {self.server!r} is not HOST:PORT")
        if not (isinstance(timeout, (int, float)) and timeout > 0):
            raise ValueError(f"timeout = {timeout!r} s must be a positive number of seconds")
        self.timeout = float(timeout)
        token_file = token_file or os.environ.get("RUBBLE_TOKEN_FILE")
        self._metadata = []
        if token_file:
            with open(token_file) as f:  # FileNotFoundError names the path
                token = f.read().strip()
            if not token:
                raise ValueError(f"token_file = {token_file!r} is empty")
            self._metadata = [("authorization", f"Bearer {token}")]
        tls_ca = tls_ca or os.environ.get("RUBBLE_TLS_CA")
        if tls_ca:
            with open(tls_ca, "rb") as f:
                credentials = grpc.ssl_channel_credentials(root_certificates=f.read())
            self._channel = grpc.secure_channel(self.server, credentials)
        else:
            self._channel = grpc.insecure_channel(self.server)
        self._campaigns = rpc.CampaignServiceStub(self._channel)
        self._runs = rpc.RunServiceStub(self._channel)
        self._cli = cli
        try:
            grpc.channel_ready_future(self._channel).result(timeout=self.timeout)
        except grpc.FutureTimeoutError:
            self._channel.close()
            raise Unavailable(f"the rubble-server at {self.server} did not answer within {self.timeout:g} s "
                              "(is it running, and is the address right?)") from None

    def close(self):
        self._channel.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _call(self, what, method, request):
        try:
            return method(request, metadata=self._metadata, timeout=self.timeout)
        except grpc.RpcError as e:
            raise self._error(what, e) from None

    def _error(self, what, e):
        cls = _BY_CODE.get(e.code(), Unknown)
        details = e.details() or ""
        if e.code() == grpc.StatusCode.UNAVAILABLE:
            return cls(f"{what}: the rubble-server at {self.server} is not reachable ({details})", details)
        return cls(f"{what}: {details}", details)

    # ---- campaigns ------------------------------------------------------------------------

    def submit(self, path):
        """Expands the campaign file `path` (TOML, docs/client.md) with the `rubble` CLI and submits
        it; returns its Campaign. Idempotent: the same file again changes nothing
        (Campaign.created is then False). A file the CLI refuses raises InvalidArgument with its
        message, and nothing reaches the server."""
        if not os.path.isfile(path):
            raise FileNotFoundError(f"campaign file {path!r} does not exist")
        p = subprocess.run([self._rubble_cli(), "submit", path, "--dry-run", "--spec-json"], capture_output=True,
                           text=True, timeout=120)
        if p.returncode != 0:
            message = p.stderr.strip() or f"rubble submit --dry-run exited {p.returncode}"
            raise InvalidArgument(f"submit {path}: {message}", message)
        spec = json_format.Parse(p.stdout, pb.CampaignSpec())
        r = self._call(f"submit {path}", self._campaigns.SubmitCampaign, pb.SubmitCampaignRequest(spec=spec))
        c = Campaign(self, r.campaign)
        c.created, c.new_runs = r.created, r.new_runs
        return c

    def _rubble_cli(self):
        here = os.path.dirname(os.path.abspath(__file__))
        for candidate in (self._cli, os.environ.get("RUBBLE_CLI"),
                          os.path.join(here, "..", "..", "..", "build", "rubble"), shutil.which("rubble")):
            if candidate and os.access(candidate, os.X_OK):
                return candidate
        raise FileNotFoundError("the rubble CLI (which expands campaign files) was not found: pass cli= to "
                                "rubble.connect or set RUBBLE_CLI")

    def campaigns(self):
        """Every campaign on the server, newest first, as a DataFrame (one row per campaign)."""
        rows, token = [], ""
        while True:
            r = self._call("campaigns", self._campaigns.ListCampaigns,
                           pb.ListCampaignsRequest(page_size=1000, page_token=token))
            rows += [_campaign_row(c) for c in r.campaigns]
            token = r.next_page_token
            if not token:
                break
        return pd.DataFrame(rows, columns=_CAMPAIGN_COLUMNS)

    def campaign(self, campaign_id):
        """The campaign `campaign_id` (NotFound if there is none)."""
        if not isinstance(campaign_id, str) or not campaign_id:
            raise ValueError(f"campaign id {campaign_id!r} must be a non-empty string")
        return Campaign(self, self._call(f"campaign {campaign_id}", self._campaigns.GetCampaign,
                                         pb.GetCampaignRequest(id=campaign_id)))

    def analysis(self, campaign):
        """The campaign's analysis as DataFrames: "configurations" (S̄, Sᵐ, τ̄_R, τ_Rᵐ and breakage
        over packings per configuration), "mohr_coulomb", "strength_effect" and
        "box_length_effect" (one row per fit)."""
        campaign = _id_of(campaign)
        a = self._call(f"analysis of {campaign}", self._campaigns.GetAnalysis, pb.GetAnalysisRequest(id=campaign))
        return _analysis_frames(a)

    # ---- runs -----------------------------------------------------------------------------

    def runs(self, campaign=None, state=None, kind=None, configuration=None):
        """Runs as a DataFrame, one row per run, the columns of `rubble runs --format csv` with
        their units in the names. `state` one of waiting, queued, running, succeeded, failed,
        cancelled; `kind` packing or shear; None: any."""
        state = _choice("state", state, STATES)
        kind = _choice("kind", kind, KINDS)
        request = pb.ListRunsRequest(campaign_id=_id_of(campaign) if campaign is not None else "",
                                     configuration=configuration or "", page_size=1000)
        if state:
            request.state = pb.RunState.Value("RUN_STATE_" + state.upper())
        if kind:
            request.kind = pb.JobKind.Value("JOB_KIND_" + kind.upper())
        rows = []
        while True:
            r = self._call("runs", self._runs.ListRuns, request)
            rows += [_run_row(x) for x in r.runs]
            if not r.next_page_token:
                break
            request.page_token = r.next_page_token
        return pd.DataFrame(rows, columns=[_with_unit(c) for c in RUN_COLUMNS])

    def fetch(self, run, path):
        """Downloads the HDF5 file of the run `run` (an id) to `path`, checks its SHA-256 against
        the server's, and returns the path. Written to a temporary file beside `path` first."""
        if not isinstance(run, str) or not run:
            raise ValueError(f"run id {run!r} must be a non-empty string")
        directory = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(directory):
            raise FileNotFoundError(f"the directory of {path!r} does not exist")
        fd, temporary = tempfile.mkstemp(prefix=".rubble-fetch-", dir=directory)
        digest, size, expected = hashlib.sha256(), 0, None
        try:
            with os.fdopen(fd, "wb") as f:
                try:
                    for chunk in self._runs.DownloadArtifact(pb.DownloadArtifactRequest(run_id=run),
                                                             metadata=self._metadata, timeout=max(self.timeout, 600)):
                        f.write(chunk.data)
                        digest.update(chunk.data)
                        size += len(chunk.data)
                        expected = (chunk.sha256, chunk.total_size)
                except grpc.RpcError as e:
                    raise self._error(f"fetch {run}", e) from None
            if expected is None or digest.hexdigest() != expected[0] or size != expected[1]:
                raise Internal(f"fetch {run}: the file arrived damaged ({size} bytes, SHA-256 {digest.hexdigest()}; "
                               f"the server says {expected})")
            os.replace(temporary, path)
        finally:
            if os.path.exists(temporary):
                os.remove(temporary)
        return path

    def series(self, run):
        """The δ-sampled series of a run (its HDF5 /series, read with h5py) as a DataFrame, one
        row per sample, each column named with its unit ("shear_force [N]")."""
        return self._read_run(run, "series")

    def breakage(self, run):
        """The breakage events of a run (its HDF5 /breakage) as a DataFrame, one row per event;
        2-vectors split into _x and _y columns."""
        return self._read_run(run, "breakage")

    def _read_run(self, run, group):
        import h5py
        with tempfile.TemporaryDirectory(prefix="rubble-run-") as tmp:
            path = self.fetch(run, os.path.join(tmp, "run.h5"))
            with h5py.File(path, "r") as f:
                if group not in f:
                    return pd.DataFrame()
                columns = {}
                for name, d in f[group].items():
                    if not isinstance(d, h5py.Dataset):
                        continue
                    values = d[()]
                    unit = d.attrs.get("unit", "1")
                    unit = unit.decode() if isinstance(unit, bytes) else str(unit)
                    if values.ndim == 2:
                        for k, axis in enumerate("xyz"[:values.shape[1]]):
                            columns[f"{name}_{axis} [{unit}]"] = values[:, k]
                    else:
                        columns[f"{name} [{unit}]"] = values
                return pd.DataFrame(columns)


class Campaign:
    """A campaign on the server: id, name, state and counts as of the last call."""

    def __init__(self, client, message):
        self._client = client
        self._update(message)
        self.created = None
        self.new_runs = None

    def _update(self, c):
        self.id = c.id
        self.name = c.name
        self.state = pb.CampaignState.Name(c.state).replace("CAMPAIGN_STATE_", "").lower()
        self._message = c

    def __repr__(self):
        return f"<rubble.Campaign {self.id} {self.name!r} {self.state}>"

    def status(self):
        """Progress now: {"id", "name", "state", "shear_runs": {state: count, ..., "total"},
        "packings": {...}, "runs_per_hour", "eta_seconds" (None when unknown), "lost_steps",
        "resumed_steps"} — the numbers of `rubble status`."""
        client = self._client
        stream = client._campaigns.WatchCampaign(pb.WatchCampaignRequest(id=self.id, interval_ms=100),
                                                 metadata=client._metadata, timeout=client.timeout)
        try:
            progress = next(iter(stream))
        except grpc.RpcError as e:
            raise client._error(f"status of {self.id}", e) from None
        finally:
            stream.cancel()
        self._update(progress.campaign)
        c = progress.campaign
        counts = lambda k: {s: getattr(k, s) for s in STATES + ("total",)}  # noqa: E731
        return {"id": c.id, "name": c.name, "state": self.state, "shear_runs": counts(c.shear_runs),
                "packings": counts(c.packings), "runs_per_hour": progress.runs_per_hour,
                "eta_seconds": progress.eta_seconds if progress.eta_seconds >= 0 else None,
                "lost_steps": c.lost_steps, "resumed_steps": c.resumed_steps}

    def runs(self, state=None, kind=None, configuration=None):
        """This campaign's runs (Client.runs)."""
        return self._client.runs(campaign=self.id, state=state, kind=kind, configuration=configuration)

    def analysis(self):
        """This campaign's analysis (Client.analysis)."""
        return self._client.analysis(self.id)


def _id_of(campaign):
    if isinstance(campaign, Campaign):
        return campaign.id
    if not isinstance(campaign, str) or not campaign:
        raise ValueError(f"campaign {campaign!r} must be a campaign id or a rubble.Campaign")
    return campaign


# ---- rows -----------------------------------------------------------------------------------

UNITS = {
    "mean_shear_force": "N", "max_shear_force": "N", "mean_shear_resistance": "Pa", "max_shear_strength": "Pa",
    "porosity": "1", "porosity_consolidated": "1", "dilation": "m", "wall_time": "s",
    "checkpoint_shear_displacement": "m", "box_length": "m", "pressure": "Pa", "cohesion": "Pa",
    "cohesion_se": "Pa", "friction_angle": "deg", "friction_angle_se": "deg", "c0": "Pa", "c0_se": "Pa",
    "block_width": "m",
}

RUN_COLUMNS = [
    "run_id", "campaign_id", "configuration", "group", "kind", "packing_seed", "packing_id", "state", "attempts",
    "max_attempts", "mean_shear_force", "max_shear_force", "mean_shear_resistance", "max_shear_strength",
    "breakage_events", "breakage_events_before_shearing", "breakage_events_during_shearing", "initial_particles",
    "final_particles", "porosity", "porosity_consolidated", "dilation", "wall_time", "preset", "worker", "error",
    "checkpoint_steps", "checkpoint_shear_displacement", "resumed_steps", "lost_steps"]

_CAMPAIGN_COLUMNS = ["id", "name", "state", "configurations", "packing_seeds", "shear_runs", "succeeded", "failed",
                     "running", "queued", "cancelled", "created", "finished"]


def _with_unit(name, units=UNITS):
    return f"{name} [{units[name]}]" if name in units else name


def _time(ts):
    if ts.seconds == 0 and ts.nanos == 0:
        return pd.NaT
    return pd.Timestamp(ts.ToDatetime(tzinfo=datetime.timezone.utc))


def _campaign_row(c):
    k = c.shear_runs
    return [c.id, c.name, pb.CampaignState.Name(c.state).replace("CAMPAIGN_STATE_", "").lower(),
            c.configuration_count, c.packing_seed_count, k.total, k.succeeded, k.failed, k.running, k.queued,
            k.cancelled, _time(c.created), _time(c.finished)]


def _run_row(r):
    x, w = r.result, r.result.window
    split = x.HasField("breakage_events_before_shearing") and x.HasField("breakage_events_during_shearing")
    checkpoint = r.HasField("checkpoint")
    return [r.id, r.campaign_id, r.configuration, r.group, pb.JobKind.Name(r.kind).replace("JOB_KIND_", "").lower(),
            r.packing_seed, r.packing_id, pb.RunState.Name(r.state).replace("RUN_STATE_", "").lower(), r.attempts,
            r.max_attempts, w.mean_shear_force, w.max_shear_force, w.mean_shear_resistance, w.max_shear_strength,
            x.breakage_events, x.breakage_events_before_shearing if split else None,
            x.breakage_events_during_shearing if split else None, x.initial_particles, x.final_particles, x.porosity,
            x.porosity_consolidated, x.dilation, x.wall_time, x.preset, x.worker, r.error,
            r.checkpoint.steps if checkpoint else None, r.checkpoint.shear_displacement if checkpoint else None,
            r.resumed_steps, r.lost_steps]


def _analysis_frames(a):
    conf = []
    quantities = ["mean_shear_force", "max_shear_force", "mean_shear_resistance", "max_shear_strength",
                  "breakage_events", "breakage_events_before_shearing", "breakage_events_during_shearing"]
    stat_units = {"breakage_events": "events", "breakage_events_before_shearing": "events",
                  "breakage_events_during_shearing": "events"}
    for c in a.configurations:
        row = {"configuration": c.configuration, "group": c.group, "size": c.size, "box_length [m]": c.box_length,
               "pressure [Pa]": c.pressure, "cohesion [Pa]": c.cohesion, "succeeded": c.succeeded}
        for q in quantities:
            s = getattr(c, q)
            unit = UNITS.get(q) or stat_units[q]
            row[f"{q}_mean [{unit}]"] = s.mean
            row[f"{q}_sd [{unit}]"] = s.sd
            row[f"{q}_n"] = s.n
        conf.append(row)
    mc = [{"key": f.key, "quantity": f.quantity, "points": f.points, "cohesion [Pa]": f.cohesion,
           "cohesion_se [Pa]": f.cohesion_se, "friction_angle [deg]": f.friction_angle,
           "friction_angle_se [deg]": f.friction_angle_se, "r_squared": f.r_squared,
           "configurations": list(f.configurations)} for f in a.mohr_coulomb]
    se = [{"key": f.key, "quantity": f.quantity, "points": f.points, "a": f.a, "b": f.b, "b_se": f.b_se,
           "c0 [Pa]": f.c0, "c0_se [Pa]": f.c0_se, "converged": f.converged, "cohesion [Pa]": list(f.cohesion),
           "normalised": list(f.normalised)} for f in a.strength_effect]
    bl = []
    for f in a.box_length_effect:
        row = {"key": f.key, "quantity": f.quantity, "points": f.points, "block_width [m]": f.block_width,
               "box_length [m]": list(f.box_length), "x": list(f.x), "cohesion [Pa]": list(f.cohesion),
               "friction_angle [deg]": list(f.friction_angle)}
        if f.HasField("cohesion_fit"):
            g = f.cohesion_fit
            row.update({"a [Pa]": g.a, "a_se [Pa]": g.a_se, "b [Pa]": g.b, "b_se [Pa]": g.b_se, "k": g.k,
                        "k_se": g.k_se, "converged": g.converged})
        if f.HasField("friction_fit"):
            g = f.friction_fit
            row.update({"friction_intercept [deg]": g.intercept, "friction_slope [deg]": g.slope,
                        "friction_r_squared": g.r_squared})
        bl.append(row)
    frame = lambda rows, cols: pd.DataFrame(rows, columns=cols) if not rows else pd.DataFrame(rows)  # noqa: E731
    return {
        "configurations": frame(conf, ["configuration", "group", "size", "box_length [m]", "pressure [Pa]",
                                       "cohesion [Pa]", "succeeded"]),
        "mohr_coulomb": frame(mc, ["key", "quantity", "points", "cohesion [Pa]", "cohesion_se [Pa]",
                                   "friction_angle [deg]", "friction_angle_se [deg]", "r_squared"]),
        "strength_effect": frame(se, ["key", "quantity", "points", "a", "b", "b_se", "c0 [Pa]", "c0_se [Pa]",
                                      "converged"]),
        "box_length_effect": frame(bl, ["key", "quantity", "points", "block_width [m]"]),
    }

