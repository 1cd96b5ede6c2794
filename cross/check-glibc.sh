#!/usr/bin/env bash
# Fails unless BINARY runs on a JetPack 4.x board: an aarch64 ELF whose
# dynamic symbols need no GLIBC version above 2.27 and whose shared
# libraries are only the C runtime's (libvulkan is opened at run time, never
# linked, so it must not appear here).
#
# Usage: cross/check-glibc.sh BINARY [MAX_GLIBC]
set -euo pipefail
bin=${1:?usage: check-glibc.sh BINARY [MAX_GLIBC]}
max=${2:-2.27}
allowed="libc.so.6 libm.so.6 libdl.so.2 libpthread.so.0 librt.so.1 libgcc_s.so.1 ld-linux-aarch64.so.1"

[ -f "$bin" ] || { echo "check-glibc: $bin does not exist" >&2; exit 2; }
command -v readelf >/dev/null || { echo "check-glibc: readelf missing (apt-get install binutils)" >&2; exit 2; }

fail=0
machine=$(readelf -h "$bin" | awk -F: '/Machine:/ {gsub(/^ +/, "", $2); print $2}')
if [ "$machine" != "AArch64" ]; then
    echo "check-glibc: $bin is built for '$machine', not AArch64" >&2
    fail=1
fi

for lib in $(readelf -d "$bin" | sed -n 's/.*(NEEDED).*\[\(.*\)\]/\1/p'); do
    case " $allowed " in
        *" $lib "*) ;;
        *) echo "check-glibc: $bin needs $lib, which a stock JetPack 4.x board may not have (allowed: $allowed)" >&2; fail=1 ;;
    esac
done

newest=""
for v in $(readelf -V "$bin" | grep -o 'GLIBC_[0-9][0-9.]*' | sed 's/GLIBC_//' | sort -u -V); do
    newest=$v
    if [ "$(printf '%s\n%s\n' "$v" "$max" | sort -V | tail -n1)" != "$max" ]; then
        syms=$(readelf --dyn-syms -W "$bin" | grep "@GLIBC_$v" | awk '{print $8}' | head -5 | tr '\n' ' ')
        echo "check-glibc: $bin needs GLIBC_$v > $max (e.g. $syms); build with cross/build-aarch64.sh" >&2
        fail=1
    fi
done

if [ "$fail" -ne 0 ]; then
    exit 1
fi
echo "check-glibc: ok: $bin is AArch64, needs at most GLIBC_${newest:-none} (limit $max), libraries: $(readelf -d "$bin" | sed -n 's/.*(NEEDED).*\[\(.*\)\]/\1/p' | tr '\n' ' ')"
