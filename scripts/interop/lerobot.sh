#!/usr/bin/env bash
# Proof against LeRobot's own client (lerobot==0.4.4, offline): LeRobot opens vigil-written v3.0 datasets
# (demonstrations with images, and rollout recordings with the (B, h, A) batch of sampled chunks), iterates
# every frame and compares every value with vigil's reader; LeRobot writes a dataset that vigil reads,
# validates and trains on; then the policy checks (scripts/interop/lerobot_policy.py) when present.
# Writes results/lerobot-interop.md. Not run by CI (LeRobot pulls PyTorch, ~5 GB); the v3.0 layout is tested
# in CI with pyarrow and with the committed fixture LeRobot wrote (crates/data/tests/fixtures/lerobot_v30_tiny).
#
# Usage: bash scripts/interop/lerobot.sh     (env PYTHON=python3.11 picks the interpreter for the venv)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$root"
venv="$root/.venv-lerobot"
py="${PYTHON:-python3.11}"
if ! "$venv/bin/python" -c "import lerobot, importlib.metadata as m; assert m.version('lerobot') == '0.4.4'" 2>/dev/null; then
    echo "lerobot.sh: installing lerobot==0.4.4 into $venv (PyTorch and its CUDA wheels: several GB)"
    "$py" -m venv "$venv"
    "$venv/bin/python" -m pip install --quiet --upgrade pip
    "$venv/bin/python" -m pip install --quiet -r scripts/interop/requirements-lerobot.txt
fi
LPY="$venv/bin/python"
export HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1

cargo build --release --locked -q -p vigil
V="$root/target/release/vigil"
out="$root/target/interop"
rm -rf "$out"; mkdir -p "$out"
log="$out/log.jsonl"

echo "== vigil writes v3.0, LeRobot reads"
"$V" collect pusht --episodes 4 --seed 11 --images --out "$out/demos" >/dev/null
"$V" rollout pusht --policy models/pusht-dp --episodes 2 --seed 7 --batch 4 --frames --out "$out/rollouts" >/dev/null
for ds in demos rollouts; do
    "$V" dataset dump "$out/$ds" > "$out/$ds.dump.jsonl"
    "$LPY" scripts/interop/lerobot_dataset.py read "$out/$ds" "$out/$ds.dump.jsonl" 2>"$out/$ds.stderr" | tee -a "$log"
done

echo "== vigil converts v3.0 -> v2.1 -> v3.0; LeRobot reads the result"
"$V" dataset convert --to v2.1 "$out/demos" "$out/demos-v21" >/dev/null
"$V" dataset convert --to v3.0 "$out/demos-v21" "$out/demos-v30-again" >/dev/null
"$V" dataset dump "$out/demos-v30-again" > "$out/demos-v30-again.dump.jsonl"
"$LPY" scripts/interop/lerobot_dataset.py read "$out/demos-v30-again" "$out/demos-v30-again.dump.jsonl" 2>/dev/null | tee -a "$log"

echo "== LeRobot writes, vigil reads, validates and trains"
"$LPY" scripts/interop/lerobot_dataset.py write "$out/demos" "$out/lerobot-written" 2>"$out/write.stderr" | tee -a "$log"
"$V" dataset validate "$out/lerobot-written" | tee "$out/validate.txt"
"$V" dataset dump "$out/lerobot-written" > "$out/lerobot-written.dump.jsonl"
"$LPY" scripts/interop/lerobot_dataset.py read "$out/lerobot-written" "$out/lerobot-written.dump.jsonl" 2>/dev/null | tee -a "$log"
"$V" train pusht-dp --data "$out/lerobot-written" --out "$out/policy-from-lerobot-data" --steps 30 --batch-size 16 \
    --checkpoint-every 30 > "$out/train.txt" 2>&1
tail -n 3 "$out/train.txt"

echo "== the committed LeRobot v3.0 fixture is what LeRobot writes today"
"$LPY" scripts/interop/make_lerobot_v30_fixture.py "$out/fixture" > "$out/fixture.log" 2>&1
"$V" dataset dump "$out/fixture" > "$out/fixture.dump.jsonl"
"$V" dataset dump crates/data/tests/fixtures/lerobot_v30_tiny > "$out/fixture-committed.dump.jsonl"
cmp "$out/fixture.dump.jsonl" "$out/fixture-committed.dump.jsonl"
echo "fixture: same values as crates/data/tests/fixtures/lerobot_v30_tiny" | tee "$out/fixture.txt"

echo "== policies both ways (results/lerobot-policy-interop.json; its figures: results/lerobot-policy-interop.md)"
"$LPY" scripts/interop/lerobot_policy.py --vigil "$V" --work "$out/policy" \
    --json results/lerobot-policy-interop.json > "$out/policy.json" 2>"$out/policy.stderr"
tail -n 1 "$out/policy.stderr"

"$LPY" - "$log" "$out" <<'PY' > results/lerobot-interop.md
import datetime, importlib.metadata as md, json, subprocess, sys
log, out = sys.argv[1], sys.argv[2]
lines = [json.loads(l) for l in open(log) if l.strip()]
rustc = subprocess.run(["rustc", "--version"], capture_output=True, text=True).stdout.strip()
print("# LeRobot interop (`bash scripts/interop/lerobot.sh`)\n")
print(f"Date: {datetime.date.today()}. lerobot {md.version('lerobot')}, datasets {md.version('datasets')}, "
      f"pyarrow {md.version('pyarrow')}, torch {md.version('torch')} (CPU), {rustc}. Offline "
      "(`HF_HUB_OFFLINE=1`); seeds: collect 11, rollout 7.\n")
print("Every line below is one check the script made; any mismatch stops it with a non-zero exit.\n")
print("| check | dataset | episodes | frames | values compared | features |\n| --- | --- | --- | --- | --- | --- |")
for l in lines:
    if "dataset" in l:
        name = l["dataset"].replace(out + "/", "")
        print(f"| LeRobotDataset opens it, every frame equals vigil's reader | `{name}` | {l['episodes']} | "
              f"{l['frames']} | {l['values_compared']} | {', '.join(l['features'])} |")
    elif "written" in l:
        print(f"| LeRobot writes it (create/add_frame/save_episode) | `{l['written'].replace(out + '/', '')}` | "
              f"{l['episodes']} | {l['frames']} | - | {', '.join(l['features'])} |")
print()
print("vigil on the LeRobot-written dataset: `" + open(out + "/validate.txt").read().strip().replace(out + "/", "") + "`; "
      "`vigil train pusht-dp` ran 30 steps on it:\n")
print("```text\n" + "".join(open(out + "/train.txt").readlines()[-3:]) + "```\n")
print("The committed fixture `crates/data/tests/fixtures/lerobot_v30_tiny` (read by CI) was regenerated by "
      "`scripts/interop/make_lerobot_v30_fixture.py` in this run and holds the same values (`vigil dataset dump` "
      "of both compared byte for byte).\n")
print("Policies both ways (same run): " + open(out + "/policy.stderr").read().strip().splitlines()[-1]
      + "; the figures are in results/lerobot-policy-interop.md and .json.")
PY
echo "lerobot.sh: wrote results/lerobot-interop.md"
