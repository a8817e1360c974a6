# The project's two commands (see README.md): `make demo` and `make test`. Each sets up what it needs.
VENV_PY     := .venv/bin/python
VENV_PY_42  := .venv-bpy42/bin/python
PYTEST_ARGS ?= -q

.PHONY: setup setup-bpy42 setup-farm test test-main test-blender-42 demo bench

setup:
	bash scripts/setup_env.sh main

setup-bpy42:
	bash scripts/setup_env.sh bpy42

# Ray for the farm (optional for users, installed for the tests: tests/test_farm.py).
setup-farm:
	bash scripts/setup_env.sh farm

# Everything on bpy 5.0.1, then the Blender tests again on Blender 4.2 LTS.
test: test-main test-blender-42

test-main: setup-farm
	$(VENV_PY) -m pytest $(PYTEST_ARGS)

test-blender-42: setup-bpy42
	$(VENV_PY_42) -m pytest $(PYTEST_ARGS) -m blender

# Compose the demo timeline with the bundled model into a .blend, a preview render and a labelled contact sheet.
demo: setup
	$(VENV_PY) -m flowmdm_blender.batch model_core/data/scenarios/demo_timeline.json --out out/demo.blend \
		--render out/demo.png --render-sheet out/demo_sheet.png --summary out/demo_summary.json

bench: setup
	$(VENV_PY) -m model_core.bench
