# End-to-end tests (server + rubble-worker + rubble client): being written.
