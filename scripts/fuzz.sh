#!/usr/bin/env bash
# Runs the fuzz targets in fuzz/ (cargo fuzz, nightly toolchain) on a corpus seeded from
# fuzz/seeds/ and, when present, ../shared/data (research data: the corpus lives in
# target/fuzz-corpus/, never committed). A crash, a leak, a timeout or an out-of-memory fails
# the run; libFuzzer writes the input to fuzz/artifacts/TARGET/.
#
# Usage: scripts/fuzz.sh [--smoke] [--runs N] [--time SECONDS] [--no-build] [TARGET...]
#   --smoke        a short run of every target: 20000 executions or 30 s each
#   --runs N       executions per target (default 10000000)
#   --time S       seconds per target at most (default 1800)
#   --no-build     run the binaries built last (sources may change meanwhile)
# With no TARGET, every target runs in turn. Prints executions, seconds and exec/s per target.
set -euo pipefail
cd "$(dirname "$0")/.."

runs=10000000
time=1800
targets=()
build=1
while [ $# -gt 0 ]; do
  case "$1" in
    --smoke) runs=20000; time=30 ;;
    --runs) runs="$2"; shift ;;
    --time) time="$2"; shift ;;
    --no-build) build=0 ;;
    -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
    *) targets+=("$1") ;;
  esac
  shift
done

if ! cargo +nightly fuzz --version >/dev/null 2>&1; then
  echo "installing cargo-fuzz"
  cargo install cargo-fuzz --locked --quiet
fi

cd fuzz
if [ ${#targets[@]} -eq 0 ]; then
  mapfile -t targets < <(cargo +nightly fuzz list)
fi

# Seeds: ours, then the shared meshes and a few data files of each kind when the data is there.
data=../../shared/data
seed() { # target, files...
  local dir="../target/fuzz-corpus/$1"; shift
  mkdir -p "$dir"
  for f in "$@"; do [ -f "$f" ] && cp -n "$f" "$dir/" 2>/dev/null || true; done
}
for t in "${targets[@]}"; do
  seed "$t" seeds/"$t"/*
  case "$t" in
    mesh_obj) seed "$t" $(ls "$data"/shapenet-bench-obj/*.obj 2>/dev/null | head -3) ;;
    mesh_stl) seed "$t" "$data"/meshes/*.stl ;;
    mesh_ply) seed "$t" "$data"/meshes/*.ply ;;
    mesh_off) seed "$t" $(ls -S -r "$data"/meshes/*.off 2>/dev/null | head -6) ;;
    binvox) seed "$t" $(ls "$data"/shapenet-bench/*.binvox 2>/dev/null | head -3) ;;
  esac
done

if [ $build = 1 ]; then cargo +nightly fuzz build --release 2>&1 | tail -2; fi
bin=target/x86_64-unknown-linux-gnu/release
status=0
printf '%-18s %12s %8s %10s\n' target executions seconds exec/s
for t in "${targets[@]}"; do
  log="../target/fuzz-corpus/$t.log"
  mkdir -p "artifacts/$t"
  start=$(date +%s)
  # -max_len keeps mutations of the big seed meshes fast; the rss and malloc limits turn an
  # input that makes a reader allocate without bound into a failure.
  if "$bin/$t" "../target/fuzz-corpus/$t" -artifact_prefix="artifacts/$t/" \
      -runs="$runs" -max_total_time="$time" -max_len=65536 -rss_limit_mb=2048 \
      -malloc_limit_mb=2048 -timeout=10 -print_final_stats=1 >"$log" 2>&1; then
    result=ok
  else
    result=FAILED
    status=1
  fi
  secs=$(( $(date +%s) - start ))
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo 0)
  rate=$(( execs / (secs > 0 ? secs : 1) ))
  printf '%-18s %12s %8s %10s %s\n' "$t" "$execs" "$secs" "$rate" "$result"
  if [ "$result" = FAILED ]; then tail -30 "$log"; fi
done
exit $status
