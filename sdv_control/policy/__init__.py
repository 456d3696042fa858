"""The learned driver, by job: the networks and their checkpoints (network), the small
reader networks (readers), the rules on top of them (rules), training from bags
(training), and the run time the node, the closed loop and the benchmark share
(runtime). docs/architecture.md draws it."""
