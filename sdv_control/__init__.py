"""sdv_control."""
