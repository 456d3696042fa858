"""The live view in Foxglove: what is drawn (scene), node `viewer` (viewer_node) and a
snapshot of what a Foxglove client receives (live_view_snapshot)."""
