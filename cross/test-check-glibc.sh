#!/usr/bin/env bash
# The glibc check must fail on binaries that would not start on a JetPack 4.x
# board: the host's own build (x86_64, linked against this machine's newer
# glibc) is one. Run after cargo has built target/debug/vopyd.
set -euo pipefail
cd "$(dirname "$0")/.."
host_bin=target/debug/vopyd
[ -x "$host_bin" ] || cargo build --locked
out=$(bash cross/check-glibc.sh "$host_bin" 2>&1) && {
    echo "check-glibc accepted the host binary $host_bin; it must not" >&2
    exit 1
}
echo "$out" | grep -q "not AArch64" || { echo "no architecture complaint in: $out" >&2; exit 1; }
if ldd --version 2>&1 | head -n1 | grep -qE '2\.(2[89]|[3-9][0-9])'; then
    echo "$out" | grep -q "needs GLIBC_2\.[0-9]* > 2.27" || { echo "no glibc complaint in: $out" >&2; exit 1; }
fi
echo "check-glibc rejects the host binary, as it must:"
echo "$out" | sed 's/^/    /'
