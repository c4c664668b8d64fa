# shellcheck shell=bash
# Variables are read by the sourcing scripts or indirectly (${!var}); the watcher's and
# QEMU's arguments are literal on purpose.
# shellcheck disable=SC2034,SC2016,SC2054
# Shared by tests/hil/vm-run and tests/hil/run-suite: package installation, kernel cache,
# initramfs, and one QEMU boot with guaranteed clean-up. Source it; do not run it.

HIL_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
REPO_ROOT="$(cd "$HIL_DIR/../.." && pwd)"
HIL_CACHE="$HIL_DIR/cache"
HIL_RUNS="$HIL_CACHE/runs"

# Seconds from QEMU start to the guest's "booted" marker, and from there to the command's end.
HIL_BOOT_TIMEOUT="${HIL_BOOT_TIMEOUT:-90}"
HIL_COMMAND_TIMEOUT="${HIL_COMMAND_TIMEOUT:-600}"
HIL_MEMORY="${HIL_MEMORY:-3072}"

# The modules the guest loads (with their dependencies, resolved by modprobe on the host).
HIL_MODULES=(virtio_pci 9pnet_virtio 9p overlay vcan can-raw can-bcm vivid)
# vivid options: one instance; its default node set (capture video0, output video1, ...) gives
# the camera tests a capture device and a device without capture capability.
HIL_MODULE_PARAMS_vivid="n_devs=1"

hil_log() { echo "hil: $*" >&2; }

# Installs the Debian packages the bench needs, only those missing (apt-get update first).
hil_ensure_packages() {
    local wanted=(qemu-system-x86 busybox-static cpio kmod can-utils v4l-utils iproute2
        util-linux libclang-dev clang linux-libc-dev python3 python3-venv
        binutils # objcopy and strip: systemd/build-deb strips the packaged binaries
        libopencv-dev) # libopencv-dev: only the tracker benchmark (vservo-tracker-bench) links it
    local missing=()
    local pkg
    for pkg in "${wanted[@]}"; do
        dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q 'install ok installed' \
            || missing+=("$pkg")
    done
    if ((${#missing[@]})); then
        hil_log "installing missing packages: ${missing[*]}"
        apt-get update -qq >&2
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
            "${missing[@]}" >&2
    fi
}

# Picks the newest stock Debian 6.1 kernel package known to apt (the linux-image-amd64
# meta-package's choice on bookworm), unless a kernel is already cached.
hil_kernel_package() {
    local dep
    dep="$(apt-cache depends linux-image-amd64 2>/dev/null |
        awk '/Depends: linux-image-6\.1\.[0-9]+-[0-9]+-amd64$/{print $2; exit}')"
    if [[ -z "$dep" ]]; then
        dep="$(apt-cache search --names-only '^linux-image-6\.1\.[0-9]+-[0-9]+-amd64$' |
            awk '{print $1}' | sort -V | tail -n 1)"
    fi
    [[ -n "$dep" ]] || {
        hil_log "no linux-image-6.1.*-amd64 package known to apt (run apt-get update)"
        return 1
    }
    echo "$dep"
}

# Sets HIL_KVER and HIL_KROOT (an extracted kernel package under the cache).
hil_fetch_kernel() {
    local cached
    cached="$(find "$HIL_CACHE/kernel" -mindepth 1 -maxdepth 1 -type d -name '6.1.*-amd64' \
        2>/dev/null | sort -V | tail -n 1)"
    if [[ -n "$cached" && -f "$cached/.complete" ]]; then
        HIL_KROOT="$cached"
        HIL_KVER="$(basename "$cached")"
        return 0
    fi
    local pkg
    if ! pkg="$(hil_kernel_package 2>/dev/null)"; then
        apt-get update -qq >&2
        pkg="$(hil_kernel_package)" || return 1
    fi
    HIL_KVER="${pkg#linux-image-}"
    HIL_KROOT="$HIL_CACHE/kernel/$HIL_KVER"
    hil_log "fetching $pkg"
    local dl
    dl="$(mktemp -d "$HIL_CACHE/download.XXXXXX")"
    chmod 0777 "$dl" # apt-get download drops privileges to _apt when it can
    (cd "$dl" && apt-get download -q "$pkg" >&2) || {
        rm -rf "$dl"
        return 1
    }
    rm -rf "$HIL_KROOT"
    mkdir -p "$HIL_KROOT"
    dpkg-deb -x "$dl"/*.deb "$HIL_KROOT/x"
    rm -rf "$dl"
    mv "$HIL_KROOT/x/boot/vmlinuz-$HIL_KVER" "$HIL_KROOT/vmlinuz"
    mv "$HIL_KROOT/x/lib/modules" "$HIL_KROOT/lib-modules"
    rm -rf "$HIL_KROOT/x"
    mkdir -p "$HIL_KROOT/root/lib"
    mv "$HIL_KROOT/lib-modules" "$HIL_KROOT/root/lib/modules"
    depmod -b "$HIL_KROOT/root" "$HIL_KVER"
    touch "$HIL_KROOT/.complete"
}

# Sets HIL_INITRAMFS, rebuilding it when the kernel or the guest init script changed.
hil_build_initramfs() {
    HIL_INITRAMFS="$HIL_CACHE/initramfs-$HIL_KVER.cpio.gz"
    local stamp
    stamp="$(cat "$HIL_DIR/guest-init" "$HIL_DIR/lib.sh" | sha256sum | cut -c1-16)"
    if [[ -f "$HIL_INITRAMFS" && "$(cat "$HIL_INITRAMFS.stamp" 2>/dev/null)" == "$stamp" ]]; then
        return 0
    fi
    hil_log "building initramfs for $HIL_KVER"
    local stage
    stage="$(mktemp -d "$HIL_CACHE/initramfs.XXXXXX")"
    mkdir -p "$stage/bin" "$stage/modules"
    cp /bin/busybox "$stage/bin/busybox"
    install -m 0755 "$HIL_DIR/guest-init" "$stage/init"
    local plan="$stage/plan" m
    for m in "${HIL_MODULES[@]}"; do
        modprobe -d "$HIL_KROOT/root" -S "$HIL_KVER" --show-depends "$m" >>"$plan" || {
            hil_log "module $m is missing from the kernel package"
            rm -rf "$stage"
            return 1
        }
    done
    local line path name base params var seen=" "
    : >"$stage/modules/load-order"
    while read -r line; do
        [[ "$line" == insmod* ]] || continue
        path="$(awk '{print $2}' <<<"$line")"
        name="$(basename "$path")"
        [[ "$seen" == *" $name "* ]] && continue
        seen+="$name "
        cp "$path" "$stage/modules/$name"
        base="${name%.ko}"
        var="HIL_MODULE_PARAMS_${base//-/_}"
        params="${!var:-}"
        echo "$name $params" >>"$stage/modules/load-order"
    done <"$plan"
    rm -f "$plan"
    (cd "$stage" && find . | cpio -o -H newc --quiet | gzip -1) >"$stage.cpio.gz"
    mv "$stage.cpio.gz" "$HIL_INITRAMFS"
    echo "$stamp" >"$HIL_INITRAMFS.stamp"
    rm -rf "$stage"
}

# Run directories of bench invocations that died without cleaning up (SIGKILL) are removed.
hil_purge_stale_runs() {
    local dir pid
    for dir in "$HIL_RUNS"/*; do
        [[ -d "$dir" ]] || continue
        pid="$(cat "$dir/owner-pid" 2>/dev/null || true)"
        if [[ -z "$pid" ]] || ! kill -0 "$pid" 2>/dev/null; then
            rm -rf "$dir"
        fi
    done
}

HIL_QEMU_PID=""
HIL_RUN_DIR=""
HIL_TAIL_PID=""
HIL_WATCHER_PID=""

hil_cleanup() {
    if [[ -n "$HIL_TAIL_PID" ]]; then
        kill "$HIL_TAIL_PID" 2>/dev/null || true
        wait "$HIL_TAIL_PID" 2>/dev/null || true
        HIL_TAIL_PID=""
    fi
    if [[ -n "$HIL_QEMU_PID" ]]; then
        kill -TERM "$HIL_QEMU_PID" 2>/dev/null || true
        local i
        for i in 1 2 3 4 5 6 7 8 9 10; do
            kill -0 "$HIL_QEMU_PID" 2>/dev/null || break
            sleep 0.2
        done
        kill -KILL "$HIL_QEMU_PID" 2>/dev/null || true
        wait "$HIL_QEMU_PID" 2>/dev/null || true
        HIL_QEMU_PID=""
    fi
    if [[ -n "$HIL_RUN_DIR" ]]; then
        rm -rf "$HIL_RUN_DIR"
        HIL_RUN_DIR=""
    fi
    if [[ -n "$HIL_WATCHER_PID" ]]; then
        kill "$HIL_WATCHER_PID" 2>/dev/null || true
        HIL_WATCHER_PID=""
    fi
}

# Traps cannot run on SIGKILL: QEMU then dies by its parent-death signal, and this detached
# watcher removes the run directory once this shell is gone.
hil_start_watcher() {
    setsid sh -c 'tail --pid="$1" -f /dev/null; rm -rf "$2"' hil-watcher $$ "$HIL_RUN_DIR" \
        </dev/null >/dev/null 2>&1 &
    HIL_WATCHER_PID=$!
}

hil_install_traps() {
    trap 'hil_cleanup' EXIT
    trap 'hil_cleanup; trap - INT; kill -INT $$' INT
    trap 'hil_cleanup; trap - TERM; kill -TERM $$' TERM
    trap 'hil_cleanup; trap - HUP; kill -HUP $$' HUP
}

# python-canopen (PyPI) for the independent CiA 402 peers of the joint master (tests/hil/peers),
# in a venv of the checkout's target directory, which the guest sees at the same path. Made
# once; remade when the pinned requirements change.
hil_ensure_python_peers() {
    local peers="$HIL_DIR/peers" venv="$REPO_ROOT/target/hil-peers"
    cmp -s "$peers/requirements.txt" "$venv/requirements.txt" 2>/dev/null && return 0
    hil_log "installing python-canopen for the CiA 402 peers into $venv"
    rm -rf "$venv"
    /usr/bin/python3 -m venv "$venv" >&2 &&
        "$venv/bin/pip" install --quiet --disable-pip-version-check \
            -r "$peers/requirements.txt" >&2 &&
        cp "$peers/requirements.txt" "$venv/requirements.txt"
}

# Prepares everything a boot needs (packages, kernel, initramfs), under a lock so that
# concurrent invocations do not fetch or build over each other.
hil_prepare() {
    mkdir -p "$HIL_CACHE" "$HIL_RUNS"
    local lock rc=0
    exec {lock}>"$HIL_CACHE/.lock"
    flock "$lock"
    hil_ensure_packages && hil_ensure_python_peers && hil_fetch_kernel && hil_build_initramfs &&
        hil_purge_stale_runs || rc=1
    flock -u "$lock"
    exec {lock}>&-
    return $rc
}

# Systemd mode: the boot time-out (QEMU start to the command; sysinit alone takes ~30 s under
# TCG) and the units masked in the guest (the host's enabled services and timers, gettys, and
# what needs hardware, modules or a network the guest does not have).
HIL_SYSTEMD_BOOT_TIMEOUT="${HIL_SYSTEMD_BOOT_TIMEOUT:-300}"
HIL_SYSTEMD_MASK=(postgresql.service e2scrub_reap.service systemd-timesyncd.service
    systemd-pstore.service getty.target getty@tty1.service serial-getty@ttyS0.service
    apt-daily.timer apt-daily-upgrade.timer dpkg-db-backup.timer e2scrub_all.timer
    fstrim.timer man-db.timer systemd-modules-load.service systemd-firstboot.service
    systemd-repart.service remote-fs.target)

# hil_boot MODE ARGS...: MODE "command" runs ARGS (a shell command line, joined) in the guest
# from the current directory, streams its output to stdout and returns its exit status;
# MODE "systemd" does the same with the root's own systemd as PID 1 (the command runs as a
# service once multi-user.target is reached); MODE "shell" gives an interactive shell on this
# terminal, in the current directory. Boot failures return 125, time-outs 124.
hil_boot() {
    local mode="$1"
    shift
    local boot_timeout="$HIL_BOOT_TIMEOUT"
    local append="console=ttyS0 panic=-1 quiet loglevel=1 rdinit=/init"
    HIL_RUN_DIR="$(mktemp -d "$HIL_RUNS/run.XXXXXX")"
    echo $$ >"$HIL_RUN_DIR/owner-pid"
    hil_start_watcher
    local run="$HIL_RUN_DIR"
    {
        echo "set -o pipefail"
        printf 'cd %q || { echo "hil-guest: %q is not visible in the guest (its /tmp, /run,' "$PWD" "$PWD"
        echo ' /dev/shm, /dev, /proc and /sys are its own)" >&2; exit 125; }'
        # Same filesystem, same tools: the host's PATH (e.g. ~/.cargo/bin) works in the guest.
        printf 'export HOME=/root PATH=%q\n' "$PATH:/usr/sbin:/sbin"
        echo "export VSERVO_HIL_GUEST=1 TMPDIR=/tmp"
        local var
        for var in RUST_BACKTRACE RUST_LOG CARGO_HOME RUSTUP_HOME; do
            [[ -n "${!var:-}" ]] && printf 'export %s=%q\n' "$var" "${!var}"
        done
        printf '%s\n' "$*"
    } >"$run/command.sh"
    # The checkout gets its own share, mounted at the same path in the guest: it may live
    # under a path the guest replaces with its own (a CI clone in /tmp).
    printf '%s\n' "$REPO_ROOT" >"$run/repo-path"
    if [[ "$mode" == systemd ]]; then
        boot_timeout="$HIL_SYSTEMD_BOOT_TIMEOUT"
        echo "$boot_timeout $HIL_COMMAND_TIMEOUT" >"$run/systemd"
        printf '%s\n' "${HIL_SYSTEMD_MASK[@]}" >"$run/systemd-mask"
        # Unit status lines on the console log, for a boot that hangs.
        append+=" systemd.show_status=1"
    fi
    local serial=(-serial "file:$run/console.log")
    if [[ "$mode" == shell ]]; then
        touch "$run/interactive"
        serial=(-serial mon:stdio)
        echo 'exec /bin/bash -l' >>"$run/command.sh"
    fi
    local qemu=(qemu-system-x86_64 -accel tcg,thread=multi -machine q35 -cpu max -smp 2
        -m "$HIL_MEMORY" -nodefaults -no-user-config -display none -no-reboot
        "${serial[@]}"
        -kernel "$HIL_KROOT/vmlinuz" -initrd "$HIL_INITRAMFS"
        -append "$append"
        -fsdev "local,id=hostroot,path=/,security_model=none,readonly=on,multidevs=remap"
        -device "virtio-9p-pci,fsdev=hostroot,mount_tag=hostroot"
        -fsdev "local,id=hilxfer,path=$run,security_model=none"
        -device "virtio-9p-pci,fsdev=hilxfer,mount_tag=hilxfer"
        -fsdev "local,id=hilrepo,path=$REPO_ROOT,security_model=none,readonly=on,multidevs=remap"
        -device "virtio-9p-pci,fsdev=hilrepo,mount_tag=hilrepo")
    if [[ "$mode" == shell ]]; then
        # The terminal is QEMU's; pdeathsig still kills it if this script is killed.
        setpriv --pdeathsig KILL "${qemu[@]}"
        local rc=$?
        HIL_QEMU_PID=""
        return $rc
    fi
    local start=$SECONDS start_ns
    start_ns=$(date +%s%N)
    setpriv --pdeathsig KILL "${qemu[@]}" </dev/null >"$run/qemu.log" 2>&1 &
    HIL_QEMU_PID=$!
    while [[ ! -e "$run/booted" ]]; do
        if ! kill -0 "$HIL_QEMU_PID" 2>/dev/null; then
            hil_log "guest died during boot; console:"
            cat "$run/console.log" "$run/qemu.log" "$run/guest-error" >&2 2>/dev/null
            return 125
        fi
        if ((SECONDS - start >= boot_timeout)); then
            hil_log "guest did not boot within ${boot_timeout}s; console:"
            cat "$run/console.log" >&2 2>/dev/null
            return 125
        fi
        sleep 0.1
    done
    local boot_ms=$((($(date +%s%N) - start_ns) / 1000000))
    hil_log "guest booted in $((boot_ms / 1000)).$(printf '%03d' $((boot_ms % 1000)))s" \
        "(QEMU start to first command; guest uptime then $(cat "$run/booted")s)"
    if [[ "$mode" == systemd ]]; then
        hil_log "systemd: switch_root at guest uptime $(cat "$run/switch-root")s"
    fi
    touch "$run/output"
    # tail ends by itself once QEMU is gone, after printing everything up to EOF.
    tail -n +1 -s 0.2 --pid="$HIL_QEMU_PID" -f "$run/output" &
    HIL_TAIL_PID=$!
    local booted=$SECONDS
    while [[ ! -e "$run/status" ]]; do
        if ! kill -0 "$HIL_QEMU_PID" 2>/dev/null; then
            sleep 0.3
            [[ -e "$run/status" ]] && break
            hil_log "guest died while running the command; console:"
            cat "$run/console.log" "$run/guest-error" >&2 2>/dev/null
            return 125
        fi
        if ((SECONDS - booted >= HIL_COMMAND_TIMEOUT)); then
            hil_log "command did not finish within ${HIL_COMMAND_TIMEOUT}s"
            return 124
        fi
        sleep 0.2
    done
    local status
    status="$(cat "$run/status")"
    # The guest powers itself off after writing the status; give it a moment, then make sure.
    local _
    for _ in $(seq 1 50); do
        kill -0 "$HIL_QEMU_PID" 2>/dev/null || break
        sleep 0.1
    done
    kill -KILL "$HIL_QEMU_PID" 2>/dev/null
    wait "$HIL_QEMU_PID" 2>/dev/null
    HIL_QEMU_PID=""
    wait "$HIL_TAIL_PID" 2>/dev/null
    HIL_TAIL_PID=""
    # Written by the guest once its boot had settled (state, failed units, slowest units).
    [[ "$mode" == systemd && -f "$run/boot-report" ]] && sed 's/^/hil: systemd: /' "$run/boot-report" >&2
    hil_cleanup
    return "$status"
}
