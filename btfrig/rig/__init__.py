"""btfrig.rig."""
