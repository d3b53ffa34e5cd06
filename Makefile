# The two commands a fresh machine needs: `make demo` and `make test`.
PY := .venv/bin/python
STAMP := .venv/.installed

.PHONY: demo test bench setup system-deps clean

demo: setup
	$(PY) app.py

test: setup
	tools/with-services.sh $(PY) -m pytest

bench: setup
	tools/with-services.sh $(PY) -m realtime.bench

setup: system-deps $(STAMP)

system-deps:
	@tools/install-system-deps.sh

$(STAMP): pyproject.toml
	python3 -m venv .venv
	$(PY) -m pip install -q --upgrade pip
	# gcc >= 14 (Debian 13) turns this warning into an error in source-built C extensions.
	CFLAGS="-Wno-error=incompatible-pointer-types" $(PY) -m pip install -q -e '.[dev,train]'
	touch $(STAMP)

clean:
	rm -rf .venv
