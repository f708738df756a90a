# Set-up on a fresh machine: a venv with the CPU build of torch 2.13.0 (installed first and pinned,
# so no requirement can pull a CUDA build), then this package in editable mode.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: demo test test-slow bench-quality bench-stability bench-speed bench-e2e-cpu clean

$(BIN)/.fadiv-installed: pyproject.toml setup.py fadiv_cli/models/classic/_fused.c
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test,plot,onnx]'
	touch $@

demo: $(BIN)/.fadiv-installed
	mkdir -p out
	$(BIN)/fadiv render skimage:motorcycle -t trajectories/demo.yaml -o out/demo.mp4 --overwrite

test: $(BIN)/.fadiv-installed
	$(BIN)/python -m pytest -q

test-slow: $(BIN)/.fadiv-installed
	$(BIN)/python -m pytest -q -m slow

bench-quality: $(BIN)/.fadiv-installed
	$(BIN)/fadiv bench quality --out docs/quality.md --readme README.md

bench-stability: $(BIN)/.fadiv-installed
	$(BIN)/fadiv bench stability skimage:motorcycle -t trajectories/demo.yaml --out docs/stability.md --readme README.md

bench-speed: $(BIN)/.fadiv-installed
	$(BIN)/fadiv bench speed

# The learning path on the CPU: synthetic RealEstate10k -> triplets -> paper-interp training -> eval
# (MINUTES of training; see benchmarks/bench_e2e_cpu.py for the sizes and the other options).
MINUTES ?= 14
bench-e2e-cpu: $(BIN)/.fadiv-installed
	$(BIN)/python benchmarks/bench_e2e_cpu.py --minutes $(MINUTES)

clean:
	rm -rf $(VENV) out *.egg-info
