# Conda users: `conda env create -f environment.yml` (same pins as `make setup`, from requirements.lock: among
# them jupyterlab 4.7.0 and jupytext 1.19.7, whose JupyterLab extension opens notebooks/*.py as notebooks;
# then `make lab`).
name: growlib
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r requirements.lock
      - -e .
