# Two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# The CPU build of torch; a plain `pip install torch` would pull a multi-GB CUDA build.
TORCH_PIN ?= torch==2.13.0

.PHONY: demo test test-expensive lint clean
# Arguments of the end-to-end job, e.g. `make demo DEMO_ARGS="--minutes 2 --episodes 50"`.
DEMO_ARGS ?=

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

$(VENV)/.installed: $(BIN)/python pyproject.toml
	$(BIN)/pip install -q $(TORCH_PIN)
	$(BIN)/pip install -q -e .
	touch $@

$(VENV)/.installed-dev: $(VENV)/.installed pyproject.toml
	$(BIN)/pip install -q $(TORCH_PIN) -e ".[dev]"
	touch $@

$(VENV)/.installed-demo: $(VENV)/.installed pyproject.toml
	$(BIN)/pip install -q $(TORCH_PIN) -e ".[plot]"
	touch $@

# The main job: physics sandbox, then expert demonstrations -> two-step DQN training (fast
# recipe) -> evaluation -> Fig. 5/6 -> GIF of the trained agent, all under runs/demo/.
demo: $(VENV)/.installed-demo
	$(BIN)/python examples/sandbox_rotate.py --quiet
	$(BIN)/python examples/train_end_to_end.py --out runs/demo $(DEMO_ARGS)

test: $(VENV)/.installed-dev
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -q

test-expensive: $(VENV)/.installed-dev
	$(BIN)/python -m pytest -q -m expensive

lint: $(VENV)/.installed-dev
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
