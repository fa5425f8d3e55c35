# Set-up: `make demo` (installs into .venv, runs the main job) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= results
UV_VERSION := 0.13.8

.PHONY: install demo test test-all bench bench-composed bench-kernels bench-compare bench-setup clean docs

install: $(STAMP)

# The requirements go in through uv (from PyPI, parallel downloads, the same packages and versions as pip's;
# measured here with an empty cache: 18 s against pip's 86 s), trusting the system's certificates as pip does.
# Byte-compiled at install as pip does, and the package too: where PYTHONDONTWRITEBYTECODE is set (these
# machines) an import compiles nothing for later, and without the compiled files each process took 5 s more
# to import its libraries. The venv's 5000 files take about 35 s of 2 cores (64 s of CPU): they are compiled
# at the lowest priority beside the kernels' build, in the core that the shorter of its two g++ leaves idle.
# The package is installed in editable mode; its compiled kernels (src/tick_kernels.cpp with the vendored DAQP in
# src/daqp, src/arm_model.cpp: one to two and a half minutes of gcc and g++ on 2 cores) are built in place against the venv's pybind11, Eigen and the pin wheel's Pinocchio (no build isolation).
$(STAMP): requirements.txt setup.py setup.cfg package.xml src/tick_kernels.cpp src/arm_model.cpp $(wildcard src/daqp/src/*.c)
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet uv==$(UV_VERSION)
	$(BIN)/python -m uv pip install --quiet --native-tls --python $(BIN)/python -r requirements.txt
	@echo "building the tick's compiled kernels and model stage (src/tick_kernels.cpp, src/daqp, src/arm_model.cpp: 1-3 min), byte-compiling the venv beside it"
	@nice -n 19 $(BIN)/python -m compileall -q -j 0 "$$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')" \
		> $(VENV)/compileall.log 2>&1 & compiling=$$!; \
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e . || { kill $$compiling; exit 1; }; \
	wait $$compiling || echo "byte-compiling the venv: some files did not compile ($(VENV)/compileall.log); they are compiled when imported"
	$(BIN)/python -m compileall -q energy_safety_controller
	touch $(STAMP)

demo: install
	$(BIN)/python -m energy_safety_controller.report --out $(OUT) --readme
	$(BIN)/python -m energy_safety_controller.human_experiment --out $(OUT)/human --composed --readme
	$(BIN)/python -m energy_safety_controller.contact_experiment --out $(OUT)/contact --readme

# Two phases: the tests that do not race the wall clock (in process, and DDS runs on sim time) on
# both cores, a file per worker, each worker with DDS domains of its own (test/conftest.py); then
# the `wall_clock` ones (real time, watchdogs, rates) one at a time.
# Both phases run; the exit status is the first failure's.
test: install
	@rc=0; $(BIN)/python -m pytest -q --durations=30 -m "not slow and not wall_clock" -n 2 --dist loadfile || rc=$$?; \
	$(BIN)/python -m pytest -q --durations=15 -m "not slow and wall_clock" || rc=$$?; exit $$rc

test-all: install
	@rc=0; $(BIN)/python -m pytest -q -m "not wall_clock" -n 2 --dist loadfile || rc=$$?; \
	$(BIN)/python -m pytest -q -m "wall_clock" || rc=$$?; exit $$rc

bench: install
	$(BIN)/python bench/bench_perf.py
	$(BIN)/python bench/bench_kernels.py
	$(BIN)/python bench/bench_perf.py --readme

# (k) alone: the tick with the Python kernels against the compiled ones, merged into results.json
bench-kernels: install
	$(BIN)/python bench/bench_kernels.py

# (h) and (d') alone: the loop in the robot's process and DDS real time by period, merged into results.json
bench-composed: install
	$(BIN)/python bench/bench_composed.py
	$(BIN)/python bench/bench_perf.py --readme

# the README's set-up times: make test (WHAT=demo: make demo) in a fresh clone of HEAD, timed (HOG=1: with a CPU
# hog on one core) → bench/results.json and the README's set-up block
bench-setup: install
	$(BIN)/python bench/setup_timing.py --what $(or $(WHAT),test) $(if $(HOG),--hog)

# the whole-arm tick of a revision against the work tree, side by side: make bench-compare REV=HEAD~3
# (ARGS: more of bench/compare_revisions.py's options, e.g. ARGS="--occluded-from-s 3 --whole-arm-s 6")
bench-compare: install
	@test -n "$(REV)" || { echo "bench-compare: give REV=<git revision>, e.g. make bench-compare REV=HEAD~3"; exit 2; }
	$(BIN)/python bench/compare_revisions.py $(REV) $(ARGS)

docs: install
	$(BIN)/python -m energy_safety_controller.params --write-docs

clean:
	rm -rf $(VENV) $(OUT) build install log *.egg-info
