# dea_twin: every target builds .venv by itself when it is missing.
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
WARM := $(VENV)/.warm
MODEL_SOURCES := $(wildcard dea_twin/model/*.py dea_twin/model/*/*.py)

# ROS processes stay on loopback: the project's own Fast DDS profile (127.0.0.1
# only, built-in transports off) and a domain of our own.
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export FASTRTPS_DEFAULT_PROFILES_FILE := $(abspath config/fastdds_loopback.xml)
export ROS_AUTOMATIC_DISCOVERY_RANGE := SYSTEM_DEFAULT
export ROS_DOMAIN_ID ?= 42
export MPLBACKEND := Agg

.PHONY: demo test bench figures freeze clean

$(STAMP): requirements.txt setup.py setup.cfg
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip==26.3
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	$(PY) -m dea_twin.cli warmup
	touch $(STAMP) && touch $(WARM)

# The compiled kernels (numba), once per version of the model's source: a minute or two
# after an edit of dea_twin/model, a second or two when the cache is warm.
$(WARM): $(STAMP) $(MODEL_SOURCES)
	$(PY) -m dea_twin.cli warmup
	touch $(WARM)

demo: $(WARM)
	$(PY) -m dea_twin.demo

test: $(WARM)
	$(PY) -m pytest -q test

bench: $(WARM)
	$(PY) -m dea_twin.cli bench

# The figures and tables of README.md and docs/ (re-run after a change of the model).
figures: $(WARM)
	for s in frame_ratio bias_stiffness de_fraction; do \
	  $(PY) -m dea_twin.cli sweep $$s config/three_taxel.yaml -o docs/figures || exit 1; done
	$(PY) -m dea_twin.bench.hard_cases -o docs
	$(PY) -m dea_twin.bench.findings -o docs
	$(PY) -m dea_twin.bench.hardware_figure -o docs
	$(PY) -m dea_twin.scene_doc -o docs/SCENES.md

freeze: $(STAMP)
	$(PY) -m pip list --format=freeze --exclude-editable

clean:
	rm -rf $(VENV) build *.egg-info
