#!/usr/bin/env bash
# Runs inside the vcan test VM, started by scripts/vcan/run-tests (VM route) through
# `vng --exec`. The guest sees the host's root file system read-only (the repository and its
# .venv at the same paths), a writable /tmp (an overlay kept in guest RAM), no network device
# but lo, and RESULTS, a host directory shared read-write.
#
#   guest-init.sh RESULTS
#
# RESULTS/args holds the pytest arguments (NUL-separated), RESULTS/env the settings to pass on
# (VCAN_IFACE, VCAN_PYTHON) and RESULTS/mounts "TAG DIR" lines: extra 9p shares of directories
# that stay unchanged during the run, mounted here over DIR with cache=loose (much faster than
# the uncached root share). This loads the CAN modules and runs the direct route of
# run-tests (pytest on test/vcan under scripts/run-isolated, vcan created in that namespace);
# pytest's output goes to the host's terminal, its exit code to RESULTS/rc.
set -uo pipefail
results=$1
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)

# shellcheck source=/dev/null
. "$results/env"
export VCAN_IFACE VCAN_PYTHON VCAN_COMMAND
mapfile -d '' -t args < "$results/args"

exec 2>&1   # one stream: the host shows stdout and stderr through separate ports, interleaved
while read -r tag dir; do
    mount -t 9p -o ro,trans=virtio,version=9p2000.L,cache=loose,msize=512000 "$tag" "$dir" \
        || echo "vcan: note: $dir stays on the uncached root share (mount of $tag failed)"
done < "$results/mounts"

# The host's HOME is read-only here; ROS writes its logs under $HOME/.ros.
export HOME=/tmp/vcan-home
mkdir -p "$HOME"
export PYTHONDONTWRITEBYTECODE=1
# The ROS wheels' ros_wheels_bootstrapper.pth re-executes every Python start once to set
# LD_LIBRARY_PATH, unless _ROS_WHEELS_BOOTSTRAP_COMPLETE is set: a second interpreter start
# per process (seconds each in this guest). Take the path it computes once, for every process.
if [ -z "${_ROS_WHEELS_BOOTSTRAP_COMPLETE:-}" ] && [ -x "${VCAN_PYTHON:-}" ]; then
    if ld_path=$("$VCAN_PYTHON" -c 'import os; print(os.environ.get("LD_LIBRARY_PATH", ""))'); then
        export LD_LIBRARY_PATH=$ld_path _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
    fi
fi

echo "vcan: guest up $(cut -d' ' -f1 /proc/uptime) s after kernel start" >&2
rc=0
if ! modprobe -a can can-raw vcan; then
    echo "vcan: error: modprobe can can-raw vcan failed in the guest" >&2
    rc=1
else
    start=$(date +%s.%N)
    # pytest plugins the vcan tests do not use, left out: hypothesis's import alone is over a
    # third of the CPU of collecting test/vcan (3.7 -> 2.3 s on the host without it and cov)
    VCAN_ROUTE=direct "$here/run-tests" -p no:cacheprovider -p no:hypothesispytest \
        -p no:pytest_cov "${args[@]}" || rc=$?
    echo "vcan: tests took $(echo "$(date +%s.%N) $start" | awk '{printf "%.1f", $1 - $2}') s in the guest (exit code $rc)" >&2
fi
echo "$rc" > "$results/rc"
exit "$rc"
