# The two commands a fresh machine needs: `make demo` and `make test`.
# `make demo` installs the show's runtime only (no PyTorch); `make train` adds PyTorch and onnx;
# `make test` adds what the tests need (dev + train). Each only adds to the same .venv.
PY := .venv/bin/python
# gcc >= 14 (Debian 13) turns this warning into an error in source-built C extensions.
PIP := CFLAGS="-Wno-error=incompatible-pointer-types" $(PY) -m pip install -q
STAMP := .venv/.installed
TRAIN_STAMP := .venv/.installed-train
TEST_STAMP := .venv/.installed-test

.PHONY: demo test bench train setup system-deps clean

demo: setup
	$(PY) app.py

test: system-deps $(TEST_STAMP)
	tools/with-services.sh $(PY) -m pytest

bench: system-deps $(TEST_STAMP)
	tools/with-services.sh $(PY) -m realtime.bench

train: $(TRAIN_STAMP)

setup: system-deps $(STAMP)

system-deps:
	@tools/install-system-deps.sh

$(STAMP): pyproject.toml
	python3 -m venv .venv
	$(PY) -m pip install -q --upgrade pip
	$(PIP) -e .
	touch $(STAMP)

$(TRAIN_STAMP): $(STAMP)
	$(PIP) -e '.[train]'
	touch $(TRAIN_STAMP)

$(TEST_STAMP): $(STAMP)
	$(PIP) -e '.[dev,train]'
	touch $(TEST_STAMP)

clean:
	rm -rf .venv
