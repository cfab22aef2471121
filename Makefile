# scanfusion: `make demo` and `make test` work on a fresh clone (they create .venv first).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
JOBS   ?= 2

.PHONY: install demo test lint figures figures-ci bench fuzz samples clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

## demo: fuse the committed fog_static sample and print its metrics
demo: $(STAMP)
	@mkdir -p build/demo
	$(BIN)/scanfusion info data_samples/fog_static.mcap
	$(BIN)/scanfusion fuse data_samples/fog_static.mcap -o build/demo/fog_static_fused.mcap --force
	$(BIN)/scanfusion metrics build/demo/fog_static_fused.mcap --scenario fog_static -o build/demo/fog_static_metrics.csv --force
	@echo "demo output in build/demo/ (open the .mcap in Foxglove)"

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check scanfusion_cli tests experiments bench
	$(BIN)/mypy scanfusion_cli

## figures: the full experiment run (Fig. 14, 15, 19, 20, 22) into experiments/figures/
figures: $(STAMP)
	$(BIN)/python experiments/run_figures.py --out experiments/figures --jobs $(JOBS)

bench: $(STAMP)
	$(BIN)/python bench/run_bench.py --out bench/RESULTS.md

fuzz: $(STAMP)
	$(BIN)/python -m pytest -q tests/fuzz --run-fuzz

## samples: regenerate data_samples/ bit for bit
samples: $(STAMP)
	$(BIN)/python data_samples/make_samples.py

clean:
	rm -rf build .pytest_cache .mypy_cache .ruff_cache
