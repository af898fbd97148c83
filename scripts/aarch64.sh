#!/usr/bin/env bash
# The embedded target, proven on this x86_64 machine: cross-builds houghlo for
# aarch64-unknown-linux-gnu (Debian's cross gcc), runs the core's tests
# (`--no-default-features`) and the built-in demo under qemu user-mode emulation (Debian's
# qemu-user), and checks that the demo's poses equal the x86_64 build's to within 1e-9 in
# every entry (they are identical when the two builds round alike). Prints the binaries'
# sizes. Run by .ci/run; needs root or sudo for apt-get the first time.
#
# Usage: scripts/aarch64.sh [FRAMES]   (demo sweeps; default 300, the demo's own default)
set -euo pipefail
cd "$(dirname "$0")/.."
FRAMES=${1:-300}
T=aarch64-unknown-linux-gnu
SYSROOT=/usr/aarch64-linux-gnu

if ! command -v aarch64-linux-gnu-gcc >/dev/null || ! command -v qemu-aarch64 >/dev/null; then
    SUDO=
    [ "$(id -u)" = 0 ] || SUDO=sudo
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq gcc-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user >/dev/null
fi
rustup target add "$T" >/dev/null
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export CC_aarch64_unknown_linux_gnu=aarch64-linux-gnu-gcc
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64 -L $SYSROOT"

start=$SECONDS
# The CLI with every default feature (iceoryx2, plots, bags) cross-builds.
cargo build --release --target "$T"
# The embeddable core's tests, executed on the emulated aarch64 CPU.
cargo test --release --target "$T" --no-default-features
# The library-only example: what an embedding application links.
cargo build --release --target "$T" --no-default-features --features sim --example stream
cargo build --release --no-default-features --features sim --example stream

# The demo on both targets (the config's 2 threads), compared pose by pose.
out=target/aarch64-check
rm -rf "$out"
mkdir -p "$out"
cargo build --release
target/release/houghlo demo --frames "$FRAMES" --out "$out/x86_64" >/dev/null
qemu-aarch64 -L "$SYSROOT" "target/$T/release/houghlo" demo --frames "$FRAMES" \
    --out "$out/aarch64" >/dev/null
python3 - "$out/x86_64/demo.txt" "$out/aarch64/demo.txt" <<'PY'
import sys
a, b = (open(p).read().split("\n") for p in sys.argv[1:3])
a, b = [l for l in a if l], [l for l in b if l]
assert len(a) == len(b) and a, f"{len(a)} x86_64 poses, {len(b)} aarch64 poses"
worst = max(abs(float(x) - float(y)) for la, lb in zip(a, b)
            for x, y in zip(la.split(), lb.split()))
same = sum(la == lb for la, lb in zip(a, b))
print(f"aarch64 demo: {len(a)} poses, {same} byte-identical to x86_64, largest difference {worst:.3g}")
assert worst <= 1e-9, "the aarch64 demo's poses differ from the x86_64 run's"
PY

size() { # stripped size of a binary, MiB
    local s
    s=$(mktemp)
    cp "$1" "$s"
    if [ "$2" = aarch64 ]; then aarch64-linux-gnu-strip "$s"; else strip "$s"; fi
    python3 -c "import os,sys; print(f'{os.path.getsize(sys.argv[1]) / 2**20:.1f} MiB')" "$s"
    rm -f "$s"
}
echo "stripped sizes: CLI x86_64 $(size target/release/houghlo x86_64)," \
    "aarch64 $(size target/$T/release/houghlo aarch64);" \
    "library example (stream, --no-default-features --features sim) x86_64" \
    "$(size target/release/examples/stream x86_64), aarch64" \
    "$(size target/$T/release/examples/stream aarch64)"
echo "aarch64: built, tested and compared in $((SECONDS - start)) s"
