# Conda env for `snakemake --use-conda` (every rule runs the stockvol package).
channels:
  - conda-forge
dependencies:
  - python=3.11
  - numpy>=1.26,<2.5
  - scipy>=1.11,<1.18
  - rasterio>=1.3.9,<1.5
  - xarray
  - rioxarray>=0.15,<0.20
  - pyproj>=3.6,<3.8
  - matplotlib>=3.8,<3.12
  - netcdf4
  - pyyaml
  - pip
  - pip:
      - opencv-python-headless>=4.8,<5.2
      - -e ../
