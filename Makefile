# Two commands do all set-up on a fresh Debian machine:
#   make demo   builds the bundled example capture into out/example
#   make test   lints (ruff, mypy) and runs the test suite
VENV ?= .venv
PY := $(VENV)/bin/python
DEBIAN_LIBS := libusb-1.0-0 libosmesa6 libgl1 libegl1 chromium
export MUJOCO_GL ?= osmesa
export PYOPENGL_PLATFORM ?= osmesa

.PHONY: setup demo test bench bench-synth bench-eval bench-preview bench-recgen bench-assets bench-ingest bench-scale clean

$(VENV)/.installed: pyproject.toml setup.py
	@missing=""; for p in $(DEBIAN_LIBS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then echo "installing Debian packages:$$missing"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; fi
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[test]"
	touch $@

setup: $(VENV)/.installed

demo: setup
	$(VENV)/bin/real2sim build examples/tabletop_capture/test/000001 --format mjcf,usd --out out/example

test: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(PY) -m pytest -q

bench: setup
	$(PY) benchmarks/bench_build.py

bench-synth: setup
	$(PY) benchmarks/bench_synth.py

bench-eval: setup
	$(PY) benchmarks/bench_eval.py

bench-preview: setup
	$(PY) benchmarks/bench_preview.py

bench-assets: setup
	$(PY) benchmarks/bench_assets.py --baseline

bench-ingest: setup
	$(PY) benchmarks/bench_ingest.py --out bench_out/ingest

bench-scale: setup
	$(PY) benchmarks/bench_scale.py --out bench_out/scale

bench-recgen: setup
	$(PY) benchmarks/bench_recgen.py
	$(PY) benchmarks/bench_eval.py --reconstructor recgen --sets tabletop

clean:
	rm -rf out bench_out .pytest_cache
