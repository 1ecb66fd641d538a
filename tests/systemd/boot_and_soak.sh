#!/usr/bin/env bash
# Soak the shipped daemon under a real systemd: boot a systemd-nspawn container on an overlay of
# this machine's root, install rtctl in it as docs/install.md says, start rtctl@arm with the stock
# unit (systemd/rtctl@.service) and config/daemon.yaml, and report after SECONDS what the unit did.
#
#   sudo apt-get install -y --no-install-recommends systemd-container    # systemd-nspawn
#   sudo tests/systemd/boot_and_soak.sh [SECONDS]                         # default 600
#
# Not part of the pytest run (pytest collects tests/test_*.py only): it needs root, boots a
# container and takes SECONDS plus a minute or two.  Run it from a checkout: the working tree,
# uncommitted changes included, is what gets installed.  Everything it mounts is in a private
# mount namespace (it re-runs itself under `unshare --mount --propagation private`) and the
# container's writes go to a tmpfs, so the machine is left as it was, but for the cgroups
# rtctl-soak-<pid> it makes (and removes) under /sys/fs/cgroup/systemd and /sys/fs/cgroup/unified.
#
# Output: the unit's ActiveState, SubState, NRestarts and result after SECONDS, `rtctl status`
# then (state, overruns, wake-up latency), the daemon's limits and scheduling class, and its journal;
# the same, with the status JSON and the daemon's state directory (telemetry CSV), in
# $RTCTL_SOAK_OUT (default /tmp/rtctl-soak-<pid>/).
#
# Where it departs from docs/install.md: the container has no network (--private-network), so pip
# installs rtctl and its dependencies from a wheelhouse built here on the host (`pip wheel`), and
# /opt/rtctl/src is a copy of the working tree rather than a clone; runuser stands in for sudo.
# The container's systemd inherits this machine's limits: where every process has a hard
# RLIMIT_RTPRIO of 0 and no one holds CAP_SYS_RESOURCE (as on our VMs), the unit's LimitRTPRIO=90
# cannot take effect and the daemon runs at SCHED_OTHER (docs/install.md, "When SCHED_FIFO is refused").
set -euo pipefail

SECONDS_TO_SOAK=${1:-600}
REPO=$(cd "$(dirname "$0")/../.." && pwd)
PYTHON=${PYTHON:-python3}            # the host's, for `pip wheel`; the container uses /usr/bin/python3

if [[ $(id -u) -ne 0 ]]; then
    echo "boot_and_soak.sh: run as root (it mounts, makes cgroups and boots a container)" >&2
    exit 2
fi
if ! command -v systemd-nspawn >/dev/null; then
    echo "boot_and_soak.sh: no systemd-nspawn; apt-get install -y --no-install-recommends systemd-container" >&2
    exit 2
fi
if [[ -z "${RTCTL_SOAK_UNSHARED:-}" ]]; then
    # every mount below stays in this namespace; none propagates back to the host
    exec env RTCTL_SOAK_UNSHARED=1 unshare --mount --propagation private bash "$0" "$@"
fi

WORK=/tmp/rtctl-soak-$$
OUT=${RTCTL_SOAK_OUT:-$WORK}
ROOT=$WORK/root
WHEELS=$WORK/wheels
CGROUP=rtctl-soak-$$
mkdir -p "$WORK" "$OUT" "$ROOT" "$WHEELS"
log() { echo "[$(date +%H:%M:%S)] $*" | tee -a "$OUT/report.txt"; }

# -- on the host: the wheelhouse and the source tree ------------------------------------------
log "wheelhouse from $REPO (working tree)"
"$PYTHON" -m pip wheel --quiet --wheel-dir "$WHEELS" "$REPO" >"$WORK/pip-wheel.log" 2>&1 \
    || { cat "$WORK/pip-wheel.log" >&2; exit 1; }
(cd "$REPO" && git ls-files -co --exclude-standard -z | tar --null -T - -cf "$WHEELS/src.tar")

# -- cgroups of our own: nspawn --keep-unit makes the container's root the cgroup it runs in ----
for h in systemd unified; do
    mkdir -p "/sys/fs/cgroup/$h/$CGROUP"
    echo $$ >"/sys/fs/cgroup/$h/$CGROUP/cgroup.procs"
done

# -- the container's root: an overlay of / with its upper layer in a tmpfs ----------------------
mount -t tmpfs tmpfs /run                  # nspawn keeps its state in /run; the host's is left alone
mkdir -p "$WORK/layer" && mount -t tmpfs tmpfs "$WORK/layer"
mkdir -p "$WORK/layer/upper" "$WORK/layer/work"
mount -t overlay overlay -o "lowerdir=/,upperdir=$WORK/layer/upper,workdir=$WORK/layer/work" "$ROOT"
# the host's enabled units (databases, timers, getty) have no business in the container
for wanted in "$ROOT"/etc/systemd/system/*.wants/*; do
    [[ -e $wanted || -L $wanted ]] && ln -sf /dev/null "$ROOT/etc/systemd/system/$(basename "$wanted")"
done
systemd-id128 new >"$ROOT/etc/machine-id"
echo rtctl-soak >"$ROOT/etc/hostname"

log "booting the container"
SYSTEMD_NSPAWN_UNIFIED_HIERARCHY=1 systemd-nspawn --register=no --keep-unit --private-network \
    --link-journal=no --console=read-only -D "$ROOT" --bind-ro="$WHEELS:/srv/wheels" --boot \
    >"$OUT/console.log" 2>&1 &
NSPAWN=$!

descends_from_nspawn() {           # is process $1 a descendant of our systemd-nspawn?
    local p=$1
    while [[ $p -gt 1 ]]; do
        [[ $p -eq $NSPAWN ]] && return 0
        p=$(awk '/^PPid:/ {print $2}' "/proc/$p/status" 2>/dev/null || echo 1)
    done
    return 1
}
INIT=""
for _ in $(seq 1 120); do              # the container's systemd: PID 1 in its namespace, below nspawn
    for status in /proc/[0-9]*/status; do
        pid=${status#/proc/}; pid=${pid%/status}
        if awk '/^NSpid:/ && NF == 3 && $3 == 1 {found = 1} END {exit !found}' "$status" 2>/dev/null \
            && [[ $(cat "/proc/$pid/comm" 2>/dev/null) == systemd ]] && descends_from_nspawn "$pid"; then
            INIT=$pid
        fi
    done
    [[ -n $INIT ]] && break
    kill -0 $NSPAWN 2>/dev/null || { cat "$OUT/console.log" >&2; exit 1; }
    sleep 1
done
[[ -n $INIT ]] || { log "no systemd in the container"; kill $NSPAWN; exit 1; }
log "container systemd is pid $INIT on the host"

inside() {                             # a command in the container, with a clean environment
    nsenter -t "$INIT" -a env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin HOME=/root LANG=C.UTF-8 "$@"
}
cleanup() {
    inside systemctl poweroff >/dev/null 2>&1 || true
    for _ in $(seq 1 60); do kill -0 $NSPAWN 2>/dev/null || break; sleep 1; done
    kill $NSPAWN 2>/dev/null || true
    wait $NSPAWN 2>/dev/null || true
    for h in systemd unified; do      # leave our cgroup for the parent's, then remove it and nspawn's below it
        echo $$ >"/sys/fs/cgroup/$h/cgroup.procs" 2>/dev/null || true
        find "/sys/fs/cgroup/$h/$CGROUP" -depth -type d -exec rmdir {} \; 2>/dev/null || true
    done
    # unmounted first, so that nothing below can reach the machine's root through the overlay
    umount "$ROOT" 2>/dev/null && umount "$WORK/layer" 2>/dev/null && rmdir "$ROOT" "$WORK/layer" || true
    rm -rf "$WHEELS" "$WORK/pip-wheel.log"
    rmdir "$WORK" 2>/dev/null || true  # empty unless it holds the output
}
trap cleanup EXIT

log "system: $(inside systemctl is-system-running --wait || true)"
inside systemctl --failed --no-legend --plain | tee -a "$OUT/report.txt" || true

# -- docs/install.md, 1. Install and 2. Enable the unit ------------------------------------------
log "installing as docs/install.md says"
inside bash -euo pipefail -c '
    useradd --system --user-group --home-dir /var/lib/rtctl --shell /usr/sbin/nologin rtctl
    mkdir -p /opt/rtctl/src && tar -xf /srv/wheels/src.tar -C /opt/rtctl/src
    /usr/bin/python3 -m venv /opt/rtctl/venv
    /opt/rtctl/venv/bin/pip install --quiet --no-index --find-links /srv/wheels rtctl
    install -d -m 0750 -o root -g rtctl /etc/rtctl
    cp -r /opt/rtctl/src/config/. /etc/rtctl/
    cp /etc/rtctl/daemon.yaml /etc/rtctl/arm.yaml
    chown -R root:rtctl /etc/rtctl && chmod -R g+rX,o= /etc/rtctl
    runuser -u rtctl -- /opt/rtctl/venv/bin/rtctl check /etc/rtctl/arm.yaml
    install -m 0644 /opt/rtctl/src/systemd/rtctl@.service /etc/systemd/system/
    systemctl daemon-reload
' 2>&1 | tee -a "$OUT/report.txt"
log "systemctl enable --now rtctl@arm (returns at READY=1)"
inside systemctl enable --now rtctl@arm 2>&1 | tee -a "$OUT/report.txt" || true

show() { inside systemctl show -p ActiveState,SubState,Result,NRestarts,ExecMainStatus,MainPID rtctl@arm | paste -sd' '; }
log "started: $(show)"
# config/daemon.yaml starts in hold: an operator of the rtctl group starts the trajectory (docs/install.md)
inside runuser -u rtctl -- /opt/rtctl/venv/bin/rtctl ctl arm start 2>&1 | tee -a "$OUT/report.txt" || true
pid=$(inside systemctl show -p MainPID --value rtctl@arm)
if [[ $pid != 0 ]]; then
    inside grep -E 'Max realtime priority|Max locked memory' "/proc/$pid/limits" | tee -a "$OUT/report.txt" || true
    inside ps -Lo tid,cls,rtprio,comm -p "$pid" | tee -a "$OUT/report.txt" || true
fi

# -- the soak: a line a minute, so that a failure shows when it came ----------------------------
end=$((SECONDS + SECONDS_TO_SOAK))
while [[ $SECONDS -lt $end ]]; do
    sleep $((end - SECONDS < 60 ? end - SECONDS : 60))
    log "$(show) | $(inside /opt/rtctl/venv/bin/rtctl status --socket /run/rtctl/arm/status.sock 2>&1 | head -1)"
done

log "after ${SECONDS_TO_SOAK} s: $(show)"
inside /opt/rtctl/venv/bin/rtctl status --socket /run/rtctl/arm/status.sock 2>&1 | tee -a "$OUT/report.txt" || true
inside /opt/rtctl/venv/bin/python -c '
import json; from rtctl.runtime.status import query
print(json.dumps(query("/run/rtctl/arm/status.sock"), indent=1))' >"$OUT/status.json" 2>&1 || true
inside systemctl status --no-pager rtctl@arm >"$OUT/systemctl-status.txt" 2>&1 || true
log "systemctl stop rtctl@arm"
inside systemctl stop rtctl@arm || true
log "stopped: $(show)"
inside journalctl -u rtctl@arm -b -o short-monotonic --no-pager >"$OUT/journal.txt" 2>&1 || true
# the telemetry (wake_us per tick: every late wake-up and how long) lives in the container's tmpfs
inside tar -C /var/lib/rtctl/arm -czf - . >"$OUT/state-dir.tar.gz" 2>/dev/null || true
grep -E 'sched_fifo|SCHED_FIFO|stopped on|error|fault|overrun' "$OUT/journal.txt" | grep -v 'deadline overruns since' \
    | tail -20 | tee -a "$OUT/report.txt" || true
log "report, status JSON and journal in $OUT"
