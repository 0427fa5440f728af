# Two commands set everything up on a fresh machine: `make report` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
export MPLBACKEND ?= Agg

.PHONY: report test fuzz bench codegen golden notebooks browser clean study tune limits

# two installs: what the report, the studies and the tunings need (the package alone), and the
# test, notebook and benchmark tools with the peer solvers on top; the second implies the first
REPORT_STAMP := $(VENV)/.installed-report-stamp

$(REPORT_STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e .
	touch $(REPORT_STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,bench]'
	touch $(REPORT_STAMP) $(STAMP)

report: $(REPORT_STAMP)
	$(BIN)/hpea report --out reports

# the suite over TEST_JOBS processes (pytest-xdist; CI has 2 cores); the 50 slowest tests are
# listed at the end, so every run (CI's too) says where the suite's time goes. loadgroup: tests
# marked with one xdist_group share a process (and its module fixtures), the rest as `load`
TEST_JOBS ?= 2
test: $(STAMP)
	HYPOTHESIS_PROFILE=$${HYPOTHESIS_PROFILE:-ci} $(BIN)/python -m pytest -n $(TEST_JOBS) --dist loadgroup --durations=50

# every @given test (hypothesis marks them `hypothesis`), nothing else, under the long profile;
# seeded (FUZZ_SEED) so a run can be repeated, spread over FUZZ_JOBS processes (pytest-xdist;
# worksteal: the longest properties, MPC1's closed loops, do not leave a process idle at the end)
FUZZ_SEED ?= 20261212
FUZZ_JOBS ?= auto
fuzz: $(STAMP)
	HYPOTHESIS_PROFILE=fuzz $(BIN)/python -m pytest tests -m hypothesis -n $(FUZZ_JOBS) --dist worksteal \
		--hypothesis-seed=$(FUZZ_SEED) --hypothesis-show-statistics --durations=0

bench: $(STAMP)
	$(BIN)/hpea bench --out reports/bench.json

# the shipped studies (resumable: a rerun computes only the missing runs)
study: $(REPORT_STAMP)
	$(BIN)/hpea study studies/small.toml --out studies/small
	$(BIN)/hpea study studies/trajectory_family.toml --out studies/trajectory_family
	$(BIN)/hpea study studies/monte_carlo.toml --out studies/monte_carlo
	$(BIN)/hpea study studies/monte_carlo_ofmpc.toml --out studies/monte_carlo_ofmpc
	$(BIN)/hpea study studies/matching_set.toml --out studies/matching_set
	$(BIN)/hpea study studies/limit_check.toml --out studies/limit_check

# the physical limit of the shipped scenarios (certified lower bound, achievable reference),
# read by the report (minutes: a trajectory optimisation per scenario)
limits: $(REPORT_STAMP)
	$(BIN)/python -m hpea_analysis.analysis.physical_limit --out studies/physical_limit

# the shipped equal-budget tunings (resumable: a rerun computes only what is missing):
# the four controllers, then the offset-free MPC (ours) against MPC3; studies/tune_full.toml is
# the same at full length (hours), studies/tune_small.toml a 12-trial demonstration
tune: $(REPORT_STAMP)
	$(BIN)/hpea tune studies/tune_equal.toml --out studies/tune_equal
	$(BIN)/hpea tune studies/tune_equal_ofmpc.toml --out studies/tune_equal_ofmpc

codegen: $(STAMP)
	$(BIN)/python -m hpea_analysis.model.codegen --write

golden: $(STAMP)
	$(BIN)/python -m tests.make_golden

notebooks: $(STAMP)
	$(BIN)/jupytext --to ipynb notebooks/*.py

# Debian's chromium and its driver for the browser test (tests/test_browser.py, V30); CI runs as
# root and reaches Debian's packages. Nothing happens when both are already installed.
browser:
	@if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then \
		echo "chromium and chromedriver present"; \
	else \
		SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
		$$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq chromium chromium-driver; \
	fi

clean:
	rm -rf $(VENV) reports/*.png reports/*.json reports/*.html reports/*.md
