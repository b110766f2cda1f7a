#!/usr/bin/env bash
# Issue 17: boot systemd and run the shipped unit under it, with its full sandbox, and read
# the pose from a consumer that runs as another user (nobody, group minenav) in another unit.
#
# The machine need not have systemd as PID 1: systemd (/lib/systemd/systemd) boots as PID 1 of
# fresh namespaces (pid, mount, net, uts, ipc, and cgroup with a cgroup2 hierarchy of its own
# when the kernel has cgroup2) on an OVERLAY of the host's root whose upper
# layer is a tmpfs — every write of systemd (systemd-tmpfiles at boot empties /tmp!) and of the
# test lands in that tmpfs, never on the host. Its own network namespace keeps networkd off the
# host's interfaces. At the end PID 1 is killed (SIGKILL) and the tmpfs goes with the namespace.
#
#   sudo tests/systemd/boot_unit.sh [MINENAV_BIN [CONSUMER_BIN]]
#   (defaults: $MINENAV_BIN or target/release/minenav; $MINENAV_CONSUMER_BIN or
#    target/release/examples/pose_consumer — `cargo build --release --example pose_consumer`)
#
# Prints SKIP and exits 0 when not root or when unshare, overlayfs or systemd is missing.
set -euo pipefail

here="$(cd "$(dirname "$0")/../.." && pwd)"
BIN="$(realpath "${1:-${MINENAV_BIN:-$here/target/release/minenav}}")"
CONSUMER="$(realpath "${2:-${MINENAV_CONSUMER_BIN:-$here/target/release/examples/pose_consumer}}")"
SYSTEMD=/lib/systemd/systemd

skip() { echo "SKIP: $*"; exit 0; }
[ "$(id -u)" = 0 ] || skip "not root"
for t in unshare nsenter chroot setpriv; do command -v "$t" >/dev/null || skip "no $t"; done
[ -x "$SYSTEMD" ] || skip "no $SYSTEMD"
grep -qw overlay /proc/filesystems || modprobe overlay 2>/dev/null || true
grep -qw overlay /proc/filesystems || skip "no overlayfs"
[ -x "$BIN" ] || { echo "FAIL: no minenav binary at $BIN"; exit 1; }
[ -x "$CONSUMER" ] || { echo "FAIL: no consumer at $CONSUMER (cargo build --release --example pose_consumer)"; exit 1; }

started=$(date +%s)
D="$(mktemp -d /var/tmp/minenav-systemd-test.XXXXXX)"
mkdir -p "$D/root" "$D/rw" "$D/stage"
ns_pid=""   # the unshare process; its child is the namespace's PID 1 (systemd)
sd_pid=""
cg=""       # the namespace's cgroup (v2), when the kernel has cgroup2
cleanup() {
    set +e
    if [ -n "$sd_pid" ]; then kill -KILL "$sd_pid" 2>/dev/null; fi
    if [ -n "$ns_pid" ]; then wait "$ns_pid" 2>/dev/null; fi
    # The mounts lived in the namespace's mount namespace: nothing to unmount on the host but
    # the cgroup2 view of step 2, once the namespace's cgroups are empty.
    if [ -n "$cg" ]; then
        for _ in $(seq 50); do
            find "$cg" -depth -type d -exec rmdir {} + 2>/dev/null
            [ -d "$cg" ] || break; sleep 0.1
        done
        umount "$D/cg"
    fi
    rm -rf "$D"
}
trap cleanup EXIT
fail() { echo "FAIL: $*"; exit 1; }

# 1. A short log (the corridor with a 3 s static start and no branch; no LiDAR).
sed -e 's/static_start_s = 10.0/static_start_s = 3.0/' \
    -e 's/\[40.0, 0.0, 0.0\], \[40.0, 21.5, 0.0\]/[30.0, 0.0, 0.0]/' \
    "$here/scenarios/short-corridor.toml" > "$D/stage/scenario.toml"
"$BIN" sim "$D/stage/scenario.toml" --no-lidar -q -o "$D/stage/sim"
cp "$BIN" "$D/stage/minenav"
cp "$CONSUMER" "$D/stage/pose_consumer"

# 2. Boot systemd as PID 1 of new namespaces on the overlay root (upper layer: a tmpfs).
# With cgroup2 in the kernel, systemd gets a unified hierarchy of its own — a child cgroup of
# the root, in its own cgroup namespace — whatever the host mounts (cgroup v1 here): sandboxing
# that needs cgroup2 (IPAddressAllow=/IPAddressDeny= are BPF programs on the unit's cgroup) is
# then real, and step 8 checks it.
if grep -qw cgroup2 /proc/filesystems && [ "${MINENAV_SYSTEMD_CGROUP2:-1}" = 1 ]; then
    mkdir "$D/cg"
    if mount -t cgroup2 minenav-cg "$D/cg"; then
        cg="$D/cg/minenav-systemd-test.$$"
        mkdir "$cg"
    fi
fi
into_cgroup=(env)
[ -n "$cg" ] && into_cgroup=(bash -c 'echo $$ > "$0/cgroup.procs" && exec "$@"' "$cg" unshare --cgroup)
"${into_cgroup[@]}" unshare --fork --pid --mount --net --uts --ipc --propagation private \
    env D="$D" SYSTEMD="$SYSTEMD" CG="$cg" bash -c '
    set -e
    mount -t tmpfs -o size=2g,mode=0755 minenav-sd "$D/rw"
    mkdir "$D/rw/upper" "$D/rw/work"
    mount -t overlay overlay -o lowerdir=/,upperdir="$D/rw/upper",workdir="$D/rw/work" "$D/root"
    mount -t proc proc "$D/root/proc"
    mount --rbind /sys "$D/root/sys"
    if [ -n "$CG" ]; then mount -t cgroup2 cgroup2 "$D/root/sys/fs/cgroup"; fi
    mount --rbind /dev "$D/root/dev"
    mount -t tmpfs -o mode=1777 tmpfs "$D/root/tmp"
    mount -t tmpfs -o mode=0755 tmpfs "$D/root/run"
    mkdir -p "$D/root/stage" && mount --bind "$D/stage" "$D/root/stage"
    exec chroot "$D/root" env container=docker "$SYSTEMD" --system --unit=multi-user.target
' > "$D/console.log" 2>&1 &
ns_pid=$!
for _ in $(seq 100); do
    sd_pid="$(cat /proc/$ns_pid/task/$ns_pid/children 2>/dev/null | awk '{print $1}')"
    [ -n "$sd_pid" ] && [ "$(cat /proc/$sd_pid/comm 2>/dev/null)" = systemd ] && break
    sleep 0.1
done
[ -n "$sd_pid" ] || fail "systemd did not start: $(cat "$D/console.log")"
in_sd() { nsenter -t "$sd_pid" -a -r -w "$@"; }
for _ in $(seq 100); do in_sd systemctl is-system-running >/dev/null 2>&1 && break
    s="$(in_sd systemctl is-system-running 2>/dev/null || true)"
    case "$s" in running|degraded) break;; esac; sleep 0.3; done
state="$(in_sd timeout 90 systemctl is-system-running --wait 2>/dev/null || true)"
cgfs="$(in_sd stat -fc %T /sys/fs/cgroup)"
echo "booted: systemd $( in_sd systemctl --version | head -1 | awk '{print $2}') as PID 1 (host pid $sd_pid), state $state, /sys/fs/cgroup: $cgfs"
case "$state" in running|degraded) ;; *) fail "system state $state: $(tail -30 "$D/console.log")";; esac
[ "$state" = degraded ] && in_sd systemctl --failed --no-legend | sed 's/^/  failed at boot: /'

# 3. Install as the README says, plus the consumer and the replay drop-ins.
in_sd /stage/minenav install --prefix / >/dev/null
in_sd install -m 0755 /stage/pose_consumer /usr/local/bin/minenav-pose-consumer
in_sd sh -ec '
    cp /usr/local/share/doc/minenav/minenav-consumer.example.service /etc/systemd/system/minenav-consumer.service
    install -d /var/lib/minenav
    { cat /stage/sim/config.toml; printf "\n[daemon]\niceoryx2_config = \"/etc/minenav/iceoryx2.toml\"\n"; } > /etc/minenav/config.toml
    chmod 0640 /etc/minenav/config.toml
    systemd-sysusers
    systemd-tmpfiles --create
    install -m 0600 -o minenav -g minenav /stage/sim/sensors.mcap /var/lib/minenav/replay.mcap
    chgrp minenav /etc/minenav/config.toml
    mkdir -p /etc/systemd/system/minenav.service.d /etc/systemd/system/minenav-consumer.service.d
    printf "[Service]\nExecStart=\nExecStart=/usr/local/bin/minenav run --config /etc/minenav/config.toml --replay /var/lib/minenav/replay.mcap\n" \
        > /etc/systemd/system/minenav.service.d/replay.conf
    printf "[Service]\nExecStart=\nExecStart=/usr/local/bin/minenav-pose-consumer --iceoryx2-config /etc/minenav/iceoryx2.toml --count 20 --timeout-s 60\nRestart=no\n" \
        > /etc/systemd/system/minenav-consumer.service.d/count.conf
    systemctl daemon-reload
'
in_sd systemd-analyze verify /etc/systemd/system/minenav.service 2>&1 | sed 's/^/  verify: /' || true

# 4. The daemon, then the consumer.
t0=$(date +%s)
in_sd systemctl start minenav || { in_sd journalctl -u minenav --no-pager | tail -40; fail "systemctl start minenav"; }
echo "minenav: $(in_sd systemctl is-active minenav) after $(( $(date +%s) - t0 )) s (Type=notify: start returns at READY=1)"
[ "$(in_sd systemctl is-active minenav)" = active ] || fail "minenav not active"
in_sd systemctl show minenav -p User -p MainPID -p StatusText -p NRestarts | sed 's/^/  minenav /'
muser="$(in_sd systemctl show minenav -p User --value)"
mpid="$(in_sd systemctl show minenav -p MainPID --value)"
[ "$muser" = minenav ] || fail "minenav runs as $muser"
[ "$(in_sd stat -c %U /proc/$mpid)" = minenav ] || fail "minenav main process is not the user minenav"

in_sd systemctl start minenav-consumer
for _ in $(seq 120); do
    s="$(in_sd systemctl show minenav-consumer -p ActiveState --value)"
    case "$s" in active|activating|reloading) sleep 0.5;; *) break;; esac
done
cres="$(in_sd systemctl show minenav-consumer -p Result --value)"
cuser="$(in_sd systemctl show minenav-consumer -p User --value)"
poses="$(in_sd journalctl -u minenav-consumer -o cat --no-pager | grep -c '"seq"' || true)"
uid_line="$(in_sd journalctl _SYSTEMD_UNIT=minenav-consumer.service -o export --no-pager | grep '^_UID=' | sort -u | tr '\n' ' ' | sed 's/ $//' || true)"
echo "consumer: result $cres, User=$cuser, journal $uid_line (nobody is $(in_sd id -u nobody)), $poses poses"
in_sd journalctl -u minenav-consumer -o cat --no-pager | grep '"seq"' | tail -2 | sed 's/^/  /' || true
[ "$cres" = success ] || { set +e
    in_sd journalctl -u minenav-consumer --no-pager | cut -c1-300 | grep -v '^\s*$' | head -20
    in_sd journalctl -u minenav --no-pager | tail -30
    in_sd ls -laR /run/minenav | head -60
    fail "consumer failed"; }
[ "$cuser" = nobody ] || fail "consumer user $cuser"
[ "$uid_line" = "_UID=$(in_sd id -u nobody)" ] || fail "consumer journal $uid_line"
[ "$poses" -ge 20 ] || fail "consumer read $poses poses"

# 5. minenav status as nobody in the group minenav. Like a consumer it needs /run/minenav/shm
# as its /dev/shm (from a plain shell, `setpriv`, it finds no segments: HangsInCreation), so it
# runs in a transient unit with the consumer unit's two lines.
status="$(in_sd systemd-run --quiet --wait --pipe -p User=nobody -p SupplementaryGroups=minenav \
    -p BindPaths=/run/minenav/shm:/dev/shm -p PrivateMounts=yes \
    /usr/local/bin/minenav status --config /etc/minenav/config.toml --json)" \
    || fail "minenav status as nobody: $status"
echo "status (as nobody, group minenav): $status" | cut -c1-400
echo "$status" | grep -q '{' || fail "no health report"
# From a plain shell it cannot work, and says how to run it instead.
plain="$(in_sd setpriv --reuid nobody --regid nogroup --groups minenav \
    /usr/local/bin/minenav status --config /etc/minenav/config.toml --timeout-s 1 2>&1 || true)"
echo "status from a plain shell: $plain" | tail -1 | cut -c1-300
echo "$plain" | grep -q 'BindPaths=/run/minenav/shm:/dev/shm' || fail "status from a plain shell gave no hint"

# The consumer unit as one long run (no --count): steps 6 and 7 watch it across restarts.
long_consumer() {
    in_sd sh -ec '
        printf "[Service]\nExecStart=\nExecStart=/usr/local/bin/minenav-pose-consumer --iceoryx2-config /etc/minenav/iceoryx2.toml --timeout-s 120\nRestart=no\n" \
            > /etc/systemd/system/minenav-consumer.service.d/count.conf
        systemctl daemon-reload'
}

# 6. A restart of the daemon under a consumer that stays connected: one consumer process (one
# invocation of its unit) reads poses of the old instance and of the new one.
if [ "${MINENAV_SYSTEMD_RESTART:-1}" = 1 ]; then
    long_consumer
    in_sd systemctl restart minenav
    in_sd systemctl start minenav-consumer
    inv="$(in_sd systemctl show minenav-consumer -p InvocationID --value)"
    seen() { in_sd journalctl _SYSTEMD_INVOCATION_ID="$inv" -o cat --no-pager | grep -o '"instance_id":[0-9]*' | sort -u | wc -l; }
    poses_of() { in_sd journalctl _SYSTEMD_INVOCATION_ID="$inv" -o cat --no-pager | grep -c '"seq"' || true; }
    for _ in $(seq 100); do [ "$(poses_of)" -ge 20 ] && break; sleep 0.2; done
    [ "$(poses_of)" -ge 20 ] || fail "the long consumer read $(poses_of) poses"
    in_sd systemctl restart minenav
    [ "$(in_sd systemctl is-active minenav)" = active ] || fail "minenav not active after restart"
    for _ in $(seq 150); do [ "$(seen)" -ge 2 ] && break; sleep 0.2; done
    ids="$(seen)"
    still="$(in_sd systemctl show minenav-consumer -p ActiveState --value)"
    same="$(in_sd systemctl show minenav-consumer -p InvocationID --value)"
    echo "after restart: consumer $still (same invocation: $([ "$same" = "$inv" ] && echo yes || echo no)), $ids daemon instances seen, $(poses_of) poses"
    [ "$ids" -ge 2 ] || fail "the consumer saw $ids daemon instances across the restart"
    [ "$still" = active ] && [ "$same" = "$inv" ] || fail "the consumer did not stay connected ($still)"
    in_sd systemctl stop minenav-consumer
fi

# 7. Stopped and started while the vehicle drives, with a state file: the restarted daemon
# resumes from the state it saved on SIGTERM (the replay goes on from the state's time, as a
# vehicle's sensors do), and a consumer that stays connected sees RESUMED poses where the
# vehicle is, not a pose at the configured start.
if [ "${MINENAV_SYSTEMD_RESUME:-1}" = 1 ]; then
    in_sd sh -ec '
        systemctl stop minenav
        rm -rf /var/lib/minenav/nav-state.json /var/lib/minenav/map
        sed -i "s|^\[daemon\]$|[daemon]\nstate_file = \"/var/lib/minenav/nav-state.json\"|" /etc/minenav/config.toml
        grep -q "^state_file" /etc/minenav/config.toml'
    long_consumer
    in_sd systemctl start minenav
    in_sd systemctl start minenav-consumer
    inv="$(in_sd systemctl show minenav-consumer -p InvocationID --value)"
    journal() { in_sd journalctl _SYSTEMD_INVOCATION_ID="$inv" -o cat --no-pager | grep '"seq"' || true; }
    # Drive 4 s past the end of the static start (the scenario's static_start_s = 3).
    for _ in $(seq 200); do
        moving="$(journal | python3 -c '
import json, sys
t = [json.loads(l)["t_ns"] for l in sys.stdin if l.startswith("{")]
print(1 if t and t[-1] - t[0] > 7e9 else 0)')"
        [ "$moving" = 1 ] && break; sleep 0.2
    done
    [ "$moving" = 1 ] || fail "the drive before the restart did not get going ($(journal | wc -l) poses)"
    in_sd systemctl stop minenav
    in_sd test -s /var/lib/minenav/nav-state.json || fail "no nav-state.json saved on stop"
    in_sd systemctl start minenav
    for _ in $(seq 100); do
        n="$(journal | grep -o '"instance_id":[0-9]*' | sort -u | wc -l)"
        [ "$n" -ge 2 ] && [ "$(journal | tail -1 | grep -c instance_id)" = 1 ] && break; sleep 0.2
    done
    sleep 1
    in_sd journalctl -u minenav --no-pager -o cat | grep -E 'resumed|skipped' | tail -2 | sed 's/^/  minenav: /' || true
    report="$(journal | python3 -c '
import json, sys
truth = []
for line in open(sys.argv[1]):
    f = line.split()
    if f and not f[0].startswith("#"):
        truth.append((float(f[0]), float(f[1]), float(f[2])))
poses = [json.loads(l) for l in sys.stdin if l.startswith("{")]
ids = list(dict.fromkeys(p["instance_id"] for p in poses))
if len(ids) < 2:
    print("FAIL only", len(ids), "daemon instance(s) seen"); sys.exit()
after = [p for p in poses if p["instance_id"] == ids[-1]]
RESUMED, NAVIGATING = 1 << 5, 1 << 1
def err(p):
    t = p["t_ns"] * 1e-9
    _, x, y = min(truth, key=lambda r: abs(r[0] - t))
    return ((p["position_m"][0] - x) ** 2 + (p["position_m"][1] - y) ** 2) ** 0.5
flagged = all(p["status"] & RESUMED and p["status"] & NAVIGATING for p in after)
worst = max(err(p) for p in after)
last_before = [p for p in poses if p["instance_id"] == ids[-2]][-1]
ok = flagged and worst <= 0.1 and after[0]["seq"] == 0
print("OK" if ok else "FAIL", "%d poses after the restart, all RESUMED+NAVIGATING: %s, first at "
      "%.2f s (the old instance last published %.2f s), seq from %d, worst horizontal error "
      "against the truth %.3f m" % (len(after), flagged, after[0]["t_ns"] * 1e-9,
      last_before["t_ns"] * 1e-9, after[0]["seq"], worst))
' "$D/stage/sim/truth.tum")"
    echo "resume under systemd: $report"
    case "$report" in OK*) ;; *) in_sd journalctl -u minenav --no-pager | tail -20; fail "resume: $report";; esac
    in_sd systemctl stop minenav-consumer
fi

# 8. The unit's IP filter, from inside the unit's own cgroup and sandbox (an ExecStartPost= of
# the unit itself): UDP to the LiDAR networks it allows goes out, to any other address is
# refused. The addresses sit on lo so that each has a route; the filter sees the destination.
if [ "$cgfs" = cgroup2fs ]; then
    in_sd sh -ec '
        ip link set lo multicast on
        for a in 10.9.0.1/32 192.168.7.1/32 169.254.7.1/32 203.0.113.7/32; do ip addr add "$a" dev lo; done
        ip route add 224.0.0.0/4 dev lo
        printf "%s\n" "[Service]" \
            "ExecStartPost=/bin/bash -c \"for a in 127.0.0.1 10.9.0.1 192.168.7.1 169.254.7.1 224.0.0.251 203.0.113.7; do if echo x 2>/dev/null >/dev/udp/\$a/7502; then echo ipcheck \$a sent; else echo ipcheck \$a refused; fi; done\"" \
            > /etc/systemd/system/minenav.service.d/ipcheck.conf
        systemctl daemon-reload
        systemctl restart minenav'
    in_sd systemctl show minenav -p IPAddressAllow -p IPAddressDeny | sed 's/^/  minenav /'
    checks="$(in_sd journalctl -u minenav -o cat --no-pager | grep '^ipcheck' | tail -6 | tr '\n' ' ')"
    echo "IP filter (from the unit's cgroup): $checks"
    want="ipcheck 127.0.0.1 sent ipcheck 10.9.0.1 sent ipcheck 192.168.7.1 sent ipcheck 169.254.7.1 sent ipcheck 224.0.0.251 sent ipcheck 203.0.113.7 refused "
    [ "$checks" = "$want" ] || fail "IP filter: $checks (want: $want)"
    in_sd rm /etc/systemd/system/minenav.service.d/ipcheck.conf
else
    echo "IP filter: not checked (systemd runs on $cgfs: IPAddressAllow= needs cgroup2)"
fi

in_sd journalctl -u minenav --no-pager | grep -iE 'warn|error|denied' | head -10 | sed 's/^/  minenav journal: /' || true
echo "PASS ($(( $(date +%s) - started )) s)"
