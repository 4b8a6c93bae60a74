# Two commands set up everything on a fresh machine:
#   make demo   - the main job on the shipped default model
#   make test   - the whole test suite
# The first Python >= 3.11 that really runs (pyenv shims may exist without a version behind them).
PY_BOOT ?= $(shell for p in python3.12 $$(ls -d /root/.pyenv/versions/3.12*/bin/python3.12 2>/dev/null) python3.13 python3.11 python3; do \
	$$p -c 'import sys; assert sys.version_info >= (3, 11)' 2>/dev/null && { echo $$p; break; }; done)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test venv clean-venv lock pogema-venv bench-sim

$(STAMP): pyproject.toml requirements.lock $(shell find sim/native -name '*.rs' -o -name Cargo.toml 2>/dev/null)
	test -x $(PY) || $(PY_BOOT) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.lock
	$(PY) -m pip install -q --no-deps -e .
	if [ -f sim/native/Cargo.toml ]; then PATH="$(CURDIR)/$(VENV)/bin:$$PATH" $(PY) -m pip install -q --no-deps --no-build-isolation ./sim/native; fi
	touch $(STAMP)

# Every Python process of the venv starts with the local ROS discovery defaults (pico_ros/env.py).
SITE_HOOK := $(VENV)/.site-hook
$(SITE_HOOK): $(STAMP) pico_ros/env.py
	$(PY) -c "from pico_ros.env import install_site_hook; print(install_site_hook())"
	touch $(SITE_HOOK)

venv: $(STAMP) $(SITE_HOOK)

demo: $(STAMP) $(SITE_HOOK)
	$(VENV)/bin/pico demo

test: $(STAMP) $(SITE_HOOK) pogema-venv
	$(PY) -m pytest

lock:
	$(PY) .ci/lock.py

clean-venv:
	rm -rf $(VENV)

# pogema pins numpy <= 1.26.4, so it lives in its own venv; only `pico bench sim` uses it.
pogema-venv: .venv-pogema/.installed
.venv-pogema/.installed:
	$(PY_BOOT) -m venv .venv-pogema
	.venv-pogema/bin/pip install -q pogema==1.4.0 numpy==1.26.4 pydantic==1.9.1 gymnasium==0.28.1
	touch $@

bench-sim: $(STAMP) $(SITE_HOOK) pogema-venv
	$(VENV)/bin/pico bench sim
