"""evaluate: simulation runs, the benchmark, NGSIM validation, plots and reports."""
