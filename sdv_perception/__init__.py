"""sdv_perception."""
