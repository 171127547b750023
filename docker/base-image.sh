#!/bin/sh
# A stand-in for python:3.11-slim made from Debian's packages, for a Docker engine that reaches
# no image registry: Debian bookworm (debootstrap's minbase variant, from this machine's APT
# mirror) with Debian's Python 3.11 in a virtual environment, /opt/venv, first on PATH
# (`python`, `python3`, `python3.11` and `pip` answer as in python:3.11-slim). It trusts this
# machine's own certificate authorities (/usr/local/share/ca-certificates) and its pip uses
# this machine's package index settings (index URLs, trusted hosts, proxy): the image build's
# `pip install` reaches the index the way this machine's pip does.
#
#   docker/base-image.sh [NAME]        # as root; NAME defaults to qswarm-base:bookworm
#   docker build --network host --build-arg BASE=qswarm-base:bookworm -f docker/Dockerfile -t qswarm .
#
# Needs debootstrap and a running Docker engine; 3 minutes (mostly downloads), an image of 191 MB.
set -eu
name=${1:-qswarm-base:bookworm}

# this machine's Debian mirror (its first deb822 source, else its first sources.list line)
mirror=$(sed -n 's/^URIs:[[:space:]]*\([^[:space:]]*\).*/\1/p' /etc/apt/sources.list.d/*.sources \
         2>/dev/null | head -n 1)
if [ -z "$mirror" ] && [ -f /etc/apt/sources.list ]; then
    mirror=$(awk '$1 == "deb" { for (i = 2; i <= NF; i++) if ($i !~ /^\[/ && $i !~ /\]$/) {
                 print $i; exit } }' /etc/apt/sources.list)
fi

root=$(mktemp -d)
trap 'rm -rf "$root"' EXIT
# shellcheck disable=SC2086  # (no mirror: debootstrap's default)
debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates bookworm "$root" \
    $mirror > "$root.log" 2>&1 || { tail -n 20 "$root.log" >&2; rm -f "$root.log"; exit 1; }
rm -f "$root.log"

if ls /usr/local/share/ca-certificates/*.crt > /dev/null 2>&1; then
    cp /usr/local/share/ca-certificates/*.crt "$root/usr/local/share/ca-certificates/"
    chroot "$root" update-ca-certificates > /dev/null 2>&1
fi
chroot "$root" python3 -m venv /opt/venv

# pip's settings: this machine's index settings that work from inside a container (http(s)
# URLs; not its local folders), and the image's own certificate bundle
{
    echo "[global]"
    echo "cert = /etc/ssl/certs/ca-certificates.crt"
    python3 -m pip config list 2>/dev/null | awk -F "=" '
        { key = $1; sub(/^[^.]*\./, "", key); value = substr($0, length($1) + 2)
          gsub(/^'\''|'\''$/, "", value) }
        key !~ /^(index-url|extra-index-url|trusted-host|proxy)$/ { next }
        (key in found) && $1 !~ /^:env:/ { next }  # (a PIP_* variable wins over a file)
        { out = ""; n = split(value, words, /[ \t]+/)
          for (i = 1; i <= n; i++)
              if (key == "trusted-host" || words[i] ~ /^https?:\/\//) out = out " " words[i]
          found[key] = out }
        END { for (key in found) if (found[key] != "") print key " =" found[key] }'
} > "$root/etc/pip.conf"

rm -rf "$root/var/cache/apt/archives"/*.deb "$root/var/lib/apt/lists"/*
tar -C "$root" -c . | docker import \
    --change 'ENV PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV LANG=C.UTF-8' --change 'CMD ["python3"]' - "$name" > /dev/null
echo "$name"
