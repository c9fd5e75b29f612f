"""A small DAG of real numpy stages used to test the engine (load -> scale -> smooth -> stats (fan-in) -> finish)."""
