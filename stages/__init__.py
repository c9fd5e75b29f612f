"""Processing stages of the EgoZero pipeline (one module each)."""
