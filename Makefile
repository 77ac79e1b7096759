# make demo: the decoupled-vs-coupled comparison on the default arm.  make test: the test suite.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench bench-peers identify identify-hardware fuzz sysid-fuzz mutation clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,viz]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/nmpc-arm compare --out results/demo --json results/demo/compare.json

# The suite on both cores (pytest-xdist; tests/conftest.py shares the compiled-code cache between the workers).
PYTEST_WORKERS ?= 2
test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(PYTEST_WORKERS)

# The fuzz properties of the test suite with many more cases (the suite itself runs 40 per property).
fuzz: $(STAMP)
	NMPC_ARM_FUZZ_EXAMPLES=3000 $(BIN)/python -m pytest -q tests/test_fuzz_inputs.py tests/test_fuzz_controllers.py

# Identification on many random plants (20-50 % off the preset; the suite draws one grub open loop on the
# plant and one through the runner): 8 grubs on the plant, 4 through the runner (default sensors, 40 s each),
# 2 arms (the arms dominate: tens of minutes on 2 cores).
sysid-fuzz: $(STAMP)
	NMPC_ARM_SYSID_PLANTS=8 NMPC_ARM_SYSID_RUNNER_PLANTS=4 NMPC_ARM_SYSID_ARM_PLANTS=2 \
		$(BIN)/python -m pytest -q tests/test_sysid_random.py

# Mutation testing of the safety-critical modules (cosmic-ray; long: tens of minutes on 2 cores).
mutation: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[mutation]'
	$(BIN)/python tools/mutation.py

lint: $(STAMP)
	$(BIN)/ruff check nmpc_arm tests experiments benchmarks

bench: $(STAMP)
	$(BIN)/nmpc-arm bench --json results/bench.json

# The coupled NMPC's OCP in CasADi Opti, rockit and do-mpc: equivalence with CoupledNmpc at tol 1e-10, then an
# interleaved timing run with the project's controllers (benchmarks/peers/run.py; installs the extra).
# PEERS_ARGS: further options, e.g. PEERS_ARGS='--steps 200 --peers casadi-opti'.
PEERS_ARGS ?=
bench-peers: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[peers]'
	mkdir -p results
	$(BIN)/python -m benchmarks.peers.run --json results/bench_peers.json $(PEERS_ARGS)

# Regenerate the identified parameter files the experiments' controllers use (about 2 minutes). They were
# identified in 'plant' mode (open loop on the plant, sysid's own noise model), which every figure in docs/
# comes from; `--plant runner` (the CLI default: through the runner with the simulator's sensors) is the more
# faithful pipeline, within 2.1 % (grub) / 0.7 % (arm) of the truth — switching means rerunning the experiments.
# Both model forms of both arms: coupled (nmpc*, the -do variants, four-state-gff; estimators) and the paper's
# per-joint forms (decoupled: four-state, two-state-torque; impedance: two-state). experiments/models.py picks.
identify: $(STAMP)
	$(BIN)/nmpc-arm sysid --plant plant --profile ideal --params grub --out results/sysid_grub \
		--json results/sysid_grub/sysid.json
	$(BIN)/nmpc-arm sysid --plant plant --profile ideal --params king_louie_arm --out results/sysid_arm \
		--json results/sysid_arm/sysid.json
	$(BIN)/nmpc-arm sysid --plant plant --profile ideal --params grub --model-form decoupled --out results/sysid_grub_decoupled \
		--json results/sysid_grub_decoupled/sysid.json
	$(BIN)/nmpc-arm sysid --plant plant --profile ideal --params king_louie_arm --model-form decoupled \
		--out results/sysid_arm_decoupled --json results/sysid_arm_decoupled/sysid.json
	cp results/sysid_grub/grub_identified.toml results/sysid_arm/king_louie_arm_identified.toml nmpc_arm/data/
	cp results/sysid_grub_decoupled/grub_identified_*.toml results/sysid_arm_decoupled/king_louie_arm_identified_*.toml \
		nmpc_arm/data/

# The same three model forms identified on the HARDWARE plant profile (`--profile hardware`), through the real
# loop (`--plant runner`: commands, measured pressures, sensor angles, as on the rig), into
# nmpc_arm/data/hardware/ (same file names; nmpc_arm/models.py picks them when the plant profile is hardware).
# The controllers' model forms do not contain the hardware's effects, so these fit it only approximately:
# results/sysid_hw_*/sysid.json holds the fit quality (docs/model.md, 'The hardware profile'). The grub's coupled
# fit holds γ0 at its bench value (--fix): on the hardware its free fit collapses the common scale (γ ~ 1e-4),
# which the accelerometer EKF built on it cannot survive; the arm's coupled scale is observable (gravity on each
# joint depends on the others). The arm's per-joint forms hold γ0 at its bench value too: free, their scale
# leaves the plausible range (shoulder flexion γ0 = 17.7 N·m/kPa against the preset's 0.16; docs/sysid.md).
HW_DATA := nmpc_arm/data/hardware
identify-hardware: $(STAMP)
	mkdir -p $(HW_DATA)
	$(BIN)/nmpc-arm sysid --profile hardware --params grub --fix gamma0_nm_per_kpa --out results/sysid_hw_grub \
		--json results/sysid_hw_grub/sysid.json
	$(BIN)/nmpc-arm sysid --profile hardware --params grub --model-form decoupled \
		--out results/sysid_hw_grub_decoupled --json results/sysid_hw_grub_decoupled/sysid.json
	cp results/sysid_hw_grub/grub_identified.toml results/sysid_hw_grub_decoupled/grub_identified_*.toml $(HW_DATA)/
	$(BIN)/nmpc-arm sysid --profile hardware --params king_louie_arm --out results/sysid_hw_arm \
		--json results/sysid_hw_arm/sysid.json
	$(BIN)/nmpc-arm sysid --profile hardware --params king_louie_arm --model-form decoupled --fix gamma0_nm_per_kpa \
		--out results/sysid_hw_arm_decoupled --json results/sysid_hw_arm_decoupled/sysid.json
	cp results/sysid_hw_arm/king_louie_arm_identified.toml \
		results/sysid_hw_arm_decoupled/king_louie_arm_identified_*.toml $(HW_DATA)/

clean:
	rm -rf $(VENV) results build *.egg-info
