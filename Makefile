# Every target sets itself up on a fresh machine: it creates .venv and installs
# the pinned dependencies on first use (Python 3.11; bpy needs exactly 3.11).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Blender 4.5 LTS for the add-on suite's second run (CI runs both versions).
VENV45 := .venv-bpy45
PY45 := $(VENV45)/bin/python
STAMP45 := $(VENV45)/.installed

.PHONY: demo test test-core test-blender test-blender-4.5 bench bench-against bench-bake bench-rig quality system-deps clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[dev,train,blender]"
	touch $(STAMP)

$(STAMP45): pyproject.toml
	$(PYTHON) -m venv $(VENV45)
	$(PY45) -m pip install --quiet --upgrade pip
	$(PY45) -m pip install --quiet "bpy==4.5.*" -e ".[dev]"
	touch $(STAMP45)

# Blender (the bpy module) needs Debian's libvulkan1 before it imports.
system-deps:
	@if ldconfig -p 2>/dev/null | grep -q libvulkan.so.1; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libvulkan1 >/dev/null; \
	else echo "note: Blender needs libvulkan1: run 'sudo apt-get install libvulkan1'"; exit 1; fi

# Synthesise the demo path to out/demo_poses.npz, then bake it in Blender: out/demo.blend
# and a rendered contact sheet out/demo_contact_sheet.png.
demo: $(STAMP) system-deps
	$(PY) -m blender_addon.core synthesize examples/demo_path.json --out out/demo_poses.npz --fps 30
	$(PY) examples/demo_blend.py

# The whole suite: core and trainer, then the add-on inside real Blender (bpy 5.0.1).
# pytest exits 5 when it collected nothing: that must never pass.
test: test-core test-blender

test-core: $(STAMP)
	$(PY) -m pytest tests --ignore=tests/addon; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "error: pytest collected no tests"; exit 1; fi; exit $$rc

test-blender: $(STAMP) system-deps
	$(PY) tests/run_in_blender.py

test-blender-4.5: $(STAMP45) system-deps
	$(PY45) tests/run_in_blender.py

# The engine against an earlier revision's in one process (default: the code when "Live preview" was filed).
REV ?= 911da0a

# The engine's figures, then its ratio to REV's in the same run (bench-against).
bench: $(STAMP)
	$(PY) -m blender_addon.core bench
	$(PY) tests/bench_against.py $(REV)

bench-against: $(STAMP)
	$(PY) tests/bench_against.py $(REV)

bench-bake: $(STAMP) system-deps
	$(PY) tests/run_in_blender.py --bench

bench-rig: $(STAMP) system-deps
	$(PY) tests/addon/bench_rig.py

# The motion-quality suite (a development tool of the trainer, not shipped): out/report/index.md.
quality: $(STAMP)
	$(PY) -m trainer quality

clean:
	rm -rf out dist .pytest_cache
