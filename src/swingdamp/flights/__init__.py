"""The flights: identification, damping (decided sans I/O by damping_loop), re-identification."""
