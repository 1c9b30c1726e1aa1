# The two commands of the README: `make demo` and `make test`. Both set up .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SAMPLES := bathroom kitchen shelf
DEMO_SESSION := sample_sessions/kitchen
GRASP_SESSION := sample_sessions/pantry-reveal
RUN_OUT := occlugrasp-out/run-pantry

.PHONY: demo test lint setup clean sample-sessions

# The stamp is older than pyproject.toml when the dependencies changed: rebuild the venv.
$(STAMP): pyproject.toml
	rm -rf $(VENV)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

# The main job on the embedded default: the committed kitchen sample session.
demo: $(STAMP)
	$(BIN)/occlugrasp info $(DEMO_SESSION)
	$(BIN)/occlugrasp fuse $(DEMO_SESSION)
	$(BIN)/occlugrasp frontiers $(DEMO_SESSION)
	$(BIN)/occlugrasp plan $(DEMO_SESSION) --method optimize
	$(BIN)/occlugrasp plan $(DEMO_SESSION) --method sample --samples 200
	$(BIN)/occlugrasp grasp $(DEMO_SESSION)
	$(BIN)/occlugrasp status $(DEMO_SESSION)
	$(BIN)/occlugrasp grasp $(GRASP_SESSION)
	rm -rf $(RUN_OUT)
	$(BIN)/occlugrasp run --robot sim:pantry --method optimize --budget 90 --out $(RUN_OUT)
	$(BIN)/occlugrasp report $(DEMO_SESSION) --foxglove
	$(BIN)/occlugrasp report $(RUN_OUT) --foxglove
	@echo "artifacts and figures: occlugrasp-out/$(notdir $(DEMO_SESSION))/ and occlugrasp-out/$(notdir $(GRASP_SESSION))/"
	@echo "closed-loop run: $(RUN_OUT)/run.json and $(RUN_OUT)/run.png, recording $(RUN_OUT)/session"
	@echo "demo report: $(CURDIR)/occlugrasp-out/$(notdir $(DEMO_SESSION))/report/report.html"
	@echo "run report: $(CURDIR)/$(RUN_OUT)/report/report.html (3-D: $(RUN_OUT)/report/$(notdir $(RUN_OUT)).viz.mcap, opens in Foxglove)"

# Remake the committed sample sessions (same scene + seed => same content).
sample-sessions: $(STAMP)
	for s in $(SAMPLES); do $(BIN)/occlugrasp sim record --scene $$s --seed 0 --out sample_sessions/$$s --force; done
	for s in kitchen bathroom pantry; do $(BIN)/occlugrasp sim record --scene $$s --seed 0 --motion reveal --out sample_sessions/$$s-reveal --force; done

lint: $(STAMP)
	$(BIN)/ruff check occlugrasp_cli tests bench
	$(BIN)/ruff format --check occlugrasp_cli tests bench
	$(BIN)/mypy

# The report tests render pages in headless Chromium (Debian's package): install it when it is missing
# and apt is there (as root); without it those tests are skipped, except in CI, where they fail.
CHROMIUM := /usr/bin/chromium

test: lint
	@if [ ! -x $(CHROMIUM) ] && command -v apt-get >/dev/null 2>&1; then \
		echo "installing chromium for the report tests"; \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
			|| echo "could not install chromium (not root?): the browser tests will be skipped outside CI"; \
	fi
	$(BIN)/python -m pytest

clean:
	rm -rf $(VENV) occlugrasp-out
