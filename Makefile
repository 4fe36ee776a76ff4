# oxe-pipeline: one entry point per job. `make demo` and `make test` set themselves up.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
UV     := $(VENV)/bin/uv
STAMP  := $(VENV)/.installed
LEROBOT_STAMP := $(VENV)/lerobot/.installed
DEMO_OUT ?= demo_out
TORCH  ?= torch==2.13.0
# Keep TensorFlow quiet and off any GPU; JAX trains on whatever is there.
export TF_CPP_MIN_LOG_LEVEL ?= 2
export PYTHONUNBUFFERED := 1

.PHONY: setup test demo bench lint docs clean

setup: $(STAMP) $(LEROBOT_STAMP)

$(STAMP): requirements.lock pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check uv
	$(UV) pip install --python $(PY) --quiet --compile-bytecode -r requirements.lock
	$(PY) -m pip install --quiet --disable-pip-version-check $(TORCH)  # the [torch] extra, by pip: the CPU build on disk (uv would fetch a CUDA one)
	$(UV) pip install --python $(PY) --quiet --no-deps -e .
	$(UV) pip install --python $(PY) --quiet --compile-bytecode 'av==15.1.0'  # the [lerobot] extra
	touch $(STAMP)

$(LEROBOT_STAMP): scripts/setup_lerobot_venv.sh | $(STAMP)
	bash scripts/setup_lerobot_venv.sh $(PYTHON) $(VENV)/lerobot

test: $(STAMP) $(LEROBOT_STAMP)
	$(PY) -m pytest -n 2 --dist load -q --durations=25

demo: $(STAMP)
	$(VENV)/bin/oxe demo --out $(DEMO_OUT)

bench: $(STAMP)
	$(PY) -m benchmarks.run $(BENCH)

lint: $(STAMP)
	$(VENV)/bin/ruff check oxe_pipeline standardizers mixtures octo_train tests scripts benchmarks
	$(VENV)/bin/ruff format --check oxe_pipeline standardizers mixtures octo_train tests scripts benchmarks

# the generated pages: the datasets (from the registry) and the CLI reference (from the commands)
docs: $(STAMP)
	$(VENV)/bin/oxe datasets --markdown > docs/datasets.md.tmp && mv docs/datasets.md.tmp docs/datasets.md
	$(PY) -m oxe_pipeline.app.cli_doc > docs/cli.md.tmp && mv docs/cli.md.tmp docs/cli.md

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache
