# sparsevol: `make run` renders the built-in neurons data set; `make test` runs the suite.
CARGO ?= cargo
BIN := $(or $(CARGO_TARGET_DIR),target)/release/sparsevol

.PHONY: run view test deps test-deps build check bench clean vtk-compare

deps:
	@sh scripts/install-deps.sh run

test-deps:
	@sh scripts/install-deps.sh test
	@sh scripts/fetch-test-data.sh --no-apt

build: deps
	$(CARGO) build --release

run: build
	$(BIN) render --dataset neurons --out neurons.png
	$(BIN) stats --dataset neurons

# Opens the interactive window on the built-in neurons (needs a display; `make run` does not).
view: build
	$(BIN) view --dataset neurons

test: test-deps
	$(CARGO) test --no-fail-fast

check:
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --all-targets -- -D warnings
	@sh scripts/deny.sh

# sparsevol against VTK 9 at the same picture (docs/vtk.md; needs PyPI for the venv).
vtk-compare: build
	BIN=$(BIN) sh scripts/vtk-compare.sh

clean:
	$(CARGO) clean
