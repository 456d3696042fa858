"""The policy at run time: its configuration (config), the per-frame runner the node, the
closed loop and the benchmark share (runner), the ROS node (policy_node) and the
inference benchmark (inference_bench)."""
