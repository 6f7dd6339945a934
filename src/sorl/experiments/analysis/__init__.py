"""What the runs show: reading a results directory, per-run metrics, statistics across seeds
(unpaired, survival and paired) and the claims' verdicts."""
