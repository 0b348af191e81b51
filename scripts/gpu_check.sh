#!/usr/bin/env bash
# GPU check of the device setting (agents.devices): the quick preset's latent_cem and sac jobs with
# --device cuda, then the same jobs with --device cpu on the same machine, and a table of both timings.
# Needs a CUDA build of torch, a visible GPU and the project installed (bash scripts/install.sh, then the
# CUDA torch); nothing is downloaded. Not yet run on a GPU (docs/reference.md, "Devices").
#
# Usage: bash scripts/gpu_check.sh
# Environment: OUT (output folder; default runs/gpu_check), PYTHON (default .venv/bin/python, else python3),
#   SEEDS (default 2, the quick preset's; 1 halves the time), WORKERS (parallel jobs, the same for both
#   devices; default 2).
# Writes under OUT: device.json (the GPU), cuda/ and cpu/ (each run's jobs/ and cache/), cuda.log, cpu.log,
#   timings.json and timings.md (per job: wall, train and evaluation seconds, return, the device recorded).
set -euo pipefail
cd "$(dirname "$0")/.."

if [ -z "${PYTHON:-}" ]; then
  if [ -x .venv/bin/python ]; then PYTHON=.venv/bin/python; else PYTHON=python3; fi
fi
OUT_DIR="${OUT:-runs/gpu_check}"
SEEDS="${SEEDS:-2}"
WORKERS="${WORKERS:-2}"
export MUJOCO_GL="${MUJOCO_GL:-egl}" PYOPENGL_PLATFORM="${PYOPENGL_PLATFORM:-egl}"
mkdir -p "$OUT_DIR"

# Stops here, saying why, where torch sees no CUDA device.
"$PYTHON" - "$OUT_DIR/device.json" <<'EOF'
import json, sys
import torch
from agents.devices import DeviceError, device_record, resolve_device
try:
    record = device_record(resolve_device("cuda"))
except DeviceError as err:
    sys.exit(f"gpu_check: {err}")
record["torch"] = torch.__version__
with open(sys.argv[1], "w") as f:
    json.dump(record, f, indent=1)
print("gpu_check:", json.dumps(record))
EOF

for device in cuda cpu; do
  echo "gpu_check: the quick preset's latent_cem and sac jobs on $device ($SEEDS seed(s), $WORKERS worker(s))"
  start=$(date +%s)
  "$PYTHON" -m benchmarks run --preset quick --agents latent_cem sac --seeds "$SEEDS" --workers "$WORKERS" \
    --device "$device" --no-report --progress lines --out "$OUT_DIR/$device" 2>&1 | tee "$OUT_DIR/$device.log" \
    || echo "gpu_check: the $device run exited non-zero (its failed jobs are in the table below)"
  echo "gpu_check: $device run took $(( $(date +%s) - start )) s"
done

"$PYTHON" - "$OUT_DIR" <<'EOF'
import json, sys
from pathlib import Path

out = Path(sys.argv[1])
rows = []
for device in ("cuda", "cpu"):
    for path in sorted((out / device / "jobs").glob("*.json")):
        r = json.loads(path.read_text())
        m = r.get("metrics") or {}
        rows.append({
            "job": r["spec"]["agent"] + f" b{r['spec']['budget']} s{r['spec']['seed']}",
            "asked": device,
            "status": r["status"],
            "device": (r.get("provenance") or {}).get("device"),
            "wall_s": r.get("wall_time_s"),
            "train_s": m.get("train_wall_time_s"),
            "eval_s": m.get("eval_wall_time_s"),
            "mean_return": m.get("mean_return"),
        })
(out / "timings.json").write_text(json.dumps(rows, indent=1))
fmt = lambda v: "" if v is None else (f"{v:.1f}" if isinstance(v, float) else str(v))
lines = ["| job | asked | status | recorded device | wall s | train s | eval s | mean return |", "|---|---|---|---|---|---|---|---|"]
for row in sorted(rows, key=lambda x: (x["job"], x["asked"])):
    dev = row["device"] or {}
    recorded = f"{dev.get('device')}{' (agent: ' + str(dev.get('passed_to_agent')) + ')' if dev else ''}"
    lines.append("| " + " | ".join([row["job"], row["asked"], row["status"], recorded,
                                    *(fmt(row[k]) for k in ("wall_s", "train_s", "eval_s", "mean_return"))]) + " |")
(out / "timings.md").write_text("\n".join(lines) + "\n")
print("\n".join(lines))
failed = [r["job"] + " on " + r["asked"] for r in rows if r["status"] != "ok"]
if failed:
    sys.exit(f"gpu_check: failed jobs: {', '.join(failed)}")
EOF
