# The two commands of the README: `make train` (the main job) and `make test` (the test suite).
# Both do all set-up on a fresh Debian machine (scripts/setup.sh is idempotent).
.PHONY: setup train test lint bench

setup:
	scripts/setup.sh

train:
	scripts/train-main.sh

test: setup
	.venv/bin/ruff check .
	.venv/bin/python -m pytest -q -ra

lint:
	.venv/bin/ruff check .

bench: setup
	.venv/bin/python benchmarks/train_throughput.py
	.venv/bin/python benchmarks/torcs_env.py
