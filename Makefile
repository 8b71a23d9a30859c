# Two commands do all set-up (see README.md):
#   make book   create .venv if missing, install, execute the chapters (two at a time, only what changed) and
#               build the HTML book from them (profile: book)
#   make test   the same set-up, then unit tests, the emulated-processor leg (`emulated`), notebook tests
#               (profile: ci) and a strict book build (profile: ci)
SHELL   := /bin/bash
PYTHON  ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.bkediff-installed
PROFILE ?= book
export BKEDIFF_PROGRESS ?= 0
# numpy's OpenBLAS with 2 threads on 2 cores collapses as soon as anything else runs (a 1025 x 1025 eigh: 0.18 s
# on one thread, 9.7 s on two with one core busy); the book's matrices are small, so one thread is the fast choice.
# (torch sets its own threads.)
export OPENBLAS_NUM_THREADS ?= 1

.PHONY: book test unit notebooks strict-book benchmarks clean

# pip compiles every installed module to bytecode on one core (about 30 of the 80 s of a fresh install on 2 cores);
# compileall does the same work on every core (about 20 s). A few of torch's test files use Python 3.12 syntax and
# do not compile, under pip or here, so compileall's exit status is ignored: a module without bytecode still imports.
$(STAMP): requirements.txt pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-compile -r requirements.txt
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	@$(BIN)/python -m compileall -q -j 0 $(VENV)/lib > /dev/null 2>&1 || true
	@touch $(STAMP)

# The chapters execute first, JOBS at a time, into the execution cache _build/.jupyter_cache/$(PROFILE)
# (bkediff_minimal/web/execution.py: only those whose code, library closure or inputs changed); Jupyter Book then
# renders from that cache. In the book profile the chapters' claim records also go to results/claims/book/ (what a
# clone's report shows).
JOBS ?= 2
book: $(STAMP)
	BKEDIFF_RECORD_CLAIMS=book BKEDIFF_PROFILE=$(PROFILE) $(BIN)/python -m bkediff_minimal execute \
	  --profile $(PROFILE) --jobs $(JOBS) --times _build/execution_times.json
	BKEDIFF_BOOK_CACHE=_build/.jupyter_cache/$(PROFILE) BKEDIFF_PROFILE=$(PROFILE) $(BIN)/jupyter-book build . --all
	@echo "The book: _build/html/index.html (profile $(PROFILE))"

# The instructor build: the same chapters from the same execution cache as `make book` (the same execute step: it
# runs only what changed), rendered with the graded problem sets' solutions (_config.yml's graded_problem_sets;
# bkediff_minimal/web/instructor.py) into a folder of its own, its doctrees apart from the student book's.
# `make book` stays the student book: each graded problem with a note instead of its solution.
.PHONY: instructor-book
instructor-book: $(STAMP)
	BKEDIFF_RECORD_CLAIMS=book BKEDIFF_PROFILE=$(PROFILE) $(BIN)/python -m bkediff_minimal execute \
	  --profile $(PROFILE) --jobs $(JOBS) --times _build/execution_times.json
	BKEDIFF_INSTRUCTOR=1 BKEDIFF_BOOK_CACHE=_build/.jupyter_cache/$(PROFILE) BKEDIFF_PROFILE=$(PROFILE) \
	  $(BIN)/jupyter-book build . --all --path-output _build/instructor
	@echo "The instructor build: _build/instructor/_build/html/index.html (profile $(PROFILE)); not for students"

# The notebook tests and the strict build each execute one chapter at a time, on one core: on two cores they run
# side by side (what one computes into the artifact cache the other reads; the cache's file locks keep them apart).
test: $(STAMP)
	$(MAKE) --no-print-directory lint unit emulated
	$(MAKE) --no-print-directory -j2 --output-sync=target notebooks strict-book
	$(MAKE) --no-print-directory browser

# ruff (pinned in requirements.txt, configured in pyproject.toml): pyflakes, pycodestyle, import order, bugbear
.PHONY: lint
lint: $(STAMP)
	$(BIN)/ruff check .

# Two workers (pytest-xdist), a test module at a time on each: a module's fixtures are built once, on one worker.
# UNIT_JOBS=0 runs them in this process, one after the other.
UNIT_JOBS ?= 2
unit: $(STAMP)
	$(BIN)/python -m pytest tests $(if $(filter 0,$(UNIT_JOBS)),,-n $(UNIT_JOBS) --dist loadscope)

# Another processor on this one (bkediff_minimal/experiments/machine.py): torch, oneDNN and MKL pick their kernels
# from the CPU, and these variables make an AVX-512/AMX machine take the AVX2 paths that an AMD EPYC or an older
# Intel runs. Under them: the recorded experiments' canaries (verified within the tolerances measured across
# instruction sets, tests/test_recorded_canaries.py), the dataset's regeneration, and the chapter that compares a
# live run with a record, on an artifact cache of its own (so that it computes, not reads). (The `default` kernels
# entered the measured tolerances, `canary --measure-tolerances`; checking them in every CI run costs a minute.)
EMULATE_AVX2      := ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2 MKL_ENABLE_INSTRUCTIONS=AVX2
EMULATED_TESTS    := tests/test_recorded_canaries.py tests/test_pusht_dataset.py
EMULATED_CHAPTERS := 13_pusht_cm_failure
.PHONY: emulated
# On a CPU whose own kernels are already the AVX2 ones (torch reports AVX2, no AVX-512), forcing them changes
# nothing: the native tests were the emulated run, and the leg says so instead of repeating them.
emulated: $(STAMP)
	@if [ "$$($(BIN)/python -c 'import torch; print(torch.backends.cpu.get_cpu_capability())')" = AVX2 ] \
	    && ! grep -qw avx512f /proc/cpuinfo; then \
	  echo "emulated: this CPU's own kernels are the AVX2 ones (no AVX-512); the tests above ran them"; \
	else \
	  set -e; \
	  $(EMULATE_AVX2) $(BIN)/python -m pytest $(EMULATED_TESTS) -q -n 2 --dist loadscope; \
	  rm -rf _build/emulated_artifacts; \
	  $(EMULATE_AVX2) BKEDIFF_ARTIFACTS=$(CURDIR)/_build/emulated_artifacts BKEDIFF_PROFILE=ci $(BIN)/python \
	    tests/run_notebooks.py $(EMULATED_CHAPTERS); \
	fi

notebooks: $(STAMP)
	BKEDIFF_PROFILE=ci $(BIN)/python tests/run_notebooks.py

strict-book: $(STAMP)
	BKEDIFF_PROFILE=ci $(BIN)/jupyter-book build . --all -W -n --keep-going

# The built book (_build/html, from strict-book or book) opened page by page in headless Chromium with the network
# blocked (tests/test_browser.py, bkediff_minimal/web/browser_check.py); a screenshot of each page goes to
# _build/screenshots/. Without /usr/bin/chromium (apt-get install chromium) it is skipped with the reason.
.PHONY: browser
browser: $(STAMP)
	BKEDIFF_BROWSER_SITE=_build/html $(BIN)/python -m pytest tests/test_browser.py -k built_site -rs

benchmarks: $(STAMP)
	$(BIN)/python benchmarks/run.py

# JupyterLab on the chapters: every book/*.md opens as a notebook and saves back to the same file (jupytext;
# lab/jupyter_lab_config.py). Profile: BKEDIFF_PROFILE from the environment, or `make lab PROFILE=ci`; progress
# bars on unless BKEDIFF_PROGRESS is set.
# LAB_ARGS go to jupyter lab (e.g. LAB_ARGS="--no-browser --port 8899").
.PHONY: lab
lab: $(STAMP)
	$(if $(filter command line,$(origin PROFILE)),BKEDIFF_PROFILE=$(PROFILE)) \
	  $(if $(filter environment,$(origin BKEDIFF_PROGRESS)),,BKEDIFF_PROGRESS=1) \
	  $(BIN)/jupyter lab --config=lab/jupyter_lab_config.py $(LAB_ARGS)

clean:
	rm -rf _build
