"""The reference detector client: sources, detector backends, and the uplink to PitWatch."""
