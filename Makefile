# make test / make demo / make bench: each sets itself up from nothing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: test demo bench soak socat clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

# system tools the tests use: socat (pty pairs, TCP bridge), systemd-analyze (unit checks), setpriv
socat:
	@missing=""; \
	command -v socat >/dev/null 2>&1 || missing="$$missing socat"; \
	command -v systemd-analyze >/dev/null 2>&1 || missing="$$missing systemd"; \
	command -v setpriv >/dev/null 2>&1 || missing="$$missing util-linux"; \
	if [ -n "$$missing" ]; then \
	  echo "installing$$missing (apt-get)"; \
	  (apt-get update -qq || true) && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
	fi

# A failure during a 20 ms watchdog fault of this VM's host stalls runs once more (tests/conftest.py).
# TEST_JOBS=2 runs two test files at a time (pytest-xdist, each file in one worker so its shared
# bench, tests/sharedbench.py, serves all its tests). Quiet machine (load 1-2), 947 tests: -n 2
# 7 min 34 s, serially 12 min 41 s; 2 watchdog reruns (both passed) against none. Not the default:
# under other suites' load (10-17) -n 2 left 18 tests failing on a second watchdog fault, 4 serially.
# PYTEST_ARGS adds options, e.g. PYTEST_ARGS="-m 'not e2e'" (the in-process tests only).
TEST_JOBS ?= 0
PYTEST_ARGS ?=
test: $(STAMP) socat
	$(PY) -m pytest -q -p no:cacheprovider -n $(TEST_JOBS) --dist loadfile \
	  --reruns 1 --only-rerun HostStallFault $(PYTEST_ARGS)

demo: $(STAMP)
	$(VENV)/bin/rakc demo

bench: $(STAMP) socat
	@for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

soak: $(STAMP) socat
	$(PY) bench/soak.py --minutes 10

clean:
	rm -rf $(VENV) build *.egg-info
