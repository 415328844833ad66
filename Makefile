# The README's quick start: `make demo` (a complete simulated measurement to a BTF
# file and a report) and `make test`. Both set up what they need first.
.PHONY: setup demo test bench
setup:
	./tools/setup.sh
demo: setup
	.venv/bin/btfrig demo --out demo-out
test: setup
	.venv/bin/python -m pytest -q --durations=25
bench: setup
	for b in benchmarks/*.py; do .venv/bin/python $$b || exit 1; done
