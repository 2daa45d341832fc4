"""rubble from Python: campaigns, runs, fits and run files of a rubble-server (docs/python.md).

    import rubble
    server = rubble.connect("127.0.0.1:50051", token_file="client.token")
    campaign = server.submit("client/campaigns/demo.toml")
    campaign.status()                      # runs by state, throughput, ETA
    runs = server.runs(campaign=campaign.id, state="succeeded")   # a pandas DataFrame
    fits = server.analysis(campaign.id)    # DataFrames: configurations, mohr_coulomb, ...
    s = server.series(runs["run_id"][0])   # the run's δ-sampled series, read from its HDF5 file

Units are in the column names ("mean_shear_force [N]"). Errors from the server are raised as
exceptions named after their gRPC status (rubble.NotFound, rubble.InvalidArgument,
rubble.Unavailable, ...), all subclasses of rubble.RubbleError, with the server's message.

The generated gRPC stubs (rubble.v1) come from the build (build/proto/python); the package finds
them beside it in the repository, or where RUBBLE_STUBS points.
"""
import os as _os

# rubble.v1 (the generated stubs) lives in the build tree: make it a subpackage of this one.
_here = _os.path.dirname(_os.path.abspath(__file__))
_stubs = _os.environ.get("RUBBLE_STUBS") or _os.path.join(_here, "..", "..", "..", "build", "proto", "python")
_stubs_package = _os.path.join(_os.path.abspath(_stubs), "rubble")
if _os.path.isdir(_stubs_package) and _stubs_package not in __path__:
    __path__.append(_stubs_package)

from ._client import (  # noqa: E402
    Aborted, AlreadyExists, Campaign, Cancelled, Client, DeadlineExceeded, FailedPrecondition, Internal,
    InvalidArgument, NotFound, PermissionDenied, ResourceExhausted, RubbleError, Unauthenticated, Unavailable,
    Unimplemented, Unknown, connect,
)

__all__ = [
    "connect", "Client", "Campaign", "RubbleError", "Aborted", "AlreadyExists", "Cancelled", "DeadlineExceeded",
    "FailedPrecondition", "Internal", "InvalidArgument", "NotFound", "PermissionDenied", "ResourceExhausted",
    "Unauthenticated", "Unavailable", "Unimplemented", "Unknown",
]
