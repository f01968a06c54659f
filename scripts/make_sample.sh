#!/usr/bin/env bash
# Regenerate the shipped sample experiment sample_images/ from config/synth_sample.toml:
# MD ground truth (truth/), machine.csv and the rendered pictures (images/).
set -euo pipefail
cd "$(dirname "$0")/.."
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cargo run --release --quiet -- synth config/synth_sample.toml --out "$tmp/sample"
rm -f "$tmp/sample/checkpoint.bin"
rm -rf sample_images
mv "$tmp/sample" sample_images
du -sh sample_images
