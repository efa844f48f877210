# The README's two commands: `make demo` (the main job) and `make test` (the whole suite).
# Both create .venv when it is missing and install the project with its pinned dependencies.
VENV ?= .venv
PYTHON ?= python3.11
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
PIP_FLAGS ?= -q
# torch==2.13.0 from PyPI is the CUDA build (several GB) unless pip finds a CPU build (as on
# the CI machine); `make TORCH_INDEX=https://download.pytorch.org/whl/cpu demo` takes the CPU one.
TORCH_INDEX ?=

TF2 := $(VENV)/.tf2_msgs-stamp

.PHONY: demo test lint install clean tf2_msgs

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(if $(TORCH_INDEX),$(PY) -m pip install $(PIP_FLAGS) --index-url $(TORCH_INDEX) torch==2.13.0)
	$(PY) -m pip install $(PIP_FLAGS) -e '.[workstation,dev,scale]'
	touch $(STAMP)

# No tf2_msgs wheel exists: build it with the rosidl generators of the wheels (docs/graph.md).
$(TF2): $(STAMP) orbit_msgs_py/build_tf2_msgs.py
	$(PY) -m orbit_msgs_py.build_tf2_msgs "$$($(PY) -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
	touch $(TF2)

tf2_msgs: $(TF2)

install: $(TF2)

demo: $(TF2)
	$(VENV)/bin/orbit demo --out out/demo

lint: $(STAMP)
	$(VENV)/bin/ruff check .

test: lint $(TF2)
	$(VENV)/bin/pytest -q

clean:  # keeps runs/ (training runs, resumable)
	rm -rf out .pytest_cache
