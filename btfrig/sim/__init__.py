"""btfrig.sim."""
