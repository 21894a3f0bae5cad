#!/usr/bin/env bash
# The QGIS suite on the other Debian release too: Debian 12 (QGIS 3.22) and Debian 13 (QGIS 3.40).
# The machine's own release runs as `make test-qgis`; each other release runs in a debootstrap
# chroot kept under .cache/debian-<codename>/ (git-ignored, ~3 GB with QGIS), with this checkout
# bind-mounted at /src and its own venv (.venv-qgis-<codename>). Needs root and the Debian mirror.
#
#   mk/qgis-matrix.sh [codename...]     default: bookworm trixie
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
MIRROR=${LSGIS_DEBIAN_MIRROR:-http://deb.debian.org/debian}
releases=("$@")
[ ${#releases[@]} -gt 0 ] || releases=(bookworm trixie)
host=$(. /etc/os-release 2>/dev/null && echo "${VERSION_CODENAME:-}")

if [ "$(id -u)" != 0 ]; then
  echo "lsgis: the QGIS matrix makes Debian chroots and needs root (sudo make test-qgis-matrix)" >&2
  exit 1
fi

status=0
summary=()
for rel in "${releases[@]}"; do
  if [ "$rel" = "$host" ]; then
    echo "== $rel (this machine)"
    if make test-qgis; then summary+=("$rel: passed"); else summary+=("$rel: FAILED"); status=1; fi
    continue
  fi
  dir="$ROOT/.cache/debian-$rel"
  if [ ! -x "$dir/usr/bin/python3" ] || [ ! -f "$dir/.lsgis-base" ]; then
    command -v debootstrap >/dev/null || { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debootstrap >/dev/null; }
    echo "lsgis: making a Debian $rel chroot in .cache/debian-$rel (a few minutes)"
    rm -rf "$dir"
    mkdir -p "$dir"
    debootstrap --variant=minbase "$rel" "$dir" "$MIRROR" >/dev/null
    touch "$dir/.lsgis-base"
  fi
  mkdir -p "$dir/src" "$dir/proc" "$dir/sys" "$dir/dev"
  cp /etc/resolv.conf "$dir/etc/resolv.conf"
  # The host's trust (a network behind a TLS-inspecting proxy has its CA here), so pip works inside.
  cp /etc/ssl/certs/ca-certificates.crt "$dir/etc/ssl/certs/ca-certificates.crt" 2>/dev/null || true
  mounted=()
  cleanup() { for ((k=${#mounted[@]}-1; k>=0; k--)); do umount -l "${mounted[k]}" 2>/dev/null || true; done; mounted=(); }
  trap cleanup EXIT
  mount -t proc proc "$dir/proc" && mounted+=("$dir/proc")
  mount --rbind /dev "$dir/dev" && mounted+=("$dir/dev")
  mount -t sysfs sys "$dir/sys" && mounted+=("$dir/sys")
  mount --bind "$ROOT" "$dir/src" && mounted+=("$dir/src")
  echo "== $rel (chroot .cache/debian-$rel)"
  # make and the tools the project's own make files need; QGIS itself comes from mk/qgis.mk, as on a
  # fresh machine of that release.
  if chroot "$dir" /bin/bash -c '
      set -e
      command -v make >/dev/null || { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq make ca-certificates >/dev/null; }
      cd /src && HOME=/root PIP_CERT=/etc/ssl/certs/ca-certificates.crt SSL_CERT_FILE=/etc/ssl/certs/ca-certificates.crt make -f mk/qgis.mk test-qgis QGIS_VENV=.venv-qgis-'"$rel"
  then summary+=("$rel: passed"); else summary+=("$rel: FAILED"); status=1; fi
  cleanup
  trap - EXIT
done
printf '%s\n' "QGIS matrix:" "${summary[@]/#/  }"
exit $status
