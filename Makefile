# The README's two commands: `make demo` (the main job) and `make test` (the suite).
# Each one creates .venv by itself on a fresh machine (Python 3.11+, git, make).
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export MPLBACKEND ?= Agg

.PHONY: demo test scenario bench venv clean

venv: $(STAMP)

$(STAMP): requirements.txt requirements-ros.txt requirements-cluster.txt setup.py setup.cfg package.xml $(wildcard interfaces/*/*.txt interfaces/*/msg/*.msg) scripts/build_interfaces.sh
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade 'pip>=24'
	$(VENV)/bin/python -m pip install --quiet -r requirements.txt
	$(VENV)/bin/python -m pip install --quiet --no-deps --no-build-isolation -e .
	@echo 'building tf2_msgs from its definition (no wheel exists; rosidl generators, cmake) ...'
	bash scripts/build_interfaces.sh $(VENV)
	@echo 'compiling the plant kernels (numba, cached on disk; about a minute the first time) ...'
	$(VENV)/bin/python -c 'from ccpr_ros.core.studies.simulation import compile_kernels; compile_kernels()'
	touch $(STAMP)

# The simulated rig doing the paper's move: figures, summary and a recording under out/demo.
demo: $(STAMP)
	ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-42} $(VENV)/bin/ccpr_demo --out out/demo

# The paper's experiment headless (no ROS), for a quick look.
scenario: $(STAMP)
	$(VENV)/bin/ccpr_scenario config/scenarios/paper.yaml --out out/paper

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

bench: $(STAMP)
	$(VENV)/bin/python scripts/bench_model.py

clean:
	rm -rf $(VENV) build install log out
