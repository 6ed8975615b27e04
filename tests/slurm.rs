//! `deer sweep --emit slurm` against a real single-node Slurm (Debian's slurm-wlm and munge; the
//! daemons are started here with a throw-away config and stopped at the end): the array job runs
//! every grid run to the end and `deer report` reads them. Skips, saying why, where Slurm is not
//! installed or the test is not root, unless DEER_REQUIRE_SLURM is set (as .ci/run does).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn have(bin: &str) -> bool {
    Command::new("sh")
        .args(["-c", &format!("command -v {bin} || test -x /usr/sbin/{bin}")])
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn skip(why: &str) -> bool {
    if std::env::var_os("DEER_REQUIRE_SLURM").is_some() {
        panic!("DEER_REQUIRE_SLURM is set but {why}");
    }
    eprintln!("SKIPPED: {why}");
    true
}

fn sh(cmd: &str, env: &[(&str, &Path)]) -> std::process::Output {
    let mut c = Command::new("sh");
    c.args(["-c", cmd]);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().unwrap()
}

/// The daemons of one test cluster; stopped (by their pid files) when dropped.
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
}

impl Drop for Cluster {
    /// Stop both daemons and wait (up to 10 s) until they have exited: slurmctld writes its state
    /// files as it shuts down, so removing the test's folder before then can fail.
    fn drop(&mut self) {
        let pids: Vec<String> = ["slurmd.pid", "slurmctld.pid"]
            .iter()
            .filter_map(|f| std::fs::read_to_string(self.dir.join(f)).ok())
            .map(|p| p.trim().to_string())
            .collect();
        for p in &pids {
            let _ = Command::new("kill").arg(p).status();
        }
        let alive = |p: &String| {
            Command::new("kill")
                .args(["-0", p])
                .status()
                .is_ok_and(|s| s.success())
        };
        for _ in 0..100 {
            if !pids.iter().any(alive) {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
    }
}

/// `deer sweep GRID --seeds SEEDS --out OUT --emit slurm` (one CPU, 20 minutes a task): the path it
/// prints, the script to submit.
fn emit(grid: &Path, seeds: &str, out: &Path, extra: &[&str]) -> PathBuf {
    let o = Command::new(env!("CARGO_BIN_EXE_deer"))
        .args([
            "sweep",
            grid.to_str().unwrap(),
            "--seeds",
            seeds,
            "--out",
            out.to_str().unwrap(),
        ])
        .args(["--emit", "slurm", "--cpus-per-task", "1", "--time", "0:20:00"])
        .args(extra)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    PathBuf::from(String::from_utf8(o.stdout).unwrap().trim())
}

/// Wait (up to 10 minutes) until Slurm lists job `job` no more: every array task has ended.
fn drained(conf: &Path, job: &str) {
    let t0 = Instant::now();
    while !String::from_utf8_lossy(&sh(&format!("squeue -h -j {job}"), &[("SLURM_CONF", conf)]).stdout)
        .trim()
        .is_empty()
    {
        assert!(
            t0.elapsed() < Duration::from_secs(600),
            "job {job} still queued or running after 10 minutes"
        );
        std::thread::sleep(Duration::from_secs(1));
    }
}

fn start_cluster(dir: &Path) -> Cluster {
    let host = String::from_utf8(sh("hostname -s", &[]).stdout)
        .unwrap()
        .trim()
        .to_string();
    for d in ["state", "spool"] {
        std::fs::create_dir_all(dir.join(d)).unwrap();
    }
    let port = 17000 + (std::process::id() % 2000) * 2;
    let d = dir.display();
    let conf = dir.join("slurm.conf");
    std::fs::write(
        &conf,
        format!(
            "ClusterName=deertest\nSlurmctldHost={host}\nSlurmUser=root\nSlurmdUser=root\n\
             SlurmctldPort={port}\nSlurmdPort={}\nAuthType=auth/munge\n\
             StateSaveLocation={d}/state\nSlurmdSpoolDir={d}/spool\n\
             SlurmctldPidFile={d}/slurmctld.pid\nSlurmdPidFile={d}/slurmd.pid\n\
             SlurmctldLogFile={d}/slurmctld.log\nSlurmdLogFile={d}/slurmd.log\n\
             ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\nJobAcctGatherType=jobacct_gather/none\n\
             SelectType=select/cons_tres\nSelectTypeParameters=CR_CPU\nReturnToService=2\nMpiDefault=none\n\
             NodeName={host} CPUs=2 State=UNKNOWN\nPartitionName=debug Nodes={host} Default=YES MaxTime=INFINITE State=UP\n",
            port + 1
        ),
    )
    .unwrap();
    // munge: a key and its run directory, then the daemon (unless one answers already)
    let munge = sh(
        "if ! munge -n </dev/null 2>/dev/null | unmunge >/dev/null 2>&1; then \
           mkdir -p /etc/munge /run/munge /var/log/munge /var/lib/munge; \
           [ -s /etc/munge/munge.key ] || dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 2>/dev/null; \
           chown munge:munge /etc/munge/munge.key /run/munge /var/log/munge /var/lib/munge 2>/dev/null; \
           chmod 400 /etc/munge/munge.key; \
           (munged --force || /usr/sbin/munged --force) && sleep 1; \
         fi; munge -n </dev/null | unmunge",
        &[],
    );
    assert!(
        munge.status.success(),
        "munge: {}",
        String::from_utf8_lossy(&munge.stderr)
    );
    let cluster = Cluster {
        dir: dir.to_path_buf(),
        conf: conf.clone(),
    };
    for daemon in ["slurmctld", "slurmd"] {
        let o = sh(&format!("/usr/sbin/{daemon} -f '{}'", conf.display()), &[]);
        assert!(
            o.status.success(),
            "{daemon}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    // wait for the node to come up
    let t0 = Instant::now();
    loop {
        let o = sh("sinfo -h -o %t", &[("SLURM_CONF", &conf)]);
        let state = String::from_utf8_lossy(&o.stdout).trim().to_string();
        if state == "idle" {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the Slurm node did not come up (sinfo: {state:?} {}); slurmctld.log:\n{}",
            String::from_utf8_lossy(&o.stderr),
            std::fs::read_to_string(dir.join("slurmctld.log")).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    cluster
}

#[test]
fn slurm_array_runs_the_grid_and_the_report_reads_it() {
    if !(have("slurmctld") && have("slurmd") && have("sbatch") && have("munged")) {
        skip("Slurm (slurm-wlm) or munge is not installed");
        return;
    }
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        skip("the test cluster's daemons need root");
        return;
    }
    let root = std::env::temp_dir().join(format!("deer-slurm-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).unwrap();
    let cluster = start_cluster(&root.join("cluster"));
    std::fs::write(
        root.join("hopper.toml"),
        "total_steps = 600\n[env]\ntask = \"hopper-v4\"\n[[env.changes]]\nat_step = 300\ndamping_scale = 5.0\n\
         [agent]\nhidden = [16, 16]\nbatch_size = 16\n[replay]\ncapacity = 1000\n\
         [replay.deer.detector]\nwindow = 100\nscore_every = 25\n\
         [train]\nlearning_starts = 200\ndevice = \"cpu\"\nlog_every = 100\ncheckpoint_every = 200\n",
    )
    .unwrap();
    let grid = root.join("grid.toml");
    std::fs::write(
        &grid,
        "name = \"slurm\"\nconfigs = [\"hopper.toml\"]\n[axes]\n\"replay.sampler\" = [\"per\", \"deer\"]\n",
    )
    .unwrap();
    let out = root.join("out");
    let script = emit(&grid, "0", &out, &["--partition", "debug"]);
    let o = sh(
        &format!("sbatch --parsable '{}'", script.display()),
        &[("SLURM_CONF", &cluster.conf)],
    );
    assert!(
        o.status.success(),
        "sbatch: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let job = String::from_utf8(o.stdout).unwrap().trim().to_string();
    drained(&cluster.conf, &job);
    for id in ["hopper__per__s0", "hopper__deer__s0"] {
        let p = out.join("slurm").join(id).join("summary.json");
        let logs: String = std::fs::read_dir(out.join("slurm"))
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with("slurm-"))
            .map(|e| std::fs::read_to_string(e.path()).unwrap_or_default())
            .collect();
        let text = std::fs::read_to_string(&p)
            .unwrap_or_else(|_| panic!("{id}: no summary.json; job output:\n{logs}"));
        let s: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(s["env_steps"], 600, "{id}");
    }
    let rep = root.join("report");
    let o = Command::new(env!("CARGO_BIN_EXE_deer"))
        .args(["report", out.to_str().unwrap(), "--out", rep.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["runs"], 2, "{j}");
    assert!(
        std::fs::read_to_string(rep.join("table1_convergence.md"))
            .unwrap()
            .contains("hopper-v4 / sac")
    );
    branches_wait_for_their_trunks(&root, &cluster);
    drop(cluster);
    std::fs::remove_dir_all(&root).unwrap();
}

/// A grid of branches through Slurm: `submit.sh` submits the trunk array, then the branch array
/// with `--dependency=afterok` on it, and every branch ends from its trunk's checkpoint.
fn branches_wait_for_their_trunks(root: &Path, cluster: &Cluster) {
    let trunk = std::fs::read_to_string(root.join("hopper.toml"))
        .unwrap()
        .replace("total_steps = 600", "total_steps = 400")
        .replace("[train]\n", "[train]\nlog_rewards = true\n");
    let trunk = trunk.replace("[[env.changes]]\nat_step = 300\ndamping_scale = 5.0\n", "");
    std::fs::write(root.join("trunk.toml"), trunk).unwrap();
    std::fs::write(
        root.join("trunks.toml"),
        "name = \"trunks\"\nconfigs = [\"trunk.toml\"]\n",
    )
    .unwrap();
    let grid = root.join("arms.toml");
    std::fs::write(
        &grid,
        "name = \"arms\"\ntrunk = \"trunks.toml\"\n\
         set = { total_steps = 600, \"env.changes\" = [{ at_step = 400, damping_scale = 5.0 }] }\n\
         arms = [\"m+per\", \"m+deer\"]\n",
    )
    .unwrap();
    let out = root.join("out");
    let submit = emit(&grid, "0,1", &out, &[]);
    assert!(submit.ends_with("arms/submit.sh"), "{}", submit.display());
    let o = sh(
        &format!("sh '{}'", submit.display()),
        &[("SLURM_CONF", &cluster.conf)],
    );
    let said = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(
        o.status.success(),
        "submit.sh: {said} {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let job = said.split_whitespace().last().unwrap().to_string();
    drained(&cluster.conf, &job);
    for id in ["m+per__s0", "m+deer__s0", "m+per__s1", "m+deer__s1"] {
        let dir = out.join("arms").join(id);
        let text = std::fs::read_to_string(dir.join("summary.json"))
            .unwrap_or_else(|_| panic!("{id}: no summary.json ({said})"));
        let s: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(s["env_steps"], 600, "{id}");
        let b = std::fs::read_to_string(dir.join("branch.txt")).unwrap();
        assert!(
            b.contains("trunks/trunk__s") && b.contains("step 400"),
            "{id}: {b}"
        );
    }
}
