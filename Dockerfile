# fvk_dolfinx on Debian 13: the same package list and install script as ./fvk-env's host tree.
#   docker build -t fvk_dolfinx .
#   docker run --rm -v "$PWD/output:/opt/fvk_dolfinx/demos/output" fvk_dolfinx
#   docker run --rm fvk_dolfinx ./fvk-env tests/run_all.sh
FROM debian:trixie

COPY env/ /opt/fvk_dolfinx/env/
RUN sh /opt/fvk_dolfinx/env/install-packages.sh

COPY . /opt/fvk_dolfinx
WORKDIR /opt/fvk_dolfinx
RUN python3 -m pip install --break-system-packages --no-deps --no-build-isolation .

# Open MPI as root, quiet transports, off-screen pictures (fvk-env sets the same on every path).
ENV OMPI_ALLOW_RUN_AS_ROOT=1 \
    OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 \
    OMPI_MCA_btl=self,vader,sm \
    OMPI_MCA_rmaps_base_oversubscribe=1 \
    PYVISTA_OFF_SCREEN=true \
    MPLBACKEND=Agg

# fvk-env finds dolfinx here and runs the command directly (under xvfb-run for pictures).
CMD ["./fvk-env", "python3", "demos/demo_edge_dislocation.py"]
