"""sdv_bench."""
