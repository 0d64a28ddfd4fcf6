#!/bin/sh
# Install the Debian 13 packages of env/packages.txt into the running system.
# One script, three callers: the Dockerfile, the debootstrap tree built by ./fvk-env, and a
# Debian 13 user who runs it with sudo.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
list="$here/packages.txt"
pkgs=$(grep -v -e '^#' -e '^[[:space:]]*$' "$list" | tr '\n' ' ')
export DEBIAN_FRONTEND=noninteractive
apt-get update
# shellcheck disable=SC2086
apt-get install -y --no-install-recommends $pkgs
apt-get clean
rm -rf /var/lib/apt/lists/*
python3 -c "import dolfinx; print('dolfinx', dolfinx.__version__, 'installed')"
