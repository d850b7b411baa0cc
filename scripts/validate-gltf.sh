#!/usr/bin/env bash
# Exports every examples/*.json job as glTF (output.format forced to "gltf"),
# once LINEAR (the default) and once CUBICSPLINE (output.gltf.interpolation),
# and validates each document with the Khronos glTF validator; then loads
# each with three.js's GLTFLoader under Node, plays it and compares the body's
# pose at every sample time with the job's JSON result (scripts/three-check.mjs).
# Both npm packages are installed at pinned versions. Fails on any error the
# validator reports or any pose off by more than 1e-5; warnings and infos are
# printed.
#
# Environment: GLTF_VALIDATOR_DIR (where the npm packages go; default
# target/gltf-validator), MOTION_DESIGN_BIN (the binary; default: built here
# with cargo), CARGO_TARGET_DIR as cargo reads it.
set -euo pipefail
cd "$(dirname "$0")/.."

validator_version=2.0.0-dev.3.10
three_version=0.187.0
target_dir=${CARGO_TARGET_DIR:-target}
validator_dir=${GLTF_VALIDATOR_DIR:-$target_dir/gltf-validator}
export GLTF_VALIDATOR_DIR=$validator_dir

installed() {
    node -p 'require(require("path").resolve(process.argv[1])).version' \
        "$validator_dir/node_modules/$1/package.json" 2>/dev/null || true
}
if [ "$(installed gltf-validator)" != "$validator_version" ] ||
    [ "$(installed three)" != "$three_version" ]; then
    mkdir -p "$validator_dir"
    npm install --prefix "$validator_dir" --no-audit --no-fund --loglevel=error \
        "gltf-validator@$validator_version" "three@$three_version" >&2
fi

binary=${MOTION_DESIGN_BIN:-}
if [ -z "$binary" ]; then
    # Optimized enough for the examples; CI passes the binary `cargo test` built.
    cargo build --locked --quiet --profile test --bin motion-design
    binary=$target_dir/debug/motion-design
fi

shopt -s nullglob
jobs=(examples/*.json)
if [ ${#jobs[@]} -eq 0 ]; then
    echo "validate-gltf: no examples/*.json jobs to export" >&2
    exit 1
fi

out_dir=$target_dir/gltf-export
mkdir -p "$out_dir"
exports=()
for job in "${jobs[@]}"; do
    name=$(basename "$job" .json)
    gltf=$out_dir/$name.gltf
    # The example as it is, but answered as glTF.
    node -e '
        const fs = require("fs");
        const job = JSON.parse(fs.readFileSync(process.argv[1], "utf8"));
        job.output = { ...(job.output ?? {}), format: "gltf" };
        process.stdout.write(JSON.stringify(job));
    ' "$job" | "$binary" solve - > "$gltf" || {
        echo "validate-gltf: $job did not export (the problem is above)" >&2
        exit 1
    }
    # The same job's result document, for three-check.mjs to compare with.
    node -e '
        const fs = require("fs");
        const job = JSON.parse(fs.readFileSync(process.argv[1], "utf8"));
        job.output = { ...(job.output ?? {}), format: "json" };
        process.stdout.write(JSON.stringify(job));
    ' "$job" | "$binary" solve - > "$out_dir/$name.result.json"
    exports+=("$gltf")
    # The same motion as CUBICSPLINE on thinned keys. Its tolerance is well
    # below three-check's, which compares the curves with every sample.
    cubic=$out_dir/$name.cubicspline.gltf
    node -e '
        const fs = require("fs");
        const job = JSON.parse(fs.readFileSync(process.argv[1], "utf8"));
        const output = job.output ?? {};
        job.output = {
            ...output,
            format: "gltf",
            gltf: { ...(output.gltf ?? {}), interpolation: "cubicspline", tolerance: 1e-6 },
        };
        process.stdout.write(JSON.stringify(job));
    ' "$job" | "$binary" solve - > "$cubic" || {
        echo "validate-gltf: $job did not export as CUBICSPLINE (the problem is above)" >&2
        exit 1
    }
    cp "$out_dir/$name.result.json" "$out_dir/$name.cubicspline.result.json"
    exports+=("$cubic")
done

node scripts/validate-gltf.mjs "${exports[@]}"
node scripts/three-check.mjs "${exports[@]}"
