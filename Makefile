# softtrack pipeline as file targets. Each artifact depends on its config and its upstream
# artifacts, so `make` reruns only stale stages; softtrack itself also checks provenance
# hashes and skips (touching the file) when an artifact is already up to date.
#
#   make                 the default trunk, as far as the pipeline goes
#   make CONFIG=configs/beam.yaml
#   make tune            the design search alone (softtrack tune; `make` runs it when the
#                        config leaves the design free)
#   make test            the test suite without the slow reproduction runs (before a commit)
#   make test-all        every test, the slow trunk reproduction runs included
#   make bench           the benchmarks

PYTHON    ?= python
SOFTTRACK ?= softtrack
CONFIG    ?= configs/trunk.yaml
NAME      := $(basename $(notdir $(CONFIG)))
OUT       ?= build/$(NAME)

.PHONY: all tune test test-all bench clean

all: $(OUT)/simulation.h5 $(OUT)/certificate.h5 $(OUT)/export.h5

tune: $(OUT)/tune.h5

# One rule per stage of `softtrack run`, named by its artifact file; the stages, their files and
# what each may read come from softtrack_cli/stage_list.py and the stages' own upstream lists
# (`python -m softtrack_cli.stage_list` prints them), and tests/test_makefile.py checks these rules
# against them for every bundled config.

# softtrack's own sources: an artifact written by other code is stale (docs/artifacts.md)
SOURCES   := $(wildcard softtrack_cli/*.py softtrack_cli/*/*.py)

$(OUT)/mesh.h5: $(CONFIG) $(SOURCES)
	$(SOFTTRACK) mesh $(CONFIG) --out $(OUT)

$(OUT)/model.h5: $(OUT)/mesh.h5 $(CONFIG) $(SOURCES)
	$(SOFTTRACK) assemble $(CONFIG) --out $(OUT)

$(OUT)/reduced.h5: $(OUT)/model.h5 $(CONFIG)
	$(SOFTTRACK) reduce $(CONFIG) --out $(OUT)

$(OUT)/bound.h5: $(OUT)/reduced.h5 $(OUT)/model.h5 $(OUT)/mesh.h5 $(CONFIG)
	$(SOFTTRACK) bound $(CONFIG) --out $(OUT)

# the design search runs when the config leaves the design free (none of the searched observer
# and controller keys given): the syntheses then read its choice from tune.h5
TUNED     := $(shell $(PYTHON) -m softtrack_cli.stages.tune_free $(CONFIG) 2>/dev/null)
DESIGN    := $(if $(filter yes,$(TUNED)),$(OUT)/tune.h5)

$(OUT)/tune.h5 $(OUT)/tune.yaml &: $(OUT)/bound.h5 $(OUT)/reduced.h5 $(OUT)/model.h5 $(CONFIG)
	$(SOFTTRACK) tune $(CONFIG) --out $(OUT)

$(OUT)/observer.h5: $(OUT)/reduced.h5 $(DESIGN) $(CONFIG)
	$(SOFTTRACK) synth-observer $(CONFIG) --out $(OUT)

$(OUT)/controller.h5 $(OUT)/gains.yaml &: $(OUT)/observer.h5 $(OUT)/reduced.h5 $(DESIGN) $(CONFIG)
	$(SOFTTRACK) synth-controller $(CONFIG) --out $(OUT)

# certify exits 1 when the loop is not certified for the robot: the certificate is
# written either way, and make stops there unless run with -k
$(OUT)/certificate.h5 $(OUT)/certificate.yaml &: $(OUT)/controller.h5 $(OUT)/bound.h5 $(CONFIG)
	$(SOFTTRACK) certify $(CONFIG) --out $(OUT)

# simulate continues bound's impulse response of the cables (same accurate plant)
$(OUT)/simulation.h5 $(OUT)/metrics.yaml &: $(OUT)/controller.h5 $(OUT)/bound.h5 $(OUT)/model.h5 $(CONFIG)
	$(SOFTTRACK) simulate $(CONFIG) --out $(OUT)

# the controller bundle for a robot (softtrack export CONFIG --format c|matlab|sofa|ros2 for more)
$(OUT)/export.h5 $(OUT)/controller_bundle.json &: $(OUT)/certificate.h5 $(OUT)/controller.h5 $(OUT)/model.h5 $(CONFIG)
	$(SOFTTRACK) export $(CONFIG) --out $(OUT)

# the suite without the tests marked slow (pyproject's addopts deselects them): what a
# contributor runs before every commit, and what CI runs on the README's install
test:
	$(PYTHON) -m pytest -q -n 2

# every test, the slow trunk reproduction runs included (CI runs it on the full install)
test-all:
	$(PYTHON) -m pytest -q -n 2 -m "slow or not slow"

bench:
	$(PYTHON) bench/bench_assemble.py
	$(PYTHON) bench/bench_reduce.py
	$(PYTHON) bench/bench_bound.py

clean:
	rm -rf build
