#!/usr/bin/env bash
# Regenerates the figures and the results table of docs/reproduction.md from the shipped
# scenarios. Usage: docs/figures/make-figures.sh (from anywhere; writes into docs/figures/).
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"
# `vservo sim` runs the simulator's tool vservo-sim, next to vservo: both are built.
cargo build --release -q --bin vservo --bin vservo-sim
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
printf '| scenario | law | converged | settle (s) | final px RMS | final transl. (cm) | final rot. (rad) | max retreat (cm) | min visible |\n'
printf '|---|---|---|---|---|---|---|---|---|\n'
for scenario in seed-general seed-retreat distorted-general noisy-general moving-target a255-general a465-general; do
  for law in pbvs ibvs hvs; do
    ./target/release/vservo sim --scenario "config/scenarios/$scenario.toml" --law "$law" --out "$out/$scenario-$law" >/dev/null
    python3 - "$out/$scenario-$law/summary.json" "$scenario" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
settle = "never" if s["settle_time_s"] is None else f'{s["settle_time_s"]:.2f}'
print(f'| {sys.argv[2]} | {s["law"]} | {s["converged"]} | {settle} | {s["final_pixel_rms"]:.3f} | '
      f'{s["final_translation_error_cm"]:.4f} | {s["final_rotation_error_rad"]:.4f} | '
      f'{s["max_retreat_cm"]:.3f} | {s["min_visible_features"]} |')
PY
  done
done
for law in pbvs ibvs hvs; do
  cp "$out/seed-general-$law/pose_errors.png" "docs/figures/seed-general-$law-pose-errors.png"
  cp "$out/seed-general-$law/image_errors.png" "docs/figures/seed-general-$law-image-errors.png"
  cp "$out/seed-retreat-$law/camera_path.png" "docs/figures/seed-retreat-$law-camera-path.png"
  cp "$out/seed-retreat-$law/image_trajectories.png" "docs/figures/seed-retreat-$law-image-trajectories.png"
done
cp "$out/seed-general-hvs/image_trajectories.png" docs/figures/seed-general-hvs-image-trajectories.png
cp "$out/moving-target-pbvs/pose_errors.png" docs/figures/moving-target-pbvs-pose-errors.png
cp "$out/a255-general-pbvs/pose_errors.png" docs/figures/a255-general-pbvs-pose-errors.png
