"""embrun."""
