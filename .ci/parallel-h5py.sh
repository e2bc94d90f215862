#!/usr/bin/env bash
# A second environment, .venv-par, with h5py built against Debian's parallel HDF5 (Open MPI),
# for the collective (mpio) checkpoint writer. Idempotent; about 5 minutes the first time.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -x .venv-par/bin/python ] && .venv-par/bin/python -c \
    "import h5py, sys; sys.exit(0 if h5py.get_config().mpi else 1)" 2>/dev/null; then
  exit 0
fi
if ! dpkg -s libhdf5-openmpi-dev >/dev/null 2>&1; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get -o DPkg::Lock::Timeout=600 install -y -qq \
    --no-install-recommends libhdf5-openmpi-dev
fi
python3 -m venv .venv-par
.venv-par/bin/pip install -q mpi4py "cython>=3,<4" "numpy>=2" pkgconfig "setuptools>=77"
CC=mpicc.openmpi HDF5_MPI=ON HDF5_PKGCONFIG_NAME=hdf5-openmpi \
  .venv-par/bin/pip install -q --no-cache-dir --no-build-isolation --no-binary=h5py h5py
.venv-par/bin/pip install -q numba click pyyaml "pydantic>=2.6" "numpy-stl>=3.0" pytest
.venv-par/bin/pip install -q --no-deps -e .
