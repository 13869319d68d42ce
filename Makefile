# The two commands the README leads with. Both create .venv and install what they need.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DEMO_DIR ?= demo_out

.PHONY: demo test setup clean

$(STAMP): pyproject.toml scripts/setup.sh
	VENV=$(VENV) bash scripts/setup.sh

setup: $(STAMP)

# The main job on the synthetic default: a small synthetic dataset, validated and summarised.
demo: $(STAMP)
	$(VENV)/bin/gsf-data synth --out $(DEMO_DIR)/synth_hd --logs 4 --frames 20 --rig panoramic --seed 0 --workers 2
	$(VENV)/bin/gsf-data validate $(DEMO_DIR)/synth_hd
	$(VENV)/bin/gsf-data info $(DEMO_DIR)/synth_hd

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/pytest

clean:
	rm -rf $(DEMO_DIR)
