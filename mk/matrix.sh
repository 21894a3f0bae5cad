#!/usr/bin/env bash
# A make target on Debian 12 and 13 both. The machine's own release runs it as it is; each other
# release runs it in a debootstrap chroot kept under .cache/debian-<codename>/ (git-ignored, ~3 GB
# with QGIS), with this checkout bind-mounted at /src and venvs and web tools of its own
# (.venv-<codename>, .venv-qgis-<codename>, .cache/web-<codename>; the host's Node builds
# .cache/web). The make files install what is missing there, as on a fresh machine of that release.
# Needs root and the Debian mirror.
#
#   mk/matrix.sh test [codename...]       make test: library, web viewer, QGIS (make test-matrix)
#   mk/matrix.sh test-qgis [codename...]  the QGIS suite alone (make test-qgis-matrix)
#
# Codenames default to: bookworm trixie. TESTS and QGIS_TESTS (the pytest selections of the Makefile
# and mk/qgis.mk) pass through to each release.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
MIRROR=${LSGIS_DEBIAN_MIRROR:-http://deb.debian.org/debian}
target=${1:-}
case "$target" in
  test|test-qgis) shift ;;
  *) echo "usage: mk/matrix.sh test|test-qgis [codename...]" >&2; exit 2 ;;
esac
releases=("$@")
[ ${#releases[@]} -gt 0 ] || releases=(bookworm trixie)
host=$(. /etc/os-release 2>/dev/null && echo "${VERSION_CODENAME:-}")

if [ "$(id -u)" != 0 ]; then
  echo "lsgis: the matrix makes Debian chroots and needs root (sudo make $target-matrix)" >&2
  exit 1
fi

# The make command for a chroot of release $1: the host's venvs and web tools are built for the
# host's Python and Node, so each release gets its own.
make_command() {
  case "$target" in
    test) echo "make test VENV=.venv-$1 QGIS_VENV=.venv-qgis-$1 WEB_CACHE=.cache/web-$1" ;;
    test-qgis) echo "make -f mk/qgis.mk test-qgis QGIS_VENV=.venv-qgis-$1" ;;
  esac
}

# Run bash script $2 as root of chroot $1. A private mount namespace whose root is pivoted onto the
# chroot, rather than chroot(2): the kernel refuses user namespaces to a chrooted process, and the
# fault tests need one (unshare -rm); the mounts also vanish with the namespace, however it ends.
in_release() {
  unshare --mount --propagation private /bin/bash -c '
    set -e
    dir=$1 src=$2
    mount --bind "$dir" "$dir"
    mount -t proc proc "$dir/proc"
    mount --rbind /dev "$dir/dev"
    mount --rbind /sys "$dir/sys"
    mount --bind "$src" "$dir/src"
    cd "$dir" && mkdir -p .old-root && pivot_root . .old-root
    cd / && umount -l /.old-root && rmdir /.old-root
    exec env -i "${@:3}"' _ "$1" "$ROOT" \
    HOME=/root LANG=C.UTF-8 PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    PIP_CERT=/etc/ssl/host-ca-certificates.crt SSL_CERT_FILE=/etc/ssl/host-ca-certificates.crt \
    REQUESTS_CA_BUNDLE=/etc/ssl/host-ca-certificates.crt NODE_EXTRA_CA_CERTS=/etc/ssl/host-ca-certificates.crt \
    ${TESTS+"TESTS=$TESTS"} ${QGIS_TESTS+"QGIS_TESTS=$QGIS_TESTS"} \
    ${http_proxy+"http_proxy=$http_proxy"} ${https_proxy+"https_proxy=$https_proxy"} \
    ${no_proxy+"no_proxy=$no_proxy"} /bin/bash -c "$2"
}

status=0
summary=()
for rel in "${releases[@]}"; do
  SECONDS=0
  if [ "$rel" = "$host" ]; then
    echo "== $rel (this machine): make $target"
    if make "$target"; then result=passed; else result=FAILED; status=1; fi
    summary+=("$rel (this machine): $result in $((SECONDS / 60)) min $((SECONDS % 60)) s")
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
  # The host's trust (a network behind a TLS-inspecting proxy has its CA here), so pip and npm work
  # inside. A file of its own: installing ca-certificates in the chroot rewrites the system bundle
  # from Debian's list alone.
  mkdir -p "$dir/etc/ssl"
  cp /etc/ssl/certs/ca-certificates.crt "$dir/etc/ssl/host-ca-certificates.crt"
  command=$(make_command "$rel")
  echo "== $rel (chroot .cache/debian-$rel): $command"
  # make and the tools the project's own make files need; the rest (python3-venv, QGIS, Chromium,
  # Node) comes from the make files themselves.
  if in_release "$dir" '
      set -e
      command -v make >/dev/null || { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq make ca-certificates >/dev/null; }
      cd /src && '"$command"
  then result=passed; else result=FAILED; status=1; fi
  summary+=("$rel (chroot): $result in $((SECONDS / 60)) min $((SECONDS % 60)) s")
done
printf '%s\n' "matrix (make $target):" "${summary[@]/#/  }"
exit $status
