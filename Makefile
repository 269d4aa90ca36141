# make test / make demo / make bench: each sets itself up from nothing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: test test-full durations demo bench soak socat cc clean

# the editable install builds the C kernels in place (setup.py: rakcd/compiled/_kernels*.so), with gcc
$(STAMP): pyproject.toml setup.py rakcd/compiled/_kernels.c | cc
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	$(PY) -c 'import rakcd.compiled._kernels'
	touch $(STAMP)

# the C compiler and CPython's headers the install builds the kernels with (gcc; python3-dev where
# this Python has no headers of its own)
cc:
	@missing=""; \
	command -v gcc >/dev/null 2>&1 || missing="$$missing gcc"; \
	inc=$$($(PYTHON) -c 'import sysconfig; print(sysconfig.get_paths()["include"])'); \
	test -f "$$inc/Python.h" || missing="$$missing python3-dev"; \
	if [ -n "$$missing" ]; then \
	  echo "installing$$missing (apt-get)"; \
	  (apt-get update -qq || true) && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
	fi

# system tools the tests use: socat (pty pairs, TCP bridge), systemd-analyze (unit checks), setpriv;
# strace for bench/bench_loop_syscalls.py
socat:
	@missing=""; \
	command -v socat >/dev/null 2>&1 || missing="$$missing socat"; \
	command -v systemd-analyze >/dev/null 2>&1 || missing="$$missing systemd"; \
	command -v setpriv >/dev/null 2>&1 || missing="$$missing util-linux"; \
	command -v strace >/dev/null 2>&1 || missing="$$missing strace"; \
	if [ -n "$$missing" ]; then \
	  echo "installing$$missing (apt-get)"; \
	  (apt-get update -qq || true) && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
	fi

# Two tiers, from the folders and markers (tests/README.md, tests/support/tiers.py): `make test` (CI) runs
# every test in tests/unit and the e2e tests marked smoke, less those marked full_only (FAST_TIER; about
# 2 minutes on 2 cores); `make test-full` runs every test, serially. make test runs two groups of tests
# at a time (pytest-xdist): a file is a group (its shared bench, tests/support/sharedbench.py, serves all
# its tests); the longest first, by tests/support/durations.txt
# (`make durations` measures them again; tests/support/schedule.py). A failure during a 20 ms watchdog
# fault of this VM's host stalls runs up to eight times more, later attempts after a pause (tests/support/hoststall.py; not pytest-rerunfailures,
# whose xdist status socket cost ~40 ms a test). Bytecode is cached for the test run (this machine sets
# PYTHONDONTWRITEBYTECODE): every worker and every daemon the tests start would otherwise compile
# the same sources again.
# TEST_JOBS=0 runs serially; PYTEST_ARGS adds options or paths, e.g. PYTEST_ARGS=tests/unit.
TEST_JOBS ?= 2
PYTEST_ARGS ?=
FAST_TIER := (unit or smoke) and not full_only
PYTEST := PYTHONDONTWRITEBYTECODE= $(PY) -m pytest -q -p no:cacheprovider -p no:rerunfailures --host-stall-reruns 8
XDIST := -n $(TEST_JOBS) --dist loadgroup --no-loadscope-reorder
test: $(STAMP) socat
	$(PYTEST) $(XDIST) -m '$(FAST_TIER)' $(PYTEST_ARGS)

test-full: $(STAMP) socat
	RAKCD_FUZZ_S=20 RAKCD_FUZZ_EXAMPLES=1 $(PYTEST) -n 0 $(PYTEST_ARGS)

# the seconds each file takes in make test, for the order make test hands the files out in
durations: $(STAMP) socat
	$(PYTEST) $(XDIST) -m '$(FAST_TIER)' --record-durations tests/support/durations.txt $(PYTEST_ARGS)

demo: $(STAMP)
	$(VENV)/bin/rakc demo

bench: $(STAMP) socat
	@for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done
	$(PY) bench/readme_timing.py --write README.md

soak: $(STAMP) socat
	$(PY) bench/soak.py --minutes 10

clean:
	rm -rf $(VENV) build *.egg-info rakcd/compiled/_kernels*.so
