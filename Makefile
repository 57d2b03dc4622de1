# Shortcuts for those who have make; each calls dev.py, which sets up .venv on first use.
# `make bench` runs the performance suite (a few minutes), `make accuracy` the 10-seed accuracy report,
# `make fuzz` each fuzz target for FUZZ_SECONDS (default 600) each.
.PHONY: demo test test-vcan lint bench accuracy tune-validation field-budget fuzz
FUZZ_SECONDS ?= 600
demo:
	python3 dev.py demo
test:
	python3 dev.py test
test-vcan:
	python3 dev.py test-vcan
lint:
	python3 dev.py lint
fuzz:
	python3 dev.py fuzz $(FUZZ_SECONDS)
bench:
	python3 dev.py hil bench
accuracy:
	python3 dev.py hil accuracy -n 10

tune-validation:
	python3 dev.py python -m hil.cli.tune_validation
field-budget:
	python3 dev.py python -m hil.cli.field_budget
