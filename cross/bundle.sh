#!/usr/bin/env bash
# Packs one release bundle, DIST_DIR/vopyd-VERSION-TARGET.tar.gz (DIST_DIR:
# target/dist), from binaries already built: one folder vopyd-VERSION-TARGET/
# with
#   bin/vopyd
#   lib/libvopyd_client.so, lib/libvopyd_client.a,
#   lib/pkgconfig/vopyd_client.pc, lib/cmake/vopyd_client/ (vopyd::client)
#   include/vopyd/*.h
#   share/vopyd/models/*.safetensors   (the shipped models, not models/round*/)
#   deploy/                            (install.sh and what it installs)
#   LICENSE-MIT, LICENSE-APACHE, README.md
# The pkg-config and CMake files are relocatable, so a C or C++ build can use
# the unpacked folder in place (PKG_CONFIG_PATH=DIR/lib/pkgconfig,
# CMAKE_PREFIX_PATH=DIR); `sudo ./deploy/install.sh` in it installs it
# (deploy/README.md).
#
#   cross/bundle.sh [TARGET]   TARGET: aarch64-unknown-linux-gnu (cross/build-aarch64.sh
#                              runs this at its end) or the host's, the default
#   PROFILE=dev cross/bundle.sh   from target/debug, named vopyd-VERSION-TARGET-dev
#                              (CI and tests/bundle.rs: no second release build)
#   BUILD_DIR=DIR   where vopyd and libvopyd_client are (default: cargo's folder
#                   for TARGET and PROFILE; the library may also be in DIR/deps)
#   DIST_DIR=DIR    where the tarball goes
# It prints the bundle's listing and fails if any part is missing.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
cd "$repo"

host=$(uname -m)-unknown-linux-gnu
target=${1:-$host}
profile=${PROFILE:-release}
case $profile in
    release) profile_dir=release suffix="" ;;
    dev | debug) profile_dir=debug suffix=-dev ;;
    *) echo "bundle: PROFILE must be release or dev, not $profile" >&2; exit 2 ;;
esac
case $target in
    aarch64-*) want_machine=183 ;;
    x86_64-*) want_machine=62 ;;
    *) echo "bundle: unknown target $target (aarch64-unknown-linux-gnu or x86_64-unknown-linux-gnu)" >&2; exit 2 ;;
esac
cargo_target=${CARGO_TARGET_DIR:-target}
if [ -z "${BUILD_DIR:-}" ]; then
    BUILD_DIR=$cargo_target/$target/$profile_dir
    # A host build without --target lands in target/PROFILE.
    [ "$target" != "$host" ] || [ -e "$BUILD_DIR/vopyd" ] || BUILD_DIR=$cargo_target/$profile_dir
fi
dist=${DIST_DIR:-$cargo_target/dist}
version=$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -n1)
name=vopyd-$version-$target$suffix

bin=$BUILD_DIR/vopyd
libdir=$BUILD_DIR
[ -e "$libdir/libvopyd_client.so" ] || [ ! -e "$libdir/deps/libvopyd_client.so" ] || libdir=$libdir/deps
if [ "$target" = aarch64-unknown-linux-gnu ]; then
    how="cross/build-aarch64.sh"
else
    how="cargo build --locked -p vopyd -p vopyd-client"
    [ "$profile_dir" = debug ] || how="cargo build --locked --release -p vopyd -p vopyd-client"
fi
for f in "$bin" "$libdir/libvopyd_client.so" "$libdir/libvopyd_client.a"; do
    [ -f "$f" ] || { echo "bundle: $f missing: build it first ($how), or set BUILD_DIR" >&2; exit 1; }
done
# A bundle named for one architecture must not carry another's binaries.
for f in "$bin" "$libdir/libvopyd_client.so"; do
    machine=$(od -An -tu2 -j18 -N2 "$f" | tr -d ' ')
    [ "$machine" = "$want_machine" ] || {
        echo "bundle: $f is not a $target binary (ELF machine $machine)" >&2
        exit 1
    }
done

mkdir -p "$dist"
stage=$(mktemp -d "$dist/.bundle.XXXXXX")
trap 'rm -rf "$stage"' EXIT
top=$stage/$name

install -D -m 0755 "$bin" "$top/bin/vopyd"
install -D -m 0755 "$libdir/libvopyd_client.so" "$top/lib/libvopyd_client.so"
install -D -m 0644 "$libdir/libvopyd_client.a" "$top/lib/libvopyd_client.a"
bash deploy/client-dev-files.sh "$top/lib" '${pcfiledir}/../..' "$version" "$top/lib/libvopyd_client.so"
mkdir -p "$top/include/vopyd" "$top/share/vopyd/models" "$top/deploy/cmake"
install -m 0644 include/*.h "$top/include/vopyd/"
install -m 0644 models/*.safetensors "$top/share/vopyd/models/"
install -m 0755 deploy/install.sh deploy/uninstall.sh deploy/client-dev-files.sh "$top/deploy/"
install -m 0644 deploy/README.md deploy/vopyd.service deploy/vopyd.toml deploy/iceoryx2.toml \
    deploy/vopyd.tmpfiles deploy/vopyd.sysusers deploy/vopyd_client.pc.in "$top/deploy/"
install -m 0644 deploy/cmake/*.cmake.in "$top/deploy/cmake/"
install -m 0644 LICENSE-MIT LICENSE-APACHE README.md "$top/"
# Tells deploy/install.sh that it runs from a bundle, and what the bundle is.
printf 'VERSION=%s\nTARGET=%s\nPROFILE=%s\n' "$version" "$target" "$profile_dir" >"$top/deploy/bundle.env"
chmod 0644 "$top/deploy/bundle.env"

# Reproducible: sorted, owned by root, dated at the last commit.
epoch=${SOURCE_DATE_EPOCH:-$(git log -1 --format=%ct 2>/dev/null || date +%s)}
tar --sort=name --owner=0 --group=0 --numeric-owner --mtime="@$epoch" -C "$stage" -cf - "$name" |
    gzip -n >"$stage/$name.tar.gz"

# The check: every part, read back from the tarball itself.
listing=$(tar -tzf "$stage/$name.tar.gz")
missing=()
for part in bin/vopyd lib/libvopyd_client.so lib/libvopyd_client.a lib/pkgconfig/vopyd_client.pc \
    lib/cmake/vopyd_client/vopyd_clientConfig.cmake lib/cmake/vopyd_client/vopyd_clientConfigVersion.cmake \
    include/vopyd/vopyd_client.h include/vopyd/vopyd_ipc.h share/vopyd/models/vopydnet.safetensors \
    share/vopyd/models/pydnet.safetensors \
    deploy/install.sh deploy/uninstall.sh deploy/README.md deploy/vopyd.service deploy/vopyd.toml \
    deploy/iceoryx2.toml deploy/vopyd.tmpfiles deploy/vopyd.sysusers deploy/bundle.env \
    LICENSE-MIT LICENSE-APACHE README.md; do
    grep -qx "$name/$part" <<<"$listing" || missing+=("$part")
done
[ ${#missing[@]} -eq 0 ] || { echo "bundle: missing from the tarball: ${missing[*]}" >&2; exit 1; }
if grep -q '/round[0-9]*/' <<<"$listing"; then
    echo "bundle: training runs (models/roundN) got into the bundle" >&2
    exit 1
fi

mv "$stage/$name.tar.gz" "$dist/$name.tar.gz"
tar -tvzf "$dist/$name.tar.gz"
echo "bundle: $dist/$name.tar.gz ($(du -k "$dist/$name.tar.gz" | cut -f1) KiB packed, $(du -sk "$top" | cut -f1) KiB unpacked)"
