"""The ZeroMQ evaluation service: protocol v1 (docs/protocol.md) over one ROUTER socket."""
