# Conda environment matching requirements.txt (the Makefile uses a plain venv; this is for conda users).
name: bkediff_minimal
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r requirements.txt
      - -e .
