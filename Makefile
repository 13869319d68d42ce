# The two commands the README leads with. Both create .venv and install what they need.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DEMO_DIR ?= demo_out

.PHONY: demo test setup clean

$(STAMP): pyproject.toml scripts/setup.sh
	VENV=$(VENV) bash scripts/setup.sh

setup: $(STAMP)

# The main job on the synthetic default: a small synthetic HD dataset; the visibility of every
# box (which boxes are fair to score); the simulated LD LiDAR; the paper's LiDAR table for both;
# a tiny HD LiDAR detector trained for a few minutes, its evaluation report, the same model on
# the LD data, and one frame drawn HD beside LD.
demo: $(STAMP)
	$(VENV)/bin/gsf-data synth --out $(DEMO_DIR)/synth_hd --logs 5 --frames 20 --rig panoramic --seed 0 --workers 2
	$(VENV)/bin/gsf-data validate $(DEMO_DIR)/synth_hd
	$(VENV)/bin/gsf-data info $(DEMO_DIR)/synth_hd
	$(VENV)/bin/gsf-data visibility $(DEMO_DIR)/synth_hd --out $(DEMO_DIR)/synth_hd_vis
	$(VENV)/bin/gsf-data simulate-lidar $(DEMO_DIR)/synth_hd_vis --out $(DEMO_DIR)/synth_ld --beams 13 --azimuth-subsample 10 --pd-map builtin:ld --workers 2
	$(VENV)/bin/gsf-data validate $(DEMO_DIR)/synth_ld
	$(VENV)/bin/gsf-data lidar-stats $(DEMO_DIR)/synth_hd_vis --category car
	$(VENV)/bin/gsf-data lidar-stats $(DEMO_DIR)/synth_ld --category car
	$(VENV)/bin/gsf-model train --config hd_lidar_tiny --data $(DEMO_DIR)/synth_hd_vis --out $(DEMO_DIR)/run_hd_tiny --epochs 20
	$(VENV)/bin/gsf-eval report $(DEMO_DIR)/run_hd_tiny --max-range 51.2
	$(VENV)/bin/gsf-model predict --run $(DEMO_DIR)/run_hd_tiny --data $(DEMO_DIR)/synth_ld --out $(DEMO_DIR)/run_hd_on_ld
	$(VENV)/bin/gsf-eval report $(DEMO_DIR)/run_hd_on_ld --max-range 51.2
	$(VENV)/bin/gsf-data render $(DEMO_DIR)/synth_ld --compare $(DEMO_DIR)/synth_hd_vis --frame 0 --out $(DEMO_DIR)/renders
	@echo "report: $(DEMO_DIR)/run_hd_tiny/eval/report.md (the same model on LD data: $(DEMO_DIR)/run_hd_on_ld/eval/report.md)"
	@echo "pictures: $(DEMO_DIR)/renders/ (one frame, HD beside LD), $(DEMO_DIR)/run_hd_tiny/eval/gallery/; notebooks/ read $(DEMO_DIR)"

# nuscenes-devkit pins numpy < 2: the tests that check gsf against it run it from its own
# environment (built once; where it cannot be built they skip, saying so)
.venv-nuscenes/.installed: scripts/nuscenes_env.sh
	bash scripts/nuscenes_env.sh

test: $(STAMP) .venv-nuscenes/.installed
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(VENV)/bin/pytest

clean:
	rm -rf $(DEMO_DIR)
