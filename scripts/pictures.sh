#!/usr/bin/env bash
# Draws the README's pictures of the seed's examples: docs/fig1-e2.svg (the
# closed motion of Fig. 1, E2), docs/fig2-e2.svg (the open one of Fig. 2) and
# docs/pick-and-place.svg (rest to rest through an approach pose),
# docs/pick-and-place-e3.svg (the same, minimum jerk),
# docs/stream-smoothing.svg (a noisy 100 Hz stream, its raw keys as dots) and
# docs/fig1-around-post.svg (the Fig. 1 loop around a ball obstacle),
# with `motion-design solve --plot`.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --locked --quiet --bin motion-design
binary=${CARGO_TARGET_DIR:-target}/release/motion-design
mkdir -p docs
for name in fig1-e2 fig2-e2 pick-and-place pick-and-place-e3 stream-smoothing fig1-around-post; do
    "$binary" solve --plot "docs/$name.svg" "examples/$name.json" > /dev/null
    echo "docs/$name.svg"
done
