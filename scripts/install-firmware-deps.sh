#!/bin/sh
# Install the Debian packages the rig firmware build and its simavr software-in-the-loop tests
# need: the Arduino AVR core, the AVR toolchain and libsimavr. Installs only what is missing,
# runs `apt-get update` at most once, and is quiet when there is nothing to do.
set -eu

PACKAGES="arduino-core-avr gcc-avr avr-libc binutils-avr libsimavr-dev simavr libelf-dev pkg-config make gcc"

missing=""
for pkg in $PACKAGES; do
    if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed"; then
        missing="$missing $pkg"
    fi
done

[ -z "$missing" ] && exit 0

SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then
        SUDO="sudo"
    else
        echo "install-firmware-deps: need root (or sudo) to install:$missing" >&2
        exit 1
    fi
fi

echo "install-firmware-deps: installing$missing" >&2
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq >/dev/null
# shellcheck disable=SC2086
$SUDO apt-get install -y -qq --no-install-recommends $missing >/dev/null
