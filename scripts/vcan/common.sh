# Shared settings of scripts/vcan/*; sourced, not run.
#
# VCAN_CACHE  where the VM route keeps its kernel and virtme-ng venv; outside the clone, so
#             that a fresh clone on the same machine (CI) reuses it.
VCAN_CACHE=${VCAN_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/vmpc_ros/vcan}
VCAN_KERNEL=$VCAN_CACHE/kernel/current   # symlink to the unpacked kernel tree in use
VCAN_VNG_VENV=$VCAN_CACHE/vng-venv
VCAN_REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
# `ip`, `modprobe`, `depmod` live in /usr/sbin on Debian, which a non-root PATH may lack.
export PATH="$PATH:/usr/sbin:/sbin"

vcan_log() { echo "vcan: $*" >&2; }
vcan_die() { echo "vcan: error: $*" >&2; exit 1; }
VCAN_BUSYBOX=$VCAN_CACHE/busybox
