"""btfrig.postprocess."""
