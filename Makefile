# One-command set-up and runs. `make run` = main job, `make test` = whole test suite.
# Both create the venv (.venv, Python 3.11) and install everything on first use.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# ROS discovery stays on this host; each run gets its own domain unless one is given.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export AMENT_PREFIX_PATH := $(abspath $(VENV))
# Loopback-only network namespace for anything that starts ROS nodes (see scripts/isolated).
ISOLATE := scripts/isolated

.PHONY: soak install run test test-core bench bench-loop bench-record reference-bags compare results robustness golden bugs docs mutate clean

SOURCES := $(shell find pneumatic_control pneumatic_sim pneumatic_msgs_py -name '*.py' 2>/dev/null)

# The package is installed for real (not editable) so that data_files land in the prefix:
# .venv/lib/pneumatic_control/<exe> and share/ament_index for `ros2 run`; any source change reinstalls.
$(STAMP): requirements.txt setup.py setup.cfg package.xml resource/pneumatic_control $(SOURCES) $(wildcard config/*.yaml) $(wildcard config/devices/*.yaml) $(wildcard scripts/*)
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps --force-reinstall .
	@touch $(STAMP)

install: $(STAMP)

# Main job: the default scenario (case 1, BSMC + ESO) offline, metrics and the paper's figures.
run: $(STAMP)
	$(VENV)/bin/pneumatic simulate --case 1 --controller bsmc --plot out/case1_bsmc.png

compare: $(STAMP)
	$(VENV)/bin/pneumatic compare

# Whole test suite (real rclpy + Fast DDS, inside a loopback-only network namespace when root), in
# three parts (docs/TESTING.md): every test that may share the machine, on two workers; the
# real-time ones (marker `realtime`, test/conftest.py) two at a time, each worker and its
# processes on a core of its own; last the real-time runs of a whole graph, which need the whole
# machine (`exclusive`), one at a time. A failed real-time test runs again up to twice (this VM stops processes for tens of ms;
# reruns are listed). Fails if any part fails or collects nothing.
test: $(STAMP)
	@rc=0; \
	$(ISOLATE) $(PY) -m pytest -q -n 2 --dist worksteal -m "not realtime" --durations=10 || rc=$$?; \
	PNEUMATIC_PIN_WORKERS=1 $(ISOLATE) $(PY) -m pytest -q -n 2 --dist worksteal -rfER -m "realtime and not exclusive" \
	  --reruns 2 --reruns-delay 1 --durations=10 || rc=$$(( rc ? rc : $$? )); \
	$(ISOLATE) $(PY) -m pytest -q -rfER -m exclusive --reruns 2 --reruns-delay 1 --durations=10 \
	  || rc=$$(( rc ? rc : $$? )); \
	exit $$rc

test-core: $(STAMP)
	$(PY) -m pytest -q test/pneumatic_sim test/pneumatic_control

bench: $(STAMP)
	$(PY) bench/bench_sim.py
	$(ISOLATE) $(PY) bench/bench_loop.py
	$(ISOLATE) $(PY) bench/bench_record.py

# 10-minute soak of the graph: memory per node, latency drift, losses (bench, not a test).
soak: $(STAMP)
	$(ISOLATE) $(PY) bench/bench_soak.py --duration 600

bench-loop: $(STAMP)
	$(ISOLATE) $(PY) bench/bench_loop.py --repeats 3

bench-record: $(STAMP)
	$(ISOLATE) $(PY) bench/bench_record.py

# The small reference bags in bags/ (test fixtures), from the live graph.
reference-bags: $(STAMP)
	$(ISOLATE) scripts/make_reference_bags.sh --force

# The golden `pneumatic compare` table (test/pneumatic_control/core/golden/compare.txt) from the
# code as it is: run it in the commit that changes presets or the offline loop (docs/TESTING.md).
golden: $(STAMP)
	$(PY) -m test.pneumatic_control.core.golden

# The seeded bugs of docs/TESTING.md, each put into a scratch copy, and the tests that must catch them.
bugs: $(STAMP)
	$(ISOLATE) nice -n 10 $(PY) bench/seeded_bugs.py

# From the code: the reference pages docs/reference/*.md (nodes, CLI, topics) and the generated
# table of docs/ROS.md (parameters), rewritten; any quoted figure that no longer matches, printed
# (test/docs_check.py; test/test_docs.py checks both); the Python API reference (pdoc, HTML) in
# out/api (not in git; test/test_api_docs.py checks that it builds without a warning).
docs: $(STAMP)
	$(ISOLATE) $(PY) -m test.docs_check
	$(PY) -m test.api_docs out/api

# Mutation testing of the pure core, plant dynamics, matcher, command hold and bag writer/reader
# (bench/mutate.py, cosmic-ray; 2026-12-18: ten runs took 10400 s in all, two to four side by side on 2 cores): score and surviving mutants.
mutate: $(STAMP)
	$(PY) -m pip install -q -r requirements-mutate.txt
	nice -n 15 $(PY) bench/mutate.py

# docs/RESULTS.md from the commands it quotes.
results: $(STAMP)
	scripts/make_results.sh

# docs/ROBUSTNESS.md and its figures from the commands it quotes (`scripts/make_robustness.sh --quick`
# checks the script in a few minutes without touching docs/).
robustness: $(STAMP)
	scripts/make_robustness.sh

clean:
	rm -rf $(VENV) build *.egg-info out .pytest_cache
