"""The codes embrun is timed against, each run headless in its own process."""


class PeerMissing(RuntimeError):
    """A peer is not installed or not found; the message says how to get it (benchmarks exit 2)."""
