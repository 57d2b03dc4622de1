# Shortcuts for those who have make; each calls dev.py, which sets up .venv on first use.
.PHONY: demo test lint
demo:
	python3 dev.py demo
test:
	python3 dev.py test
lint:
	python3 dev.py lint
