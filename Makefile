# rvehom: two commands for a fresh machine.
#   make demo   create .venv if missing, install, run the main job on the embedded default scene
#   make test   create .venv if missing, install, run the test suite (MPI tests use the venv's mpirun)
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.rvehom-installed
OUT    ?= out/demo

.PHONY: demo test venv bench bench-extras meshes table2 yield-surface clean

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

# the studies (minutes each); peers need the optional extras: make bench-extras
bench: $(STAMP)
	PATH=$(CURDIR)/$(VENV)/bin:$$PATH $(PY) bench/elastic_convergence.py
	PATH=$(CURDIR)/$(VENV)/bin:$$PATH $(PY) bench/explicit_speed.py --write-results
	PATH=$(CURDIR)/$(VENV)/bin:$$PATH $(PY) bench/fracture_cost.py

bench-extras: $(STAMP)
	$(PY) -m pip install -q --build-constraint bench/constraints-extras.txt -c bench/constraints-extras.txt -e '.[bench]'

table2: $(STAMP)
	PATH=$(CURDIR)/$(VENV)/bin:$$PATH $(PY) workflows/table2.py

yield-surface: $(STAMP)
	PATH=$(CURDIR)/$(VENV)/bin:$$PATH $(VENV)/bin/mpirun -n 2 $(PY) workflows/yield_surface.py --mesh meshes/rectangular_95.msh --rates 10 100 1000 -o out/yield_surface

clean:
	rm -rf out .pytest_cache
