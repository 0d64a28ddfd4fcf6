# fvk_dolfinx on Debian: the same package lists and install script as ./fvk-env's host trees.
#   docker build -t fvk_dolfinx .                                   Debian 13, DOLFINx 0.9
#   docker build --build-arg SUITE=sid -t fvk_dolfinx:sid .         Debian unstable, DOLFINx 0.11
#   docker run --rm -v "$PWD/output:/opt/fvk_dolfinx/demos/output" fvk_dolfinx
#   docker run --rm fvk_dolfinx ./fvk-env tests/run_all.sh          the fast tier (README "Tests")
#   docker run --rm fvk_dolfinx ./fvk-env tests/run_all.sh --slow   the slow tier
ARG SUITE=trixie
FROM debian:${SUITE}
ARG SUITE

# The suite's package list (env/packages.txt for trixie, env/packages-sid.txt for sid) becomes
# the packages.txt that env/install-packages.sh reads.
COPY env/ /opt/fvk_dolfinx/env/
RUN set -eu; cd /opt/fvk_dolfinx/env; \
    case "$SUITE" in \
        trixie) ;; \
        sid) cp packages-sid.txt packages.txt ;; \
        *) echo "SUITE=$SUITE: use trixie (default) or sid" >&2; exit 2 ;; \
    esac; \
    sh install-packages.sh

COPY . /opt/fvk_dolfinx
WORKDIR /opt/fvk_dolfinx
RUN python3 -m pip install --break-system-packages --no-deps --no-build-isolation .

# Open MPI as root, quiet transports, off-screen pictures (fvk-env sets the same on every path).
ENV OMPI_ALLOW_RUN_AS_ROOT=1 \
    OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 \
    OMPI_MCA_btl=self,vader,sm \
    OMPI_MCA_rmaps_base_oversubscribe=1 \
    OMPI_MCA_mpi_yield_when_idle=1 \
    PYVISTA_OFF_SCREEN=true \
    MPLBACKEND=Agg

# fvk-env finds dolfinx here and runs the command directly (under xvfb-run for pictures).
CMD ["./fvk-env", "python3", "demos/demo_edge_dislocation.py"]
