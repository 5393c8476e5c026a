#!/usr/bin/env bash
# Which of UDS's base dependencies install on a Jetson as binary wheels, and which need a source build.
#
#   systemd/check-wheels.sh            # both targets below, from any machine with pip and the registry
#   systemd/check-wheels.sh 2_35       # one target
#
# Targets: CPython 3.10 on aarch64 with glibc 2.35 (JetPack 6: Ubuntu 22.04) and glibc 2.31 (Ubuntu 20.04,
# e.g. a container on an older JetPack). pip is asked to resolve each dependency, with its own dependencies,
# from wheels only; what fails there needs a source build (a compiler and, for some, cmake on the Jetson).
set -euo pipefail
cd "$(dirname "$0")/.."
PIP="${PIP:-python3 -m pip}"
targets=("${@:-2_35 2_31}")
read -r -a targets <<< "${targets[*]}"

deps=$(python3 - <<'PY'
import tomllib
deps = tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]
for d in deps:
    spec, _, marker = d.partition(";")
    if "python_version < '3.11'" in marker or not marker:  # the target is Python 3.10
        print(spec.strip())
PY
)

for glibc in "${targets[@]}"; do
    minor=${glibc#2_}
    platforms=(--platform "manylinux2014_aarch64")
    for ((m = 17; m <= minor; m++)); do platforms+=(--platform "manylinux_2_${m}_aarch64"); done
    echo "== cp310 manylinux_${glibc}_aarch64 =="
    tmp=$(mktemp -d)
    while IFS= read -r dep; do
        [ -n "$dep" ] || continue
        if $PIP install --quiet --dry-run --ignore-installed --target "$tmp" --only-binary=:all: \
                --python-version 3.10 --implementation cp --abi cp310 "${platforms[@]}" "$dep" >/dev/null 2>&1; then
            printf '  %-34s wheel\n' "$dep"
        else
            printf '  %-34s SOURCE BUILD (no aarch64 wheel for it or a dependency)\n' "$dep"
        fi
    done <<< "$deps"
    rm -rf "$tmp"
done
