"""The point policy (EgoZero's closed-loop transformer), its trainer and its inference-time aggregation."""
