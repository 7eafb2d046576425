# GeminiPainter: every target installs what is missing first (deploy/install-deps.sh).
SHELL := /bin/bash
CARGO ?= cargo
LISTEN ?= 127.0.0.1:8080
AGENT_LISTEN ?= 127.0.0.1:50051

.PHONY: deps browser-deps build run test schemathesis screenshots verify-systemd container-smoke bench bench-http fmt lint check-layers clean

deps:
	@./deploy/install-deps.sh

# Headless Chromium + chromedriver for the page tests (tests/tests/browser.rs).
browser-deps:
	@./deploy/install-browser.sh

build: deps
	$(CARGO) build --release --workspace --bins

run: deps
	@./deploy/run-local.sh

test: deps browser-deps
	$(CARGO) build --workspace --bins
	$(CARGO) test --workspace --no-fail-fast
	@./deploy/verify-systemd.sh
	@./deploy/schemathesis.sh

# Schemathesis against /openapi.json of the debug binaries (a venv from PyPI, pinned; part
# of `make test`). SCHEMATHESIS_EXAMPLES=N per operation and pass.
schemathesis: deps
	$(CARGO) build --workspace --bins
	@./deploy/schemathesis.sh

# The container image, built without a registry (debootstrap base + podman import) and run
# with two simulated agents through one portrait (deploy/container-smoke.sh).
container-smoke: deps
	$(CARGO) build --release --workspace --bins
	@WITH_CONTAINER_TOOLS=1 ./deploy/install-deps.sh
	@./deploy/container-smoke.sh

# The systemd units: `systemd-analyze verify` and a ceiling on `systemd-analyze security`.
verify-systemd:
	$(CARGO) build --workspace --bins
	@./deploy/verify-systemd.sh

# Re-runs the page tests and keeps their screenshots in docs/screenshots (shown in the README).
screenshots: deps browser-deps
	$(CARGO) build --workspace --bins
	SCREENSHOTS=docs $(CARGO) test -p painter-system-tests --test browser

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
include deploy/sketches.mk
