"""What every layer of sdv uses and none owns: the command-line helpers (cli: one-line
errors, localhost discovery; arguments: argparse types), the ROS graph's plumbing
(ros_graph: every topic's QoS by role, the in-process graph; node_main: a node's main with
one-line refusals and --help) and JSON that cannot raise (safe_json). The bottom layer:
it imports no other sdv package."""
