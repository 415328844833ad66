"""btfrig.compress."""
