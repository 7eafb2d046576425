# GeminiPainter: every target installs what is missing first (deploy/install-deps.sh).
SHELL := /bin/bash
CARGO ?= cargo
LISTEN ?= 127.0.0.1:8080
AGENT_LISTEN ?= 127.0.0.1:50051

.PHONY: deps build run test bench bench-http fmt lint check-layers clean

deps:
	@./deploy/install-deps.sh

build: deps
	$(CARGO) build --release --workspace --bins

run: deps
	@./deploy/run-local.sh

test: deps
	$(CARGO) build --workspace --bins
	$(CARGO) test --workspace --no-fail-fast

bench: deps
	$(CARGO) bench --workspace

bench-http: deps
	@WITH_BENCH_TOOLS=1 ./deploy/install-deps.sh
	@./deploy/bench-http.sh

fmt:
	$(CARGO) fmt --all

# Formatting, clippy with warnings as errors, and the one-way layer rule (services/*/layers.toml).
lint: deps
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
	python3 tools/check-layers.py --self-test
	python3 tools/check-layers.py

check-layers:
	python3 tools/check-layers.py --self-test
	python3 tools/check-layers.py

clean:
	$(CARGO) clean
