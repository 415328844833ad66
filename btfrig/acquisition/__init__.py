"""btfrig.acquisition."""
