# rvehom: two commands for a fresh machine.
#   make demo   create .venv if missing, install, run the main job on the embedded default scene
#   make test   create .venv if missing, install, run the test suite (MPI tests use the venv's mpirun)
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.rvehom-installed
OUT    ?= out/demo

.PHONY: demo test venv bench meshes clean

demo: $(STAMP)
	$(VENV)/bin/rvehom demo --out $(OUT)

test: $(STAMP)
	PATH=$(CURDIR)/$(VENV)/bin:$$PATH $(PY) -m pytest -q

venv: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || { P=$$(tools/find_python.sh) && $$P -m venv $(VENV); }
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@touch $(STAMP)

meshes: $(STAMP)
	$(VENV)/bin/python workflows/make_meshes.py

bench: $(STAMP)
	PATH=$(CURDIR)/$(VENV)/bin:$$PATH $(PY) bench/elastic_convergence.py

clean:
	rm -rf out .pytest_cache
