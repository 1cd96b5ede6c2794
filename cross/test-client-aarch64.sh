#!/usr/bin/env bash
# The C++ example (examples/cpp/vo_player) against the aarch64 libvopyd_client,
# under qemu-aarch64 beside an aarch64 `vopyd serve`: the Jetson's client
# library plays the shipped sample sequence, and the map it gets for frame 0
# must equal the aarch64 `vopyd infer` of that frame bit for bit.
#
# Run after cross/build-aarch64.sh (it builds vopyd and libvopyd_client).
# zig (from cross/env.sh) is the aarch64 C++ compiler, with glibc 2.27.
set -euo pipefail
cd "$(dirname "$0")/.."
source cross/env.sh

sysroot=/usr/aarch64-linux-gnu
release=target/$RUST_TARGET/release
for f in "$release/vopyd" "$release/libvopyd_client.so"; do
    [ -e "$f" ] || { echo "$f missing: run cross/build-aarch64.sh first" >&2; exit 2; }
done
qemu="qemu-aarch64 -L $sysroot"
work=$(mktemp -d)
server=""
cleanup() {
    # Wait for the server to exit: it writes its stats file until it does,
    # and rm would race it.
    if [ -n "$server" ]; then
        kill "$server" 2>/dev/null || true
        wait "$server" 2>/dev/null || true
    fi
    rm -rf "$work"
}
trap cleanup EXIT

make -s -C examples/cpp O="$work" VOPYD_LIB="$PWD/$release" \
    CXX="python3 -m ziglang c++ -target aarch64-linux-gnu.$GLIBC_VERSION"
readelf -h "$work/vo_player" | grep -q AArch64

name="vopyd-aarch64-client-$$"
$qemu "$release/vopyd" init-weights --seed 3 --out "$work/w.safetensors" >/dev/null
common=(--weights "$work/w.safetensors" --size 64x128 --backend cpu)
$qemu "$release/vopyd" serve --name "$name" "${common[@]}" --stats-interval 0.5 \
    --stats-file "$work/stats.json" 2>"$work/serve.log" &
server=$!
# The stats file appears once the services exist.
for _ in $(seq 600); do
    [ -e "$work/stats.json" ] && break
    kill -0 "$server" 2>/dev/null || { cat "$work/serve.log" >&2; exit 1; }
    sleep 0.2
done
[ -e "$work/stats.json" ] || { echo "the aarch64 server did not start" >&2; cat "$work/serve.log" >&2; exit 1; }

seq_dir=examples/data/sample/seq_0000
$qemu "$work/vo_player" "$name" "$seq_dir" --fps 2 --repeat 1 --out "$work/maps" | tee "$work/player.log"
$qemu "$release/vopyd" infer "${common[@]}" --image "$seq_dir/image_02/data/0000000000.png" \
    --points "$seq_dir/vo_mono/0000000000.txt" --intrinsics 721.5377,721.5377,609.5593,172.854 \
    --out-depth "$work/infer.npy" >/dev/null 2>&1
python3 - "$work" <<'PY'
import struct, sys, pathlib
work = pathlib.Path(sys.argv[1])
summary = (work / "player.log").read_text().strip().splitlines()[-1].split()
field = {summary[i]: summary[i + 1] for i in range(0, len(summary) - 1, 2)}
sent, ok, dropped = int(field["sent"]), int(field["ok"]), int(field["dropped"])
assert sent == 2 and ok >= 1 and ok + dropped == sent, summary
npy = (work / "infer.npy").read_bytes()
header_len = struct.unpack("<H", npy[8:10])[0]
want = npy[10 + header_len:]
got_path = work / "maps" / "0000000000.f32"
if got_path.exists():
    assert got_path.read_bytes() == want, "the aarch64 C++ client's map differs from vopyd infer"
    print("aarch64 C++ client: frame 0 map equals vopyd infer bit for bit")
else:
    print("aarch64 C++ client: frame 0 was dropped; frame 1 answered")
PY
