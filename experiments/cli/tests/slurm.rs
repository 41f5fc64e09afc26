//! Sweeps beyond one machine, for real: start a single-node Slurm on this
//! machine (munged, slurmctld, slurmd, all private to a temporary folder),
//! submit a sharded sweep with `experiments/slurm/submit.sh`, wait for the
//! array and the merge job, and compare the merged folder byte for byte with
//! one local run. One shard is left half done beforehand, as a preempted task
//! leaves it, so the array task must take the resume path.
//!
//! Needs the Debian packages slurmctld, slurmd, slurm-client and munge (CI
//! installs them, see .ci/run). Without them the test prints "skipped: ..."
//! and passes, unless UVS_REQUIRE_SLURM is set (CI sets it): then it fails.
//! Runs as root (SlurmUser=root) or as any user (Slurm runs as that user, and
//! so do the jobs).

use std::io::Read;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

const SHARDS: usize = 4;
const TRIALS: &str = "trials=24";
/// Slurm states after which a job will not complete.
const FAILED: [&str; 9] = [
    "FAILED",
    "CANCELLED",
    "TIMEOUT",
    "NODE_FAIL",
    "OUT_OF_MEMORY",
    "BOOT_FAIL",
    "DEADLINE",
    "PREEMPTED",
    "SPECIAL_EXIT",
];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn uvs_bin() -> &'static str {
    env!("CARGO_BIN_EXE_uvs")
}

fn config() -> PathBuf {
    root().join("experiments/configs/compare-estimators.toml")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("uvs-slurm-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a scratch folder");
    dir
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// `name` on PATH or in the sbin folders (not on a normal user's PATH).
fn find(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .chain(["/usr/sbin", "/usr/local/sbin", "/sbin"].map(PathBuf::from))
        .map(|d| d.join(name))
        .find(|p| p.is_file())
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// This machine's short host name, as slurmctld and slurmd see it.
fn short_hostname() -> String {
    let name = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| {
            Command::new("hostname")
                .output()
                .ok()
                .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
        })
        .expect("the host name");
    name.trim()
        .split('.')
        .next()
        .expect("a host name")
        .to_string()
}

fn current_user() -> String {
    let out = Command::new("id").arg("-un").output().expect("id runs");
    assert!(out.status.success(), "id -un: {}", text(&out));
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

/// A TCP port nobody listens on right now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

fn wait_for(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < timeout, "{what}: not after {timeout:?}");
        std::thread::sleep(Duration::from_millis(250));
    }
}

/// munged, slurmctld and slurmd on localhost, configured and kept in one
/// temporary folder; stopped when dropped (also when the test fails, and then
/// the logs are printed and the folder is kept).
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
    daemons: Vec<(&'static str, Child)>,
    jobs: Vec<String>,
}

impl Cluster {
    fn start(binaries: &Binaries) -> Cluster {
        let dir = scratch("cluster");
        // munged wants every folder above its socket searchable by all, and
        // no one but its user able to read the key.
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755))
            .expect("chmod the cluster folder");
        for sub in ["state", "spool"] {
            std::fs::create_dir_all(dir.join(sub)).expect("state folders");
        }
        let mut cluster = Cluster {
            conf: dir.join("slurm.conf"),
            dir,
            daemons: Vec::new(),
            jobs: Vec::new(),
        };
        let folder = cluster.dir.clone();
        let d = move |name: &str| folder.join(name).display().to_string();

        let key = cluster.dir.join("munge.key");
        let mut bytes = [0u8; 128];
        std::fs::File::open("/dev/urandom")
            .and_then(|mut f| f.read_exact(&mut bytes))
            .expect("random bytes for the munge key");
        std::fs::write(&key, bytes).expect("write the munge key");
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600))
            .expect("chmod the munge key");
        let socket = cluster.dir.join("munge.socket");
        let mut munged = Command::new(&binaries.munged);
        munged
            .arg("--foreground")
            .arg(format!("--socket={}", socket.display()))
            .arg(format!("--key-file={}", key.display()))
            .arg(format!("--pid-file={}", d("munged.pid")))
            .arg(format!("--seed-file={}", d("munged.seed")))
            .arg(format!("--log-file={}", d("munged.log")));
        cluster.spawn("munged", munged);
        wait_for("munged's socket", Duration::from_secs(20), || {
            cluster.check_alive();
            socket.exists()
        });

        let host = short_hostname();
        let user = current_user();
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let conf = format!(
            "# A one-node Slurm for tests/slurm.rs.
ClusterName=uvs-test
SlurmctldHost={host}(127.0.0.1)
SlurmctldPort={ctld_port}
SlurmdPort={d_port}
SlurmUser={user}
SlurmdUser={user}
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={socket}
StateSaveLocation={state}
SlurmdSpoolDir={spool}
SlurmctldPidFile={ctld_pid}
SlurmdPidFile={d_pid}
SlurmctldLogFile={ctld_log}
SlurmdLogFile={d_log}
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SlurmdParameters=config_overrides
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
ReturnToService=2
MinJobAge=3600
MailProg=/bin/true
NodeName={host} NodeHostname={host} NodeAddr=127.0.0.1 CPUs={cpus} State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
",
            ctld_port = free_port(),
            d_port = free_port(),
            socket = socket.display(),
            state = d("state"),
            spool = d("spool"),
            ctld_pid = d("slurmctld.pid"),
            d_pid = d("slurmd.pid"),
            ctld_log = d("slurmctld.log"),
            d_log = d("slurmd.log"),
        );
        std::fs::write(&cluster.conf, conf).expect("write slurm.conf");

        let mut ctld = Command::new(&binaries.slurmctld);
        ctld.arg("-D").arg("-f").arg(&cluster.conf);
        cluster.spawn("slurmctld", ctld);
        let mut slurmd = Command::new(&binaries.slurmd);
        slurmd
            .arg("-D")
            .arg("-f")
            .arg(&cluster.conf)
            .arg("-N")
            .arg(&host);
        cluster.spawn("slurmd", slurmd);
        wait_for(
            "the node to be idle in sinfo",
            Duration::from_secs(90),
            || {
                cluster.check_alive();
                let out = cluster
                    .client("sinfo")
                    .args(["--noheader", "--format=%T"])
                    .output()
                    .expect("sinfo runs");
                String::from_utf8_lossy(&out.stdout).trim() == "idle"
            },
        );
        cluster
    }

    /// Start a daemon in the foreground, its output into `<name>.out`.
    fn spawn(&mut self, name: &'static str, mut command: Command) {
        let out = std::fs::File::create(self.dir.join(format!("{name}.out"))).expect("a log file");
        let err = out.try_clone().expect("a log file");
        let child = command
            .env("SLURM_CONF", &self.conf)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        self.daemons.push((name, child));
    }

    fn check_alive(&mut self) {
        for (name, child) in &mut self.daemons {
            if let Some(status) = child.try_wait().expect("daemon state") {
                panic!("{name} exited ({status}); see its log below");
            }
        }
    }

    /// A Slurm client command (sbatch, squeue, ...) talking to this cluster.
    fn client(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }

    /// `(job id, state)` of every job and array task Slurm still knows.
    fn states(&self, jobs: &[String]) -> Vec<(String, String)> {
        let out = self
            .client("squeue")
            .args(["--noheader", "--states=all", "--format=%i %T", "--jobs"])
            .arg(jobs.join(","))
            .output()
            .expect("squeue runs");
        assert!(out.status.success(), "squeue: {}", text(&out));
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(|l| l.split_once(' '))
            .map(|(id, state)| (id.to_string(), state.trim().to_string()))
            .collect()
    }

    fn print_logs(&self) {
        let mut files = Vec::new();
        let mut dirs = vec![self.dir.clone()];
        while let Some(dir) = dirs.pop() {
            for entry in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
                let path = entry.path();
                if path.is_dir() {
                    dirs.push(path);
                } else if path
                    .extension()
                    .is_some_and(|e| e == "log" || e == "out" || e == "conf")
                {
                    files.push(path);
                }
            }
        }
        files.sort();
        for file in files {
            let text = std::fs::read_to_string(&file).unwrap_or_default();
            let lines: Vec<&str> = text.lines().collect();
            eprintln!("----- {} (last 40 lines)", file.display());
            for line in &lines[lines.len().saturating_sub(40)..] {
                eprintln!("{line}");
            }
        }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        if !self.jobs.is_empty() {
            let _ = self.client("scancel").args(&self.jobs).status();
        }
        // The reverse of the start order; SIGTERM, then SIGKILL after 5 s.
        for (_, child) in self.daemons.iter_mut().rev() {
            let _ = Command::new("kill")
                .arg("-TERM")
                .arg(child.id().to_string())
                .status();
            let start = Instant::now();
            while child.try_wait().ok().flatten().is_none() && start.elapsed().as_secs() < 5 {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
        if std::thread::panicking() {
            self.print_logs();
            eprintln!("the cluster's folder is kept: {}", self.dir.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Where Slurm's and munge's programs are, if they are installed.
struct Binaries {
    munged: PathBuf,
    slurmctld: PathBuf,
    slurmd: PathBuf,
}

fn binaries() -> Result<Binaries, String> {
    let get = |name: &str| find(name).ok_or_else(|| format!("no {name}"));
    for client in ["sbatch", "squeue", "sinfo", "scancel"] {
        get(client)?;
    }
    Ok(Binaries {
        munged: get("munged")?,
        slurmctld: get("slurmctld")?,
        slurmd: get("slurmd")?,
    })
}

/// `uvs run CONFIG --set TRIALS --out OUT [extra...] --quiet`, which must succeed.
fn run_uvs(config: &Path, out: &Path, extra: &[&str]) {
    let result = Command::new(uvs_bin())
        .arg("run")
        .arg(config)
        .args(["--set", TRIALS, "--quiet", "--out"])
        .arg(out)
        .args(extra)
        .output()
        .expect("uvs runs");
    assert!(
        result.status.success(),
        "uvs run {} {extra:?}: {}",
        out.display(),
        text(&result)
    );
}

#[test]
fn a_sharded_sweep_through_slurm_merges_to_the_local_run() {
    let binaries = match binaries() {
        Ok(b) => b,
        Err(missing) => {
            let why = format!(
                "{missing}: Slurm is not installed \
                 (apt-get install slurmctld slurmd slurm-client munge)"
            );
            assert!(
                std::env::var_os("UVS_REQUIRE_SLURM").is_none(),
                "UVS_REQUIRE_SLURM is set, but {why}"
            );
            eprintln!("skipped: {why}");
            return;
        }
    };
    let start = Instant::now();
    let mut cluster = Cluster::start(&binaries);
    eprintln!(
        "slurm up (node idle) after {:.1} s",
        start.elapsed().as_secs_f64()
    );

    let out = cluster.dir.join("sweep");
    let config = config();
    // Shard 1 was started before and cut short, as a preempted task leaves
    // it: a few records, the last one half written, no summary.
    let partial = out.join("shard-1");
    run_uvs(&config, &partial, &["--shard", &format!("1/{SHARDS}")]);
    let lines = read(&partial.join("trials.jsonl"));
    let kept: Vec<&str> = lines.lines().take(5).collect();
    assert_eq!(kept.len(), 5, "shard 1 has at least 5 records");
    std::fs::write(
        partial.join("trials.jsonl"),
        format!("{}\n{{\"group\":\"thr", kept.join("\n")),
    )
    .expect("cut shard 1 short");
    std::fs::remove_file(partial.join("summary.json")).expect("shard 1's summary");

    let submit = Command::new("bash")
        .arg(root().join("experiments/slurm/submit.sh"))
        .arg(&config)
        .arg(SHARDS.to_string())
        .arg(&out)
        .args(["--set", TRIALS, "--cpus-per-task=1", "--time=00:20:00"])
        .env("UVS", uvs_bin())
        .env("SLURM_CONF", &cluster.conf)
        .output()
        .expect("submit.sh runs");
    let printed = text(&submit);
    eprint!("{printed}");
    assert!(submit.status.success(), "submit.sh failed: {printed}");
    let id_after = |prefix: &str| {
        printed
            .lines()
            .find_map(|l| l.strip_prefix(prefix))
            .and_then(|rest| rest.split(':').next())
            .filter(|id| !id.is_empty() && id.bytes().all(|b| b.is_ascii_digit()))
            .unwrap_or_else(|| panic!("no '{prefix}ID:' line from submit.sh"))
            .to_string()
    };
    let array = id_after("submitted array job ");
    let merge = id_after("submitted merge job ");
    cluster.jobs = vec![array.clone(), merge.clone()];

    wait_for(
        "the array and the merge job",
        Duration::from_secs(600),
        || {
            cluster.check_alive();
            let states = cluster.states(&cluster.jobs);
            if let Some((id, state)) = states.iter().find(|(_, s)| FAILED.contains(&s.as_str())) {
                panic!("job {id} ended {state}; all: {states:?}");
            }
            states
                .iter()
                .any(|(id, s)| *id == merge && s == "COMPLETED")
        },
    );
    let states = cluster.states(&cluster.jobs);
    for k in 0..SHARDS {
        let task = format!("{array}_{k}");
        assert!(
            states.contains(&(task.clone(), "COMPLETED".to_string())),
            "array task {task} completed: {states:?}"
        );
    }
    eprintln!(
        "array and merge done after {:.1} s",
        start.elapsed().as_secs_f64()
    );

    // Each task ran its own shard, under Slurm; shard 1 resumed.
    for k in 0..SHARDS {
        let log = read(&out.join(format!("logs/uvs-sweep-{array}_{k}.out")));
        assert!(
            log.contains(&format!("uvs shard {k}/{SHARDS}")) && log.contains("wrote "),
            "task {k}'s log: {log}"
        );
        assert_eq!(k == 1, log.contains("resuming"), "task {k}'s log: {log}");
        assert_eq!(
            read(&out.join(format!("shard-{k}/shard"))).trim(),
            format!("{k}/{SHARDS}")
        );
    }
    let merge_log = read(&out.join(format!("logs/uvs-merge-{merge}.out")));
    assert!(merge_log.contains("merging 4 shards"), "{merge_log}");

    let local = cluster.dir.join("local");
    run_uvs(&config, &local, &[]);
    let merged = out.join("merged");
    for file in ["summary.json", "trials.jsonl", "config.toml"] {
        assert!(
            read(&merged.join(file)) == read(&local.join(file)),
            "{file}: the merged sweep differs from the local run"
        );
    }
    let trials: std::collections::BTreeSet<u64> = read(&merged.join("trials.jsonl"))
        .lines()
        .map(|line| {
            let record: serde_json::Value = serde_json::from_str(line).expect("a record");
            record["trial"].as_u64().expect("a trial index")
        })
        .collect();
    assert_eq!(trials, (0..24).collect(), "every trial of {TRIALS}, merged");
    eprintln!(
        "merged == local, byte for byte, after {:.1} s",
        start.elapsed().as_secs_f64()
    );
}

/// Run experiments/slurm/`script` with bash, as Slurm would (no Slurm needed).
fn script(script: &str, args: &[&str], task: Option<usize>) -> Output {
    let mut c = Command::new("bash");
    c.arg(root().join("experiments/slurm").join(script))
        .args(args)
        .env("UVS", uvs_bin())
        .env("SLURM_CPUS_PER_TASK", "1")
        .env_remove("SLURM_ARRAY_TASK_ID");
    if let Some(k) = task {
        c.env("SLURM_ARRAY_TASK_ID", k.to_string());
    }
    c.output().expect("bash runs")
}

#[test]
fn the_scripts_refuse_what_would_spoil_a_sweep() {
    let dir = scratch("scripts");
    let out = dir.to_str().expect("utf-8 path");
    let config = config();
    let config = config.to_str().expect("utf-8 path");
    let sweep = |n: &str, trials: &str, task| {
        script(
            "sweep.sbatch",
            &[config, n, out, "--set", trials, "--set", "seed=3"],
            task,
        )
    };
    let fails_with = |o: Output, message: &str| {
        assert!(
            !o.status.success() && text(&o).contains(message),
            "expected a failure saying {message:?}, got: {}",
            text(&o)
        );
    };

    // Task 0 of 2, run as Slurm would run it: a fresh shard.
    let first = sweep("2", "trials=4", Some(0));
    assert!(first.status.success(), "{}", text(&first));
    assert!(!text(&first).contains("resuming"));
    let summary = read(&dir.join("shard-0/summary.json"));
    assert!(summary.contains("\"trials\": 4"), "{summary}");
    // Run again (a requeued task): it resumes, to the same summary.
    let again = sweep("2", "trials=4", Some(0));
    assert!(
        again.status.success() && text(&again).contains("resuming"),
        "{}",
        text(&again)
    );
    assert_eq!(read(&dir.join("shard-0/summary.json")), summary);

    // The same folder for another sweep is refused, not resumed.
    fails_with(
        sweep("2", "trials=5", Some(0)),
        "was started with another config",
    );
    fails_with(sweep("4", "trials=4", Some(0)), "is not shard 0/4");
    fails_with(sweep("2", "trials=4", Some(2)), "is not a shard of 2");
    fails_with(sweep("2", "trials=4", None), "not an array task");
    fails_with(
        script("sweep.sbatch", &["nope.toml", "2", out], Some(0)),
        "no such file",
    );

    // submit.sh checks what it can before it needs sbatch.
    let submit = |args: &[&str]| script("submit.sh", args, None);
    fails_with(submit(&[config, "0", out]), "N must be a positive");
    fails_with(submit(&[config, "x", out]), "N must be a positive");
    fails_with(submit(&["nope.toml", "2", out]), "no such file");
    fails_with(
        submit(&[config, "2", out, "--array=0-7"]),
        "one task per shard",
    );
    fails_with(submit(&[config, "2"]), "usage");

    // merge.sbatch names the shard that is not there.
    fails_with(
        script("merge.sbatch", &["2", out], None),
        "shard-1 is missing",
    );
    let _ = std::fs::remove_dir_all(dir);
}
