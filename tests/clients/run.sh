#!/usr/bin/env bash
# Three-client test: small real `jeans run`s (a periodic Sod tube; the isolated, self-
# gravitating collapse; initial conditions in GADGET and SWIFT layout written with h5py),
# then yt, swiftsimio and pynbody must each read the particle count, total mass, maximum
# density and time that h5py reads from the datasets and the run logged; a cloud set up in
# physical units, whose mass and radius each must read in Msun and pc (cloud.py), and the
# turbulent cloud of examples/turbulent_cloud likewise; and a
# snapshot with sinks (PartType3), whose sinks each must read (sinks.py).
#
# Python: $JEANS_CLIENTS_VENV (default target/clients-venv, created by setup_venv.sh when
# absent). Output: $JEANS_CLIENTS_OUT (default target/clients-test), kept for inspection.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
here="$root/tests/clients"
venv=${JEANS_CLIENTS_VENV:-$root/target/clients-venv}
out=${JEANS_CLIENTS_OUT:-$root/target/clients-test}
if [ ! -x "$venv/bin/python" ]; then
    "$here/setup_venv.sh" "$venv"
fi
py="$venv/bin/python"
(cd "$root" && cargo build --release --quiet --bin jeans)
jeans="${CARGO_TARGET_DIR:-$root/target}/release/jeans"
rm -rf "$out"
mkdir -p "$out"
passed=0
failed=0
check() { # NAME COMMAND...: counts one result
    if "${@:2}"; then passed=$((passed + 1)); else failed=$((failed + 1)); echo "FAILED: $1"; fi
}

# Runs PARAMS into DIR, then checks its last snapshot in the three clients.
run_and_check() {
    local name=$1 params=$2 dir="$out/$1"
    if ! "$jeans" run "$params" --output "$dir" 2> "$dir.log"; then
        cat "$dir.log"
        echo "FAILED: $name: jeans run"
        failed=$((failed + 1))
        return
    fi
    local count time last
    count=$(sed -n 's/^jeans: .*: \([0-9]*\) particles, kernel.*/\1/p' "$dir.log")
    time=$(sed -n 's/^jeans: done: t = \([^, ]*\)[ ,].*/\1/p' "$dir.log")
    last=$(ls "$dir"/snapshot_*.hdf5 | sort | tail -n 1)
    # The last row of log.csv must be at the same time.
    local csv_time
    csv_time=$(tail -n 1 "$dir/log.csv" | cut -d, -f2)
    check "$name: log.csv time $csv_time = done line t = $time" \
        "$py" -c "import sys; sys.exit(float('$csv_time') != float('$time'))"
    check "$name: expected values" "$py" "$here/expected.py" "$last" "$dir/expected.json" --count "$count" --time "$time"
    check "$name: clients" "$py" "$here/check_clients.py" "$last" "$dir/expected.json"
}

start=$(date +%s)
run_and_check periodic "$here/periodic.toml"
run_and_check collapse "$here/collapse.toml"
# Physical units: cloud_units.toml sets the collapse cloud up as 10 Msun within 0.1 pc, which
# each client must read in its own Msun and pc (cloud.py), and jeans info state.
if "$jeans" run "$here/cloud_units.toml" --output "$out/cloud_units" 2> "$out/cloud_units.log"; then
    check "cloud_units: clients read 10 Msun and 0.1 pc" "$py" "$here/cloud.py" \
        "$out/cloud_units/snapshot_0000.hdf5" 10 0.1
    check "cloud_units: jeans info gives 10 Msun" grep -q "in physical units: total mass \(10\|10\.0\{10,\}[0-9]*\|9\.9\{10,\}[0-9]*\) Msun" \
        <("$jeans" info "$out/cloud_units/snapshot_0000.hdf5")
else
    cat "$out/cloud_units.log"
    echo "FAILED: cloud_units: jeans run"
    failed=$((failed + 1))
fi
# The turbulent cloud of examples/turbulent_cloud (50 Msun within 0.1875 pc), small.
if "$jeans" run "$here/turbulent_cloud.toml" --output "$out/turbulent_cloud" 2> "$out/turbulent_cloud.log"; then
    check "turbulent_cloud: clients read 50 Msun and 0.1875 pc" "$py" "$here/cloud.py" \
        "$out/turbulent_cloud/snapshot_0000.hdf5" 50 0.1875 1 1
else
    cat "$out/turbulent_cloud.log"
    echo "FAILED: turbulent_cloud: jeans run"
    failed=$((failed + 1))
fi
for kind in gadget swift; do
    mkdir -p "$out/ic_$kind"
    cp "$here/ic.toml" "$out/ic_$kind/params.toml"
    "$py" "$here/foreign_ics.py" write "$kind" "$out/ic_$kind/ic.hdf5"
    run_and_check "ic_$kind/run" "$out/ic_$kind/params.toml"
    if [ -f "$out/ic_$kind/run/snapshot_0000.hdf5" ]; then
        check "$kind initial conditions read back" "$py" "$here/foreign_ics.py" compare "$kind" \
            "$out/ic_$kind/ic.hdf5" "$out/ic_$kind/run/snapshot_0000.hdf5"
    fi
done
# Sinks (PartType3): no jeans command makes them yet, so a test of jeans-io writes the file
# (gas, collisionless particles and 3 sinks); jeans info must list them.
mkdir -p "$out/sinks"
if (cd "$root" && JEANS_SINK_SNAPSHOT="$out/sinks/sinks.hdf5" cargo test --release --quiet \
    -p jeans-io --test sink_snapshot -- --ignored write_client_snapshot > "$out/sinks/write.log" 2>&1); then
    check "sinks: jeans info lists them" grep -q "^  number: 3$" <("$jeans" info "$out/sinks/sinks.hdf5")
    check "sinks: clients" "$py" "$here/sinks.py" "$out/sinks/sinks.hdf5"
else
    cat "$out/sinks/write.log"
    echo "FAILED: sinks: writing the snapshot"
    failed=$((failed + 1))
fi
echo "client test: $(($(date +%s) - start)) s, output in $out"
echo "clients: $passed passed, $failed failed"
[ "$failed" -eq 0 ]
