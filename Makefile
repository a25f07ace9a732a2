# backhoe: the three entry points of the README. Each sets up .venv on first use.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test bench lint clean systemd-analyze chromium

$(STAMP): pyproject.toml daemon/shared/product_model/_native.c sim/_native.c
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "backhoe needs Python 3.11 or newer (found %s)" % sys.version.split()[0])'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/backhoe demo

test: $(STAMP) systemd-analyze chromium
	$(BIN)/lint-imports --no-cache
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python -m bench

lint: $(STAMP)
	$(BIN)/lint-imports --no-cache

# The unit file is verified by the tests with systemd-analyze (Debian package systemd).
systemd-analyze:
	@command -v systemd-analyze >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq systemd >/dev/null; \
	  else echo "note: systemd-analyze is missing (Debian package systemd); the unit-file test will be skipped"; fi; }

# The console's browser tests drive Debian's chromium (Playwright with executable_path; no
# browser is downloaded): installed from the Debian packages when missing.
chromium:
	@command -v chromium >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null \
	      || echo "note: apt-get could not install chromium; the console's browser tests will be skipped"; \
	  else echo "note: chromium is missing (Debian package chromium: apt-get install chromium, as root); the console's browser tests will be skipped"; fi; }

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
