# Every target sets itself up on a fresh machine: it creates .venv and installs
# the pinned dependencies on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast bench system-deps clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

# Blender (the bpy module) needs Debian's libvulkan1 before it imports.
system-deps:
	@if ldconfig -p 2>/dev/null | grep -q libvulkan.so.1; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libvulkan1 >/dev/null; \
	else echo "note: Blender tests need libvulkan1: run 'sudo apt-get install libvulkan1'"; fi

demo: $(STAMP)
	$(PY) -m blender_addon.core synthesize examples/demo_path.json --out out/demo_poses.npz

# pytest exits 5 when it collected nothing: that must never pass.
test: $(STAMP) system-deps
	$(PY) -m pytest tests; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "error: pytest collected no tests"; exit 1; fi; exit $$rc

test-fast: $(STAMP)
	$(PY) -m pytest tests -m "not slow" -q

bench: $(STAMP)
	$(PY) -m blender_addon.core bench

clean:
	rm -rf out dist .pytest_cache
