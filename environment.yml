# Conda users: `conda env create -f environment.yml` (same pins as `make setup`, from requirements.lock).
name: growlib
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r requirements.lock
      - -e .
