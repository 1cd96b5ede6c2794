# Shared by the cross scripts: installs the cross tools when missing and
# names the targets. Sourced, not run.
RUST_TARGET=aarch64-unknown-linux-gnu
# The suffix tells cargo-zigbuild which glibc to link against.
GLIBC_VERSION=2.27
ZIG_TARGET="$RUST_TARGET.$GLIBC_VERSION"
export PATH="$HOME/.cargo/bin:$PATH"

if ! rustup target list --installed 2>/dev/null | grep -qx "$RUST_TARGET"; then
    rustup target add "$RUST_TARGET"
fi
if ! command -v cargo-zigbuild >/dev/null 2>&1; then
    # Both come as wheels from PyPI: zig itself and the cargo wrapper.
    python3 -m pip install --quiet ziglang cargo-zigbuild
fi
