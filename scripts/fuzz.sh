#!/usr/bin/env bash
# Runs lernr's fuzz targets (fuzz/, cargo-fuzz + libFuzzer) for a given time each and keeps their corpora in
# fuzz/corpus/<target>/ (seeded by scripts/fuzz-seeds.py when empty). See docs/fuzzing.md.
#
#   scripts/fuzz.sh [--seconds N] [--jobs J] [TARGET ...]     (default: 600 s each, 2 at a time, every target)
#
# Stable toolchain, no sanitizer (`-s none`): lernr's parsers are safe Rust, so what a fuzzer can find in them is
# panics, hangs, unbounded allocation and broken invariants, which libFuzzer reports without ASan (and ASan
# needs a nightly compiler). Debug assertions and overflow checks are on. An input is a hang past 1 s
# (-timeout=1) and out of memory past 2 GB of RSS. A crash leaves its input in fuzz/artifacts/<target>/ and
# makes this script exit 1; turn it into a regression test by minimising it (cargo fuzz tmin -s none TARGET FILE)
# into tests/fuzz_regressions/<target>/. Per-target logs and a summary go to fuzz/logs/.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=600
jobs=2
targets=()
while [ $# -gt 0 ]; do
  case "$1" in
    --seconds) seconds="$2"; shift 2 ;;
    --jobs) jobs="$2"; shift 2 ;;
    -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
    *) targets+=("$1"); shift ;;
  esac
done
all=(map_file frames datasets checkpoint furniture text gguf)
[ ${#targets[@]} -gt 0 ] || targets=("${all[@]}")

if ! command -v cargo-fuzz >/dev/null 2>&1; then
  cargo install cargo-fuzz --locked --version 0.13.2
fi
cargo fuzz build -s none
for t in "${targets[@]}"; do
  if [ -z "$(ls -A "fuzz/corpus/$t" 2>/dev/null)" ]; then
    python3 scripts/fuzz-seeds.py
    break
  fi
done
mkdir -p fuzz/logs
bin=fuzz/target/x86_64-unknown-linux-gnu/release

run_one() {
  local t="$1"
  mkdir -p "fuzz/artifacts/$t" "fuzz/corpus/$t"
  local start=$(date +%s) rc=0 extra=()
  # A GGUF's vocabulary is legitimately slow to build into a tokenizer (SmolLM2's 49k tokens: 0.5 s); inputs stay
  # under 64 kB so that a slow one is a hang, not a big vocabulary.
  [ "$t" = gguf ] && extra=(-max_len=65536)
  "$bin/$t" "fuzz/corpus/$t" "${extra[@]}" -max_total_time="$seconds" -timeout=1 -rss_limit_mb=2048 \
    -artifact_prefix="fuzz/artifacts/$t/" -print_final_stats=1 >"fuzz/logs/$t.log" 2>&1 || rc=$?
  local done_line stats
  done_line=$(grep -a -E '^#[0-9]+\s+DONE' "fuzz/logs/$t.log" | tail -1 || true)
  stats="$(grep -a -E 'stat::number_of_executed_units|stat::average_exec_per_sec|stat::peak_rss_mb' "fuzz/logs/$t.log" | awk '{print $2}' | paste -sd' ' -)"
  printf '%s rc=%s seconds=%s files=%s runs/exec-per-s/peak-rss-mb=%s | %s\n' "$t" "$rc" "$(( $(date +%s) - start ))" \
    "$(ls "fuzz/corpus/$t" | wc -l)" "${stats// //}" "$done_line" >"fuzz/logs/$t.summary"
  return "$rc"
}

failed=0
pids=()
names=()
for t in "${targets[@]}"; do
  run_one "$t" & pids+=($!); names+=("$t")
  while [ "$(jobs -rp | wc -l)" -ge "$jobs" ]; do sleep 1; done
done
for i in "${!pids[@]}"; do
  if ! wait "${pids[$i]}"; then
    failed=1
    echo "fuzz: ${names[$i]} FAILED (see fuzz/logs/${names[$i]}.log, input in fuzz/artifacts/${names[$i]}/)" >&2
    grep -a -E 'panicked at|ERROR: libFuzzer|SUMMARY' "fuzz/logs/${names[$i]}.log" | head -5 >&2 || true
  fi
done
for t in "${targets[@]}"; do cat "fuzz/logs/$t.summary"; done | tee fuzz/logs/summary.txt
exit "$failed"
