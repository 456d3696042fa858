"""Episode bags as a dataset: writing them (bag_io) and reading them back for training
(dataset). Depends on sdv_sim alone, so training code in sdv_perception and sdv_control
can import it without pulling in the benchmark or the demo (sdv_bench)."""
