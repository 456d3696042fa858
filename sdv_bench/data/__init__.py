"""Datasets from the running graph: collection (`sdv-collect`, expert and on-policy),
node `recorder`, replay (`sdv-replay`), the dataset's statistics and checks
(`sdv-dataset-stats`) and the collection / reader benchmark (`sdv-dataset-bench`)."""
