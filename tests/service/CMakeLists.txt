# Service tests (real server processes on loopback, Python client from the .proto): being written.
