# The two README commands (`make demo`, `make test`) do all set-up on a fresh machine.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip --disable-pip-version-check -q
STAMP := $(VENV)/.installed
RUN_STAMP := $(VENV)/.installed-run

.PHONY: install demo demo-temporal test lint bench gpu-check waymo-env clean

# What `fsd` needs to run (the demo): torch first and pinned (the CPU wheel on this disk; a loose range would
# pull a CUDA build), then the package with its base dependencies.
$(RUN_STAMP): pyproject.toml Makefile
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install --upgrade pip
	$(PIP) install torch==2.13.0
	$(PIP) install -e .
	touch $(RUN_STAMP)

# Tests and lint add the dev tools, the viewer extra (rerun-sdk, for the recording tests), the ONNX export's
# onnx / onnxruntime (its equality tests), and av2 for the agreement tests: its evaluator's imports first, then
# av2 itself with --no-deps so that its torch requirement cannot pull a CUDA build.
$(STAMP): $(RUN_STAMP)
	$(PIP) install -e '.[dev,viewer,export]'
	$(PIP) install pandas polars joblib tqdm universal_pathlib opencv-python-headless numba
	$(PIP) install --no-deps av2==0.3.6
	touch $(STAMP)

install: $(STAMP)

# 9 minutes for the demo itself: with the installation on a fresh machine (about 1 min) `make demo` stays within 10.
demo: $(RUN_STAMP)
	$(VENV)/bin/fsd demo --out runs/demo --budget-minutes 9

demo-temporal: $(RUN_STAMP)
	$(VENV)/bin/fsd demo-temporal --out runs/demo_temporal

# CI runs `make test`: the lint checks run first, so that ruff, mypy and the layer contracts hold in CI.
test: lint
	$(PY) -m pytest -q -p no:cacheprovider

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks tools
	$(VENV)/bin/ruff format --check src tests benchmarks tools
	$(VENV)/bin/mypy
	$(VENV)/bin/lint-imports

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

# On a CUDA machine, within 8 minutes: the CUDA tests, pooling / sparse-conv / FSD-waymo timings into
# docs/benchmarks.md (tools/gpu_check.py). Without CUDA it says so and exits with status 3.
gpu-check: $(STAMP)
	$(PY) tools/gpu_check.py

# The official Waymo metric / conversion op lives in its own environment (TensorFlow pins); tests skip without it.
waymo-env: .venv-waymo/.installed
.venv-waymo/.installed:
	test -x .venv-waymo/bin/python || $(PYTHON) -m venv .venv-waymo
	.venv-waymo/bin/pip --disable-pip-version-check -q install 'tensorflow==2.13.*' numpy==1.24.3 scipy==1.10.1 \
	  'pandas<2.2' 'pyarrow<16' absl-py immutabledict 'dask[dataframe]==2023.3.1' dacite==1.8.1 scikit-learn==1.2.2
	.venv-waymo/bin/pip --disable-pip-version-check -q install --no-deps waymo-open-dataset-tf-2-12-0==1.6.7
	touch $@

clean:
	rm -rf $(VENV) runs
