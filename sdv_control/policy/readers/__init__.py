"""The small reader networks that read one thing from the camera for a rule: the traffic
light (lamp), the stop sign (stop_sign), the named building and the turns a junction
offers (landmark), and their shared checkpoint format (checkpoint)."""
