"""Telemetry: the message schema and codec (pure) and the ZeroMQ adapters."""
