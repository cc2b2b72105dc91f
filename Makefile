# The asset root: real third-party test meshes live outside the repository (never copied into it).
MORPH_ASSETS ?= $(abspath ../shared/meshes)
export MORPH_ASSETS
PY := .venv/bin/python

.PHONY: setup test demo bench clean

setup:
	python3 -m venv .venv
	.venv/bin/pip install -e '.[test]'

test:
	$(PY) -m pytest -q -n auto --maxprocesses=4

demo:
	$(PY) -m morph.cli demo -o out/demo

bench:
	$(PY) benchmarks/bench_fit.py

clean:
	rm -rf out .pytest_cache
