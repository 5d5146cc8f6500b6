"""Simulated radar worlds. `simple_world`: a street of facades and poles with a known trajectory (tests, demo
fallback when no real recording is present)."""
