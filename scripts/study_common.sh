# Sourced by scripts/order_study.sh and scripts/seed_study.sh (which set $root first).
# study_setup NAME DEMO_DIR ENCODER_DIR FILE...: sets $vita (VITA_BIN, else the release build)
# and $encoder (ENCODER_DIR if not empty, else the encoder the demo made in DEMO_DIR, else the
# shipped encoders/vita-synth-clip), or exits naming what is missing: the binary, the demo's
# store and training config, or any FILE (paths inside DEMO_DIR the study needs).
study_setup() {
    local name=$1 demo=$2 f e
    encoder=$3
    shift 3
    vita=${VITA_BIN:-"${CARGO_TARGET_DIR:-$root/target}/release/vita"}
    [ -x "$vita" ] || { echo "$name: $vita missing: run scripts/demo.sh first" >&2; exit 2; }
    for f in "$demo/store" "$demo/train_config.json" "$@"; do
        [ -e "$f" ] || { echo "$name: $f missing: run scripts/demo.sh --out $demo first" >&2; exit 2; }
    done
    if [ -z "$encoder" ]; then
        for e in "$demo/encoder-synth-clip" "$demo/encoder-tiny" "$root/encoders/vita-synth-clip"; do
            [ -f "$e/encoder.json" ] && { encoder=$e; break; }
        done
    fi
    [ -n "$encoder" ] || { echo "$name: no encoder in $demo: give the demo's --encoder DIR as the third argument" >&2; exit 2; }
}
