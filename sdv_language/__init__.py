"""sdv_language."""
