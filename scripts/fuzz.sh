#!/usr/bin/env bash
# Runs the cargo-fuzz targets in fuzz/ (docs/reliability.md, "Fuzzing"), each for a bounded time.
#
#   scripts/fuzz.sh                      # every target, 60 s each
#   FUZZ_SECONDS=300 scripts/fuzz.sh mission_json
#
# Environment: FUZZ_SECONDS (per target, default 60); FUZZ_SANITIZER (`address`, the default,
# or `none`); FUZZ_ARGS (more libFuzzer flags, e.g. `-seed=1`).
#
# Needs only stable Rust: cargo-fuzz (installed with `cargo install cargo-fuzz --locked` when
# missing) passes nightly flags (-Zsanitizer, -Cpasses=sancov-module), which RUSTC_BOOTSTRAP=1
# lets a stable compiler take. Builds go to fuzz/target; the corpus grows in fuzz/corpus/<target>
# (both ignored by git), starting from the committed seeds in fuzz/seeds/<target>.
# Exits non-zero on the first crash, leaving the input in fuzz/artifacts/<target>/.
# Not part of scripts/test-all.sh: too slow for CI.
set -euo pipefail
cd "$(dirname "$0")/../fuzz"

seconds=${FUZZ_SECONDS:-60}
sanitizer=${FUZZ_SANITIZER:-address}

if ! cargo fuzz --version > /dev/null 2>&1; then
  echo "== installing cargo-fuzz" >&2
  cargo install cargo-fuzz --locked
fi
export RUSTC_BOOTSTRAP=1

if [ "$#" -gt 0 ]; then
  targets=("$@")
else
  mapfile -t targets < <(cargo fuzz list)
fi

for t in "${targets[@]}"; do
  mkdir -p "corpus/$t" "seeds/$t"
  echo "== fuzzing $t for ${seconds}s (sanitizer: $sanitizer)" >&2
  # -timeout: one input over 30 s is a hang, reported like a crash. -max_len 16 KiB leaves room
  # for a full mission document (a rendered one is about 2.3 KB). step_validation's input is
  # structured (arbitrary): without -len_control=0 libFuzzer grows it a few bytes a minute, too
  # few for more than a step or two per session.
  extra=()
  [ "$t" = step_validation ] && extra=(-max_len=4096 -len_control=0)
  # shellcheck disable=SC2086 # FUZZ_ARGS is a list of flags
  if ! cargo fuzz run --sanitizer "$sanitizer" "$t" "corpus/$t" "seeds/$t" -- \
    -max_total_time="$seconds" -timeout=30 -max_len=16384 -print_final_stats=1 "${extra[@]}" ${FUZZ_ARGS:-}; then
    echo "== $t: crash or failure; the input is in fuzz/artifacts/$t/ (replay: cargo fuzz run $t <file>)" >&2
    exit 1
  fi
done
echo "== fuzzing passed: ${targets[*]}" >&2
