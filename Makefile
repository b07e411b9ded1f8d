# Two entry points for a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
RUN_STAMP := $(VENV)/.stamp-run
DEV_STAMP := $(VENV)/.stamp-dev
TORCH_PIN := torch==2.13.0

.PHONY: demo test test-all venv dev clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# torch first: a bare requirement could pull a multi-GB CUDA build. Then the training kernels are
# compiled once (ibg/warm.py, ~20 s), so that the first fit does not compile them itself (+~130 MB).
$(RUN_STAMP): $(BIN)/python pyproject.toml
	@$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/python -m pip install --quiet "$(TORCH_PIN)"
	$(BIN)/python -m pip install --quiet -e .
	$(BIN)/python -m ibg.warm
	@touch $@

$(DEV_STAMP): $(RUN_STAMP)
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	@touch $@

venv: $(RUN_STAMP)
dev: $(DEV_STAMP)

demo: $(RUN_STAMP)
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(BIN)/ibg demo --out runs/demo

# pytest exits 5 when it collected nothing: that is a failure, not a pass.
# The notebooks run top to bottom too, in smoke mode (tiny configs), executed by nbmake.
test: $(DEV_STAMP)
	@MUJOCO_GL=$${MUJOCO_GL:-egl} $(BIN)/python -m pytest -q; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests" >&2; exit 1; fi; [ $$rc -eq 0 ] || exit $$rc; \
	MUJOCO_GL=$${MUJOCO_GL:-egl} IBG_NOTEBOOK_SMOKE=1 $(BIN)/python -m pytest -q -p no:cacheprovider \
	  --nbmake --nbmake-timeout=900 notebooks

test-all: $(DEV_STAMP)
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(BIN)/python -m pytest -q -m ""

clean:
	rm -rf $(VENV)
