#!/usr/bin/env bash
# Writes a fixed set of outputs into OUT and a sha256 manifest of every file, so that two
# commits (a refactor's before and after) can be compared file by file:
#   tools/same-files.sh OUT            # with this checkout's fwavsim
#   diff OUT_a/manifest.txt OUT_b/manifest.txt
# The set: the default episode, a sensor episode with its exports, a tiny dataset, a tiny
# perception dataset, and each study's tiny CI version. Files that record wall-clock time
# (timings, train.json's wall time) differ between runs by nature; the manifest lists them
# all, and the comparison names the ones that differ.
set -euo pipefail
out=${1:?usage: tools/same-files.sh OUT}
py=${PYTHON:-python}
fw() { "$py" -m fwavsim.cli "$@"; }
mkdir -p "$out"
cd "$out"

fw run --out default > /dev/null

# A shipped episode preset, renamed and shortened: preset NAME NEW_NAME DURATION_S [EPISODES]
preset() {
  "$py" - "$@" <<'EOF'
import re, sys
from importlib.resources import files
name, new, duration = sys.argv[1:4]
text = (files("fwavsim.config") / "presets" / "episodes" / f"{name}.toml").read_text()
text = re.sub(r"(?m)^name = .*$", f'name = "{new}"', text, count=1)
text = re.sub(r"(?m)^duration_s = .*$", f"duration_s = {duration}", text, count=1)
if len(sys.argv) > 4:
    text = f"episodes = {sys.argv[4]}\n" + re.sub(r"(?m)^episodes = .*$", "", text)
print(text)
EOF
}
preset room-sensors sensors 2.0 > sensors.toml
fw run sensors.toml --out sensors > /dev/null
ep=sensors/episode_0000
for f in tum kitti kitti-object euroc rosbag2; do
  fw export "$ep" --format "$f" --out "export-$f" > /dev/null
done
fw report "$ep" --out report > /dev/null

preset default tiny-dataset 0.5 2 > tiny-dataset.toml
fw dataset generate tiny-dataset.toml --out dataset --workers 0 > /dev/null

cat > perception.toml <<'EOF'
name = "tiny-perception"
seed = 5
duration_s = 1.0
vehicle = "fwavsim-default"
[controller]
type = "hover-pid"
[initial]
position_m = [0.0, 0.0, 1.0]
[reference]
type = "hover"
position_m = [0.0, 0.0, 1.0]
[logging]
state_rate_hz = 1000.0
[scene]
type = "room"
room_size_m = [6.0, 5.0, 3.0]
[scene.appearance]
[sensors.lidar]
preset = "vlp-16"
columns = 256
mode = "sweep"
rate_hz = 5.0
offset_s = 0.2
[sensors.camera]
preset = "ov5647"
rate_hz = 5.0
offset_s = 0.2
width = 64
height = 48
EOF
fw dataset perception perception.toml --out perception --train 2 --val 1 --test 1 \
  --test-shift 1 --workers 0 > /dev/null
fw study segmentation --data perception --out study-seg --epochs 1 --batch-size 2 \
  --timing-runs 2 --threads 1 > /dev/null
fw study detection --data perception --out study-det --epochs 1 --timing-runs 1 \
  --threads 1 > /dev/null

cat > short.toml <<'EOF'
name = "st"
seed = 1
duration_s = 0.4
vehicle = "fwavsim-default"
[reference]
type = "hover"
position_m = [0.0, 0.0, 1.0]
EOF
fw study control short.toml --controllers hover-pid,open-loop --winds 1 --seeds 1 \
  --out study-control --workers 0 > /dev/null
fw study forces --out study-forces --train 2 --val 1 --test 1 --duration 0.5 --steps 30 \
  --timing-runs 20 --threads 1 --workers 0 \
  > /dev/null

"$py" - <<'EOF'
from importlib.resources import files
text = (files("fwavsim.config") / "presets" / "episodes" / "odometry.toml").read_text()
text = text.replace("columns = 1024", "columns = 256")
text = text.replace("width = 320\nheight = 240", "width = 160\nheight = 120")
text = text.replace('type = "pid-gs"', 'type = "hover-pid"')
open("odometry.toml", "w").write(text)
EOF
fw study odometry odometry.toml --out study-odometry --scenes room --motions low --seeds 1 \
  --duration 2.5 --no-ablations --workers 2 > /dev/null

printf 'duration_s = 1.0\nwind_speed_m_s = [0.0, 1.0]\n' > env.toml
fw train ppo --env fwavsim/Hover-v0 --config env.toml --envs 2 --seed 3 --out ppo \
  --checkpoint-every 1024 --timesteps 2048 --threads 1 > /dev/null

find . -type f ! -name manifest.txt -print0 | sort -z | xargs -0 sha256sum > manifest.txt
echo "wrote $out/manifest.txt ($(wc -l < manifest.txt) files)"
