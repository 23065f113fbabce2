# One command each for the two things a newcomer wants: `make demo` and `make test`.
# Both set up what is missing (system package, venv, pinned installs) and skip what is done, so a
# second run goes straight to the job. `make -n demo` shows what would run.

PYTHON ?= python3
VENV ?= .venv
# The CPU build of torch. On this project's machines `pip install torch==2.13.0` finds a CPU wheel
# locally; on another machine plain PyPI gives the multi-GB CUDA build, so pass
#   make demo TORCH_PIP_ARGS="--index-url https://download.pytorch.org/whl/cpu"
# (or leave it empty on a GPU machine to get the CUDA build).
TORCH_PIP_ARGS ?=
# bpy serves only the Blender import and its tests; `make test BLENDER=0` leaves it out (those tests skip).
BLENDER ?= 1
# Extra pytest arguments, e.g. PYTEST_ARGS='-m "not slow"'.
PYTEST_ARGS ?=
DEMO_OUT ?= out/demo
APT_PACKAGES ?= libosmesa6

BIN := $(VENV)/bin
# Root needs no sudo (CI, containers); anyone else does for apt-get.
SUDO := $(if $(filter 0,$(shell id -u)),,sudo)
# Keyed on pyproject.toml's content: a changed dependency list re-installs, an unchanged one is skipped.
KEY := $(shell cat pyproject.toml 2>/dev/null | sha256sum | cut -c1-16)
STAMP := $(VENV)/.permo-installed-$(KEY)
BPY_STAMP := $(VENV)/.permo-bpy-5.0.1
TRACKEVAL_STAMP := $(VENV)/.permo-trackeval-1.3.0
QC_OPENDRIVE_STAMP := $(VENV)/.permo-qc-opendrive-1.0.0

.PHONY: demo test setup system-packages blender clean-stamps

demo: setup
	@mkdir -p $(DEMO_OUT)
	$(BIN)/permo-capture --demo --out $(DEMO_OUT)/scene.usd --report $(DEMO_OUT)/report.json --overwrite

test: setup $(if $(filter 1,$(BLENDER)),blender)
	@set +e; $(BIN)/python -m pytest -q $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests; that is a failure" >&2; exit 1; fi; \
	exit $$rc

setup: system-packages $(STAMP) $(TRACKEVAL_STAMP) $(QC_OPENDRIVE_STAMP)

# libosmesa6 gives exact (not anti-aliased) label renders; apt-get runs only for a missing package.
system-packages:
	@missing=; for p in $(APT_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then $(SUDO) apt-get update && $(SUDO) apt-get install -y $$missing; fi

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# torch first and pinned: an unpinned `torch` pulled in by the project would be the CUDA build.
$(STAMP): | $(BIN)/python
	$(BIN)/pip install torch==2.13.0 $(TORCH_PIP_ARGS)
	$(BIN)/pip install -e '.[dev,batch]'
	@rm -f $(VENV)/.permo-installed-*
	@touch $@

# bpy pins numpy<2, which the rest of the stack cannot use: --no-deps installs it beside numpy 2 (this
# is why it is no pip extra: `pip install .[blender]` would have to resolve that pin and fail).
blender: $(BPY_STAMP)

$(BPY_STAMP): $(STAMP)
	$(BIN)/pip install --no-deps bpy==5.0.1
	@touch $@

# TrackEval (the KITTI protocol of `permo eval track --kitti-detections`) declares opencv-python, which
# would clash with opencv-python-headless; the parts used need only numpy and scipy, hence --no-deps.
$(TRACKEVAL_STAMP): $(STAMP)
	$(BIN)/pip install --no-deps trackeval==1.3.0
	@touch $@

# The ASAM OpenDRIVE checker (the tests check every written .xodr with it) pins numpy<2 although it runs
# under numpy 2; its other dependencies come with the dev extra, hence --no-deps.
$(QC_OPENDRIVE_STAMP): $(STAMP)
	$(BIN)/pip install --no-deps asam-qc-opendrive==1.0.0
	@touch $@

clean-stamps:
	rm -f $(VENV)/.permo-installed-* $(BPY_STAMP) $(TRACKEVAL_STAMP) $(QC_OPENDRIVE_STAMP)
