#!/usr/bin/env bash
# Render an energympc HTML report in headless Chromium (Debian package `chromium`), check that
# its script ran and that the time slider, set from the URL fragment, shows the NMPC prediction
# of that control step; write a screenshot.
#   usage: scripts/check_report_chromium.sh REPORT.html [STEP] [SCREENSHOT.png]
set -euo pipefail
report=$(realpath "${1:?usage: $0 REPORT.html [STEP] [SCREENSHOT.png]}")
step=${2:-40}
shot=${3:-}
browser=$(command -v chromium || command -v chromium-browser || true)
[ -n "$browser" ] || { echo "chromium not found (apt-get install -y chromium)" >&2; exit 3; }
profile=$(mktemp -d)
trap 'rm -rf "$profile"' EXIT
flags=(--headless --no-sandbox --disable-gpu --disable-background-networking
       --disable-component-update --disable-sync --no-first-run --user-data-dir="$profile"
       --virtual-time-budget=5000)
dom=$(timeout 120 "$browser" "${flags[@]}" --dump-dom "file://$report#step=$step" 2>/dev/null)
readout=$(grep -o '<span id="readout"[^<]*' <<<"$dom" || true)
grep -q 'data-ready="1"' <<<"$dom" || { echo "FAIL: the report's script did not finish" >&2; exit 1; }
grep -q "data-step=\"$step\"" <<<"$readout" || { echo "FAIL: slider not at step $step: $readout" >&2; exit 1; }
npts=$(grep -o 'id="pred-top"[^>]*data-npts="[0-9]*"' <<<"$dom" | grep -o '[0-9]*"$' | tr -d '"' || true)
echo "slider: ${readout#*>}"
echo "prediction drawn in the top view: ${npts:-0} points"
if [ -n "$shot" ]; then
  timeout 120 "$browser" "${flags[@]}" --screenshot="$(realpath -m "$shot")" --window-size=1400,1000 \
    "file://$report#step=$step" 2>/dev/null
  echo "screenshot: $shot"
fi
