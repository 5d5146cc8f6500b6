# Super4DR: `make demo` and `make test` are the quick start; both set up .venv on first use.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
# Every ROS process started from here runs with loopback-only discovery (config/ros_env.sh).
ROSENV := source config/ros_env.sh && export AMENT_PREFIX_PATH="$(CURDIR)/$(VENV)$${AMENT_PREFIX_PATH:+:$$AMENT_PREFIX_PATH}" && export PATH="$(CURDIR)/$(VENV)/bin:$$PATH"
PROJECT_SOURCES := $(shell find super4dr_core super4dr_ros msg_adapters -name '*.py' -o -name '*.xml' -o -name '*.yaml' -o -name '*.pt' -o -name '*.md' 2>/dev/null) \
	$(wildcard config/* launch/* scripts/* resource/*) setup.py setup.cfg package.xml
DATA ?= ../shared/data/vod_radar_xyz

.PHONY: setup demo test bench bench-soak bench-ablation bench-loo bench-features bench-radarscenes bench-objective bench-mapping-convergence bench-mapping-ablation bench-mapping-fern bench-mapping-odometry clean
setup: $(VENV)/.project-stamp

$(VENV)/.deps-stamp: requirements.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	touch $@

# Non-editable install: pip only installs data_files (ament index marker, lib/ shims, share/) that way.
# Then the numba kernels are compiled into the installed package's cache (30-40 s once per install).
$(VENV)/.project-stamp: $(VENV)/.deps-stamp $(PROJECT_SOURCES)
	$(PY) -m pip install -q --no-deps --no-build-isolation .
	rm -rf build *.egg-info
	$(VENV)/bin/super4dr warm-up  # numba kernels into the installed package's cache: nodes start in seconds
	touch $@

demo: setup
	$(ROSENV) && $(PY) -m super4dr_ros.demo --out out/demo

# the installed package (test/conftest.py; `python -m pytest` would put the source tree first on sys.path)
test: setup
	$(ROSENV) && SUPER4DR_TEST_INSTALLED=1 $(VENV)/bin/pytest -q test

bench: setup
	$(ROSENV) && $(PY) bench/bench_odometry.py --data $(DATA) && $(PY) bench/bench_node_latency.py && $(PY) bench/bench_cold_start.py \
		&& $(PY) bench/bench_dense.py \
		&& $(PY) bench/bench_simulate.py \
		&& $(PY) bench/bench_mapping.py --speed --quality \
		&& $(PY) bench/bench_soak.py && $(PY) bench/bench_soak.py --mode learned

bench-soak: setup  # 10 minutes of 15 Hz x 5,000-point scans + 10 Hz images into both nodes, geometric then learned (28 min: the recording is simulated once)
	$(ROSENV) && $(PY) bench/bench_soak.py && $(PY) bench/bench_soak.py --mode learned

bench-ablation: setup  # the loss ablation over three seeds (trains 21 networks, one epoch each: about 110 min)
	$(ROSENV) && $(PY) bench/bench_loss_ablation.py --data $(DATA) --seeds 0 1 2

bench-loo: setup  # the shipped training recipe, leave-one-out over the VoD bags (5 trainings: about 35 min)
	$(ROSENV) && $(PY) bench/bench_odometry_loo.py --data $(DATA) --yaw

FEATURES_ARGS = --seconds 20 --epochs 3 --train-seeds 0 1 2 --test-seeds 10 11 --threads 1 --seeds 0 1 2
bench-features: setup  # feature vs xyz-only model vs geometric on held-out simulated drives, confidence AUROC, 3 training seeds each (about 60 min: the two models in parallel)
	$(ROSENV) && $(PY) bench/bench_features.py $(FEATURES_ARGS) --models features --out out/bench/features/features & pid=$$!; \
		$(ROSENV) && $(PY) bench/bench_features.py $(FEATURES_ARGS) --models xyz --out out/bench/features/xyz; rc=$$?; wait $$pid && exit $$rc

bench-radarscenes: setup  # feature vs xyz-only model vs geometric on held-out time ranges of RadarScenes seq105, AUROC from its labels (about 17 min: two trainings in parallel)
	$(ROSENV) && $(PY) bench/bench_radarscenes.py --models features --geometric --out out/bench/radarscenes & pid=$$!; \
		$(ROSENV) && $(PY) bench/bench_radarscenes.py --models xyz --out out/bench/radarscenes; rc=$$?; wait $$pid && exit $$rc

bench-objective: setup  # each loss term at the ground-truth, teacher, untrained and trained steps; the teacher's accuracy (15 min)
	$(ROSENV) && $(PY) bench/diagnose_objective.py --windows 12 && $(PY) bench/diagnose_objective.py --windows 12 \
		--target-poses gt --out out/bench/objective_diagnosis_gt_target.json && $(PY) bench/bench_teacher.py

bench-mapping-convergence: setup  # a 50-view, 50k-gaussian run of the default 1500 iterations and a 4x longer one (39 min)
	$(ROSENV) && $(PY) bench/bench_mapping.py --convergence --iterations 1500

bench-mapping-ablation: setup  # the paper's module ablation on the simulated street (7 runs; 500 iterations each: 20 min)
	$(ROSENV) && $(PY) bench/bench_mapping.py --ablation --iterations 500

bench-mapping-odometry: setup  # issue 22: the demo's map job from planar / 6-DoF odometry vs ground-truth poses, seeds 0 and 1 (6 runs: about 30 min)
	$(ROSENV) && $(PY) bench/bench_mapping.py --odometry-poses --seeds 0 1 --registration planar 6dof

bench-mapping-fern: setup  # LLFF fern: the map from a reference initialization (the ceiling) and the module ablation (32 min)
	$(ROSENV) && $(PY) bench/bench_mapping.py --ceiling --iterations 1000 \
		&& $(PY) bench/bench_mapping.py --ablation --scene fern --iterations 1000

clean:
	rm -rf $(VENV) out build *.egg-info
