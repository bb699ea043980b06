# priorlib — `make demo` and `make test` work from a clean clone.
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
ARCH   := $(shell uname -m)

# torch first, from what lies on this machine's disk: open_clip needs torchvision, and PyPI's
# torchvision does not load beside the CPU torch 2.13.0 wheel ("operator torchvision::nms does not
# exist"), so we take the matching pair 2.14.1 / 0.29.1 (x86_64; a CUDA build that also runs on
# CPU) or 2.9.1 / 0.24.1 (aarch64). See docs/install.md.
ifeq ($(ARCH),aarch64)
TORCH := torch==2.9.1 torchvision==0.24.1
else
TORCH := torch==2.14.1 torchvision==0.29.1
endif

SHELL := /bin/bash
.SHELLFLAGS := -o pipefail -c
# pip's "Location ... is ignored" warnings about this machine's local indexes are noise
QUIET_PIP := 2>&1 | { grep -v "is ignored: it is neither a file nor a directory" || true; }

.PHONY: setup test-deps demo test test-fast lint format bench clean-demo

$(STAMP): pyproject.toml Makefile scripts/system_deps.sh scripts/vendor_js.sh
	@echo "setup: Debian packages (scripts/system_deps.sh), then $(VENV) with $(TORCH) and priorlib[all,dev], then the report's model-viewer (scripts/vendor_js.sh)"
	bash scripts/system_deps.sh
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/python -m pip install -q $(TORCH) $(QUIET_PIP)
	$(BIN)/python -m pip install -q -e '.[all,dev]' $(QUIET_PIP)
	bash scripts/vendor_js.sh $(VENV)/share/priorlib/js
	touch $(STAMP)

setup: $(STAMP)

# what only the tests need (chromium, for the report pages): not part of setup
test-deps:
	bash scripts/system_deps.sh --test

demo: setup
	$(BIN)/priorlib build assets/demo_scene -o demo_out/library.h5 --workflow workflows/demo.yaml
	$(BIN)/priorlib mesh demo_out/library.h5 --object obj_0004 -o demo_out/obj_0004.glb
	$(BIN)/priorlib inspect demo_out/library.h5
	$(BIN)/priorlib status demo_out/library.h5.work
	$(BIN)/priorlib make-sequence assets/demo_scene -o demo_out/sequence --frames 24 --width 480
	$(BIN)/priorlib-map demo_out/sequence -o demo_out/map --rays 2048 --keyframe-every 4 --steps-per-frame 6 \
		--background --format glb --rerun demo_out/map/run.rrd
	$(BIN)/priorlib evaluate demo_out/map --scene assets/demo_scene --protocol whole seen scene-seen
	$(BIN)/priorlib-map demo_out/sequence -o demo_out/map_priors --rays 2048 --keyframe-every 4 \
		--steps-per-frame 6 --library demo_out/library.h5 --oracle-priors --format glb
	$(BIN)/priorlib evaluate demo_out/map_priors --scene assets/demo_scene --protocol whole seen
	$(BIN)/priorlib-map demo_out/sequence -o demo_out/map_geometry --rays 2048 --keyframe-every 4 \
		--steps-per-frame 6 --library demo_out/library.h5 --retrieval geometry --format glb
	$(BIN)/priorlib evaluate demo_out/map_geometry --scene assets/demo_scene --protocol whole seen
	$(BIN)/priorlib make-sequence assets/demo_scene -o demo_out/sequence_video --frames 24 --width 480 \
		--elevation 45 --azimuth 0 180
	$(BIN)/priorlib build demo_out/sequence_video -o demo_out/library_video.h5 --workflow workflows/demo.yaml
	$(BIN)/priorlib-map demo_out/sequence -o demo_out/map_video --rays 2048 --keyframe-every 4 \
		--steps-per-frame 6 --library demo_out/library_video.h5 --oracle-priors --format glb
	$(BIN)/priorlib evaluate demo_out/map_video --scene assets/demo_scene --protocol whole seen
	$(BIN)/priorlib-map demo_out/sequence -o demo_out/map_tsdf --method tsdf --background --format glb
	$(BIN)/priorlib evaluate demo_out/map_tsdf --scene assets/demo_scene --protocol whole seen scene-seen
	$(BIN)/python -m tests.online.sequences.writers demo_out/sequence demo_out/recording mcap
	$(BIN)/priorlib-map demo_out/recording/bag -o demo_out/map_recording --odometry \
		--masks demo_out/recording/masks --rays 2048 --keyframe-every 4 --steps-per-frame 6 --format glb
	$(BIN)/priorlib evaluate demo_out/map_recording --scene assets/demo_scene \
		--align-to demo_out/recording/truth.txt --protocol whole seen
	$(BIN)/priorlib-map demo_out/recording/bag -o demo_out/map_raw --odometry --segment geometric \
		--rays 2048 --keyframe-every 4 --steps-per-frame 6 --format glb
	$(BIN)/priorlib evaluate demo_out/map_raw --scene assets/demo_scene \
		--align-to demo_out/recording/truth.txt --protocol whole seen
	$(BIN)/priorlib compare demo_out/map demo_out/map_priors demo_out/map_geometry demo_out/map_video \
		demo_out/map_tsdf demo_out/map_recording demo_out/map_raw -o demo_out/compare.md
	$(BIN)/priorlib report demo_out/library.h5 demo_out/map demo_out/map_priors demo_out/map_geometry \
		demo_out/map_video demo_out/map_tsdf demo_out/map_recording demo_out/map_raw \
		-o demo_out/report.html

test: setup test-deps
	$(BIN)/python -m pytest -q --timeout 1800

test-fast: setup test-deps
	$(BIN)/python -m pytest -q -m "not slow"

lint: setup
	$(BIN)/ruff check pipeline online tests benchmarks
	$(BIN)/ruff format --check pipeline online tests benchmarks

format: setup
	$(BIN)/ruff format pipeline online tests benchmarks

# gpu_check.py needs a GPU (run it there: see its docstring); vmap_peer.py a checkout of vMAP
# (--vmap-src: see its docstring)
bench: setup
	for b in benchmarks/*.py; do case $$b in benchmarks/gpu_check.py|benchmarks/vmap_peer.py) ;; \
		*) $(BIN)/python $$b || exit 1 ;; esac; done

clean-demo:
	rm -rf demo_out
