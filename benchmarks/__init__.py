"""Benchmarks reached through ``swarmplan bench NAME``; each prints one JSON object."""
