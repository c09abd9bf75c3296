# conda env create -f environment.yml && conda activate minireg
# CPU-only PyTorch keeps the environment small; drop "cpuonly" to get a CUDA build.
name: minireg
channels:
  - pytorch
  - conda-forge
dependencies:
  - python=3.11
  - pytorch>=2.2
  - cpuonly
  - numpy
  - scipy
  - matplotlib
  - tqdm
  - pillow
  - pip
  - pip:
      - -e ".[dev]"
