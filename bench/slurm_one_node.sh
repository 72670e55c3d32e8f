#!/usr/bin/env bash
# A one-node SLURM cluster on this machine, to run the workflow through workflow/profiles/slurm.
#
#   sudo apt-get install -y slurm-wlm          # Debian 12: 22.05.8, brings munge
#   sudo bench/slurm_one_node.sh start [DIR]   # config, state and logs in DIR (default: a new temp dir)
#   sinfo && srun hostname                     # on this host the clients find the config by themselves
#   .venv/bin/snakemake --profile workflow/profiles/slurm --slurm-status-command squeue \
#       --slurm-init-seconds-before-status-checks 5 --config site_dir=... --jobs 4
#   .venv/bin/pytest tests/integration/test_slurm_cluster.py   # the tiny site through the profile
#   sudo bench/slurm_one_node.sh stop DIR
#
# Must run as root (SlurmUser=root; munged, if not running, is started as the munge user). There is
# no accounting (slurmdbd): `sacct` fails, so the SLURM executor plugin must be told to read job
# states from `squeue` (--slurm-status-command squeue; with the default, sacct, Snakemake waits forever).
# slurmd runs "configless": it fetches slurm.conf from slurmctld and links /run/slurm/conf to its copy,
# which is where commands run inside jobs find it (the SLURM jobstep plugin strips SLURM_* variables,
# SLURM_CONF included, from its nested srun, so SLURM_CONF alone is not enough). A slurm.conf in
# /etc/slurm/ would take precedence over /run/slurm/conf for client commands.
# Never run by the tests; tests/integration/test_slurm_cluster.py uses a cluster if `sinfo` reaches one.
set -euo pipefail

cmd=${1:-start}
dir=${2:-}

stop() {
    local d name pid pids=()
    d=$(realpath "$1")
    for name in slurmd slurmctld munged; do  # munged.pid exists only if this script started munged
        if [[ -s $d/$name.pid ]]; then
            pid=$(cat "$d/$name.pid")
            kill "$pid" 2>/dev/null && pids+=("$pid")
            rm -f "$d/$name.pid"
        fi
    done
    for _ in $(seq 20); do  # wait (up to 10 s) until they have exited
        for pid in "${pids[@]}"; do kill -0 "$pid" 2>/dev/null && { sleep 0.5; continue 2; }; done
        break
    done
    # the configless slurmd's link to its config copy
    if [[ $(readlink /run/slurm/conf 2>/dev/null) == "$d"/* ]]; then
        rm -f /run/slurm/conf
    fi
    echo "stopped the daemons of $d"
}

if [[ $cmd == stop ]]; then
    [[ -n $dir ]] || { echo "usage: $0 stop DIR" >&2; exit 2; }
    stop "$dir"
    exit 0
fi
[[ $cmd == start ]] || { echo "usage: $0 start [DIR] | stop DIR" >&2; exit 2; }
[[ $(id -u) == 0 ]] || { echo "run as root" >&2; exit 1; }
command -v slurmctld >/dev/null || { echo "slurmctld not found: apt-get install -y slurm-wlm" >&2; exit 1; }

dir=${dir:-$(mktemp -d /tmp/slurm1.XXXXXX)}
dir=$(realpath "$dir")
mkdir -p "$dir"/{state,spool,log}
host=$(hostname -s)
# "NodeName=host CPUs=.. Boards=.. SocketsPerBoard=.. CoresPerSocket=.. ThreadsPerCore=.."
node=$(slurmd -C | head -1 | sed "s/ RealMemory=.*//")
mem=$(( $(awk '/MemTotal/ {print int($2 / 1024)}' /proc/meminfo) * 85 / 100 ))

cat > "$dir/slurm.conf" <<EOF
ClusterName=onenode
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CryptoType=crypto/munge
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
SchedulerType=sched/backfill
SlurmctldParameters=enable_configless
ReturnToService=2
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
SlurmctldPort=6817
SlurmdPort=6818
MinJobAge=300
$node RealMemory=$mem State=UNKNOWN
PartitionName=normal Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF

# munge: reuse a running munged (default socket), else start one with the packaged key
rm -f "$dir/munged.pid"
if ! { munge -n </dev/null | unmunge; } >/dev/null 2>&1; then
    key=/etc/munge/munge.key  # the munge package creates it
    if [[ ! -s $key ]]; then
        /usr/sbin/mungekey --create --keyfile "$key" && chown munge:munge "$key" && chmod 400 "$key"
    fi
    mkdir -p /run/munge && chown munge:munge /run/munge && chmod 755 /run/munge
    touch "$dir/munged.pid" && chown munge:munge "$dir/munged.pid"
    su -s /bin/sh munge -c "/usr/sbin/munged --pid-file=$dir/munged.pid"
    sleep 1
    munge -n </dev/null | unmunge >/dev/null || { echo "munged does not work" >&2; exit 1; }
fi

export SLURM_CONF=$dir/slurm.conf
slurmctld -f "$SLURM_CONF"
# configless slurmd (see the top): it fetches slurm.conf from slurmctld, /run/slurm/conf -> its copy
sleep 1
slurmd --conf-server "$host:6817"
for _ in $(seq 30); do
    if sinfo -h -o %T 2>/dev/null | grep -qx idle; then
        sinfo
        echo "cluster up (config $SLURM_CONF, logs $dir/log/); stop it with: $0 stop $dir"
        exit 0
    fi
    sleep 1
done
echo "the node did not come up idle; see $dir/log/" >&2
sinfo >&2 || true
exit 1
