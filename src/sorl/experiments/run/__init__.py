"""How a grid trains: the grid loop, its backends (local processes, Ray) and workers, the
results directory and its manifest, time budgets, carried checkpoints and commits."""
