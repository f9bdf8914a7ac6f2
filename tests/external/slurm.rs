//! A sweep on a real Slurm: a one-node cluster started on this machine (munged, slurmctld and
//! slurmd of Debian's `slurm-wlm` and `munge`, with a key and a slurm.conf in a temporary
//! folder, used through SLURM_CONF), a 2-agent x 2-seed sweep submitted with `--slurm`, one
//! running task requeued with `scontrol requeue` mid-run, another's batch shell sent a user's
//! SIGTERM, and every run's metrics compared with local runs of the same seeds; then a task of
//! `--time 00:05:00` that outlasts it, requeues itself at the limit and ends as a local run.
//!
//! It needs root and the two packages, which a developer's machine may lack. Where the cluster
//! cannot start, the test is reported as ignored with the reason (it never counts as passed);
//! with `PIXEL_PERFECT_REQUIRE_SLURM=1` (as `.ci/run` sets, having installed the packages)
//! that is a failure instead. The harness is libtest-mimic's, which can ignore at run time.

use std::fmt::Write as _;
use std::io::Read;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use crate::common::{assert_ok, episodes_done, metrics};
use libtest_mimic::{Completion, Trial};

const BIN: &str = env!("CARGO_BIN_EXE_pixel-perfect");
const EPISODES: usize = 60;

/// Two tiny agents: a run takes a few seconds, long enough to be requeued in the middle.
const EXPERIMENT: &str = r#"
description = "two tiny agents for the Slurm test"
[[agents]]
name = "a"
max_steps = 120
hidden_size = 8
episodes = 60
checkpoint_every = 2

[[agents]]
name = "b"
max_steps = 120
hidden_size = 8
episodes = 60
checkpoint_every = 2
baseline = "mean"
"#;

/// A one-node cluster of this machine, its daemons stopped (and its jobs cancelled) on drop.
struct Cluster {
    dir: tempfile::TempDir,
    conf: PathBuf,
    daemons: Vec<(&'static str, Child)>,
}

impl Cluster {
    /// Starts munged, slurmctld and slurmd; the error says why the cluster cannot run here.
    fn start() -> Result<Self, String> {
        let root = output_of(Command::new("id").arg("-u")).is_ok_and(|id| id == "0");
        if !root {
            return Err("the daemons must run as root, and this test does not".into());
        }
        let missing: Vec<&str> = [
            "munged",
            "slurmctld",
            "slurmd",
            "sbatch",
            "squeue",
            "scontrol",
            "sinfo",
            "scancel",
        ]
        .into_iter()
        .filter(|tool| which(tool).is_none())
        .collect();
        if !missing.is_empty() {
            return Err(format!(
                "{} not found: install Debian's slurm-wlm and munge (apt-get install -y \
                 slurm-wlm munge)",
                missing.join(", ")
            ));
        }
        let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
        let root = dir.path().to_path_buf();
        // munged refuses a socket in a folder that others cannot enter.
        set_mode(&root, 0o755)?;
        for sub in ["state", "spool"] {
            std::fs::create_dir(root.join(sub)).map_err(|e| e.to_string())?;
        }
        let key = root.join("munge.key");
        let mut bytes = vec![0u8; 1024];
        std::fs::File::open("/dev/urandom")
            .and_then(|mut f| f.read_exact(&mut bytes))
            .and_then(|()| std::fs::write(&key, &bytes))
            .map_err(|e| format!("could not write the munge key: {e}"))?;
        set_mode(&key, 0o400)?;
        let conf = root.join("slurm.conf");
        let mut cluster = Cluster {
            dir,
            conf: conf.clone(),
            daemons: Vec::new(),
        };
        let socket = root.join("munge.socket");
        cluster.spawn(
            "munged",
            Command::new(tool("munged")).arg("-F").args([
                format!("--key-file={}", key.display()),
                format!("--socket={}", socket.display()),
                format!("--pid-file={}", root.join("munged.pid").display()),
                format!("--log-file={}", root.join("munged.log").display()),
                format!("--seed-file={}", root.join("munged.seed").display()),
            ]),
        )?;
        cluster.wait("munged's socket", 20, || socket.exists())?;

        let host = output_of(Command::new("hostname").arg("-s"))
            .map_err(|e| format!("hostname -s: {e}"))?;
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let memory_mb = std::fs::read_to_string("/proc/meminfo")
            .ok()
            .and_then(|m| {
                let line = m.lines().find(|l| l.starts_with("MemTotal:"))?;
                line.split_whitespace().nth(1)?.parse::<u64>().ok()
            })
            .map_or(1024, |kb| kb / 1024);
        let (ctld_port, d_port) = (free_port()?, free_port()?);
        let r = root.display();
        let mut text = String::new();
        for line in [
            "ClusterName=pixelperfect".to_string(),
            format!("SlurmctldHost={host}(127.0.0.1)"),
            format!("SlurmctldPort={ctld_port}"),
            format!("SlurmdPort={d_port}"),
            "SlurmUser=root".into(),
            "SlurmdUser=root".into(),
            "AuthType=auth/munge".into(),
            "CredType=cred/munge".into(),
            format!("AuthInfo=socket={}", socket.display()),
            format!("StateSaveLocation={r}/state"),
            format!("SlurmdSpoolDir={r}/spool"),
            format!("SlurmctldPidFile={r}/slurmctld.pid"),
            format!("SlurmdPidFile={r}/slurmd.pid"),
            format!("SlurmctldLogFile={r}/slurmctld.log"),
            format!("SlurmdLogFile={r}/slurmd.log"),
            "ProctrackType=proctrack/linuxproc".into(),
            "TaskPlugin=task/none".into(),
            "JobAcctGatherType=jobacct_gather/none".into(),
            "AccountingStorageType=accounting_storage/none".into(),
            "SelectType=select/cons_tres".into(),
            "SelectTypeParameters=CR_CPU".into(),
            "MpiDefault=none".into(),
            "ReturnToService=2".into(),
            // The grace between a requeue's SIGTERM and its SIGKILL.
            "KillWait=30".into(),
            "MailProg=/bin/true".into(),
            format!(
                "NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} RealMemory={memory_mb} \
                 State=UNKNOWN"
            ),
            "PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP".into(),
        ] {
            writeln!(text, "{line}").unwrap();
        }
        std::fs::write(&conf, text).map_err(|e| e.to_string())?;
        let mut ctld = Command::new(tool("slurmctld"));
        ctld.args(["-D", "-i", "-f"]).arg(&conf);
        cluster.spawn("slurmctld", &mut ctld)?;
        let mut d = Command::new(tool("slurmd"));
        d.args(["-D", "-f"]).arg(&conf);
        cluster.spawn("slurmd", &mut d)?;
        let conf_path = conf.clone();
        cluster.wait("the node to be idle", 60, || {
            output_of(
                Command::new(tool("sinfo"))
                    .args(["-h", "-o", "%t"])
                    .env("SLURM_CONF", &conf_path),
            )
            .is_ok_and(|s| s.trim() == "idle")
        })?;
        Ok(cluster)
    }

    fn spawn(&mut self, name: &'static str, command: &mut Command) -> Result<(), String> {
        let log = std::fs::File::create(self.dir.path().join(format!("{name}.out")))
            .map_err(|e| e.to_string())?;
        let child = command
            .env("SLURM_CONF", &self.conf)
            .stdin(Stdio::null())
            .stdout(log.try_clone().map_err(|e| e.to_string())?)
            .stderr(log)
            .spawn()
            .map_err(|e| format!("could not start {name}: {e}"))?;
        self.daemons.push((name, child));
        Ok(())
    }

    /// Waits up to `seconds` for `ready`; the error has the daemons' logs.
    fn wait(
        &mut self,
        what: &str,
        seconds: u64,
        mut ready: impl FnMut() -> bool,
    ) -> Result<(), String> {
        let start = Instant::now();
        while !ready() {
            let exited = self
                .daemons
                .iter_mut()
                .find_map(|(name, child)| Some((*name, child.try_wait().ok()??)));
            if let Some((name, status)) = exited {
                return Err(format!(
                    "{name} exited ({status}) while waiting for {what}:\n{}",
                    self.logs()
                ));
            }
            if start.elapsed() > Duration::from_secs(seconds) {
                return Err(format!("timed out waiting for {what}:\n{}", self.logs()));
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        Ok(())
    }

    /// The end of every daemon's log.
    fn logs(&self) -> String {
        let mut text = String::new();
        for name in [
            "munged.out",
            "slurmctld.out",
            "slurmctld.log",
            "slurmd.out",
            "slurmd.log",
        ] {
            let log = std::fs::read_to_string(self.dir.path().join(name)).unwrap_or_default();
            let lines: Vec<&str> = log.lines().collect();
            let tail = lines[lines.len().saturating_sub(15)..].join("\n    ");
            let _ = writeln!(text, "  {name}:\n    {tail}");
        }
        text
    }

    /// A Slurm command of this cluster.
    fn command(&self, program: &str) -> Command {
        let mut c = Command::new(tool(program));
        c.env("SLURM_CONF", &self.conf).stdin(Stdio::null());
        c
    }

    fn output(&self, command: &mut Command) -> Result<String, String> {
        output_of(command.env("SLURM_CONF", &self.conf))
    }

    /// A requeued task waits (BeginTime, 2 minutes on Slurm 22.05) before it may start again:
    /// lets `task` (pending since `since`, which this sets) start once it has been pending
    /// 10 s, as a real cluster would a little later. Sooner, the node may still be ending its
    /// last run, and Slurm kills the new one ("Job credential revoked").
    fn start_soon(&self, task: &str, since: &mut Option<Instant>) {
        let since = since.get_or_insert_with(Instant::now);
        if since.elapsed() > Duration::from_secs(10) {
            let _ = self.output(self.command("scontrol").args([
                "update",
                &format!("jobid={task}"),
                "StartTime=now",
            ]));
        }
    }

    /// `JOB_TASK STATE REASON` of each task of `job` still queued or running.
    fn tasks(&self, job: &str) -> Vec<(usize, String, String)> {
        self.output(
            self.command("squeue")
                .args(["-h", "-r", "-j", job, "-o", "%K %T %r"]),
        )
        .unwrap_or_default()
        .lines()
        .filter_map(|l| {
            let mut w = l.split_whitespace();
            Some((
                w.next()?.parse().ok()?,
                w.next()?.to_string(),
                w.next().unwrap_or("").to_string(),
            ))
        })
        .collect()
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        // Cancel what is left so that no slurmstepd outlives the cluster, then stop the
        // daemons, newest first.
        let _ = self
            .command("scancel")
            .args(["--full", "-u", "root"])
            .output();
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(20)
            && self
                .output(self.command("squeue").arg("-h"))
                .is_ok_and(|s| !s.trim().is_empty())
        {
            std::thread::sleep(Duration::from_millis(200));
        }
        while let Some((_, mut child)) = self.daemons.pop() {
            let pid = nix::unistd::Pid::from_raw(child.id() as i32);
            let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM);
            let start = Instant::now();
            while matches!(child.try_wait(), Ok(None)) && start.elapsed() < Duration::from_secs(10)
            {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

fn which(tool: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .chain(["/usr/sbin".into(), "/sbin".into()])
        .map(|d| d.join(tool))
        .find(|p| p.is_file())
}

/// `name`'s path (the daemons are in /usr/sbin, which PATH may lack), else `name`.
fn tool(name: &str) -> PathBuf {
    which(name).unwrap_or_else(|| name.into())
}

fn set_mode(path: &Path, mode: u32) -> Result<(), String> {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode))
        .map_err(|e| format!("chmod {}: {e}", path.display()))
}

fn free_port() -> Result<u16, String> {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .map_err(|e| format!("no free port: {e}"))
}

fn output_of(command: &mut Command) -> Result<String, String> {
    let out = command.output().map_err(|e| e.to_string())?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
    } else {
        Err(format!(
            "{}{}",
            String::from_utf8_lossy(&out.stderr),
            String::from_utf8_lossy(&out.stdout)
        ))
    }
}

fn pixel_perfect(dir: &Path, conf: &Path, args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .current_dir(dir)
        .env("SLURM_CONF", conf)
        .env_remove("RUST_BACKTRACE")
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

/// Runs its closure when dropped during a panic: the logs of a failed test.
struct OnFailure<F: FnMut()>(F);

impl<F: FnMut()> Drop for OnFailure<F> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            (self.0)();
        }
    }
}

/// Every run's train.log under `sweep` and the daemons' logs: what a failed check shows.
fn explain(sweep: &Path, cluster: &Cluster) -> String {
    let mut text = String::new();
    for run in ["a/seed-0", "a/seed-1", "b/seed-0", "b/seed-1"] {
        let log = std::fs::read_to_string(sweep.join(run).join("train.log")).unwrap_or_default();
        let _ = writeln!(text, "--- {run}/train.log:\n{log}");
    }
    text + &cluster.logs()
}

/// Polls `ready` every 100 ms for up to `seconds`.
fn wait_until(what: &str, seconds: u64, cluster: &Cluster, mut ready: impl FnMut() -> bool) {
    let start = Instant::now();
    while !ready() {
        assert!(
            start.elapsed() < Duration::from_secs(seconds),
            "timed out waiting for {what}\n{}",
            cluster.logs()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

const TEST: &str =
    "slurm::a_slurm_sweep_survives_a_requeue_and_a_time_limit_and_ends_as_local_runs_do";

/// The real-cluster test, in the long tier (`-- --ignored`): it starts a cluster of its own.
pub fn trial() -> Trial {
    Trial::ignorable_test(TEST, || match Cluster::start() {
        Ok(cluster) => {
            a_slurm_sweep(cluster);
            Ok(Completion::Completed)
        }
        Err(why) => crate::missing(
            "PIXEL_PERFECT_REQUIRE_SLURM",
            format!("Slurm cannot start here: {why}"),
        ),
    })
    .with_ignored_flag(true)
}

/// The sweep on `cluster`; panics (a failure, with the runs' and daemons' logs) when a check
/// does not hold.
fn a_slurm_sweep(cluster: Cluster) {
    let conf = cluster.conf.clone();
    let work = tempfile::tempdir().unwrap();
    let dir = work.path();
    std::fs::write(dir.join("tiny.toml"), EXPERIMENT).unwrap();
    let _explain = OnFailure(|| eprintln!("{}", explain(&dir.join("sweep"), &cluster)));
    // The sweep submitted with --slurm and `extra`.
    let submit = |extra: &[&str]| {
        let mut args = vec![
            "sweep",
            "tiny.toml",
            "--seeds",
            "0-1",
            "--out",
            "sweep",
            "--slurm",
        ];
        args.extend(extra);
        pixel_perfect(dir, &conf, &args)
    };
    let submitted = submit(&["--time", "00:10:00"]);
    let stderr = String::from_utf8_lossy(&submitted.stderr);
    assert!(submitted.status.success(), "{stderr}");
    let job = String::from_utf8_lossy(&submitted.stdout)
        .trim()
        .to_string();
    assert!(
        job.chars().all(|c| c.is_ascii_digit()) && !job.is_empty(),
        "job id {job:?}: {stderr}"
    );
    let sweep = dir.join("sweep");
    let script = std::fs::read_to_string(sweep.join("sweep.sbatch")).unwrap();
    assert!(script.contains("#SBATCH --array=0-3"), "{script}");
    // Submitted again while its tasks are queued or running: refused, nothing submitted.
    let twice = submit(&["--resume"]);
    let stderr = String::from_utf8_lossy(&twice.stderr);
    assert!(!twice.status.success(), "{stderr}");
    assert!(
        stderr.contains("Slurm still has a task for a/seed-0 (")
            && stderr.contains("train them twice"),
        "{stderr}"
    );
    assert_eq!(
        std::fs::read_to_string(sweep.join("sweep.sbatch")).unwrap(),
        script
    );
    let run_dir = |i: usize| {
        let (agent, seed) = [("a", 0), ("a", 1), ("b", 0), ("b", 1)][i];
        sweep.join(agent).join(format!("seed-{seed}"))
    };

    // A running task part way through its episodes, other than `not`.
    let part_way = |not: Option<usize>| -> Option<usize> {
        cluster
            .tasks(&job)
            .into_iter()
            .find_map(|(task, state, _)| {
                let done = episodes_done(&run_dir(task));
                (state == "RUNNING" && Some(task) != not && (6..EPISODES - 20).contains(&done))
                    .then_some(task)
            })
    };
    let scontrol = |args: &[&str]| cluster.output(cluster.command("scontrol").args(args));

    // Preemption: one running task requeued (Slurm sends SIGTERM to its processes).
    let mut requeued = None;
    wait_until("a task part way through", 180, &cluster, || {
        requeued = part_way(None).filter(|t| scontrol(&["requeue", &format!("{job}_{t}")]).is_ok());
        requeued.is_some()
    });
    let requeued = requeued.unwrap();
    // A user's SIGTERM to another running task's batch shell alone (`--signal=B:TERM@...`
    // sends the time limit's the same way): only `exec` in the script lets it reach the
    // training process, which stops and, long before the limit, does not requeue itself.
    let mut signalled = None;
    let mut pending_since = None;
    wait_until("the requeued task to start again", 180, &cluster, || {
        if signalled.is_none() {
            signalled = part_way(Some(requeued));
            if let Some(task) = signalled {
                let sent = cluster.output(cluster.command("scancel").args([
                    "-v",
                    "--batch",
                    "--signal=TERM",
                    &format!("{job}_{task}"),
                ]));
                // Slurm 22.05's scancel may exit 1, saying nothing, when the task ends on the
                // signal before it answers: the step has worked when the run's log says so.
                let log = run_dir(task).join("train.log");
                let start = Instant::now();
                while !std::fs::read_to_string(&log).is_ok_and(|l| l.contains("SIGTERM: stopping"))
                {
                    assert!(
                        start.elapsed() < Duration::from_secs(60),
                        "scancel --batch --signal=TERM {job}_{task} did not reach the run \
                         ({sent:?})\n{}",
                        std::fs::read_to_string(&log).unwrap_or_default()
                    );
                    std::thread::sleep(Duration::from_millis(100));
                }
            }
        }
        let tasks = cluster.tasks(&job);
        let restarted = match tasks.iter().find(|(t, _, _)| *t == requeued) {
            Some((_, state, _)) if state == "PENDING" => {
                cluster.start_soon(&format!("{job}_{requeued}"), &mut pending_since);
                false
            }
            Some((_, state, _)) if state == "COMPLETING" => false,
            _ => std::fs::read_to_string(run_dir(requeued).join("train.log"))
                .is_ok_and(|l| l.contains("(restart 1)")),
        };
        restarted && signalled.is_some()
    });
    let signalled = signalled.unwrap();
    wait_until("every task to end", 300, &cluster, || {
        cluster.tasks(&job).is_empty()
    });

    let run = run_dir(requeued);
    let log = std::fs::read_to_string(run.join("train.log")).unwrap();
    let attempts: Vec<&str> = log.split("\n== ").collect();
    assert_eq!(attempts.len(), 2, "one start and one restart:\n{log}");
    assert!(
        attempts[0].contains("SIGTERM: stopping") && attempts[0].contains("checkpoint written"),
        "the requeue's SIGTERM reached the training process, which wrote its checkpoint:\n{log}"
    );
    assert!(attempts[1].contains("done: 60 episodes"), "{log}");
    let slurm_out = std::fs::read_to_string(sweep.join(format!("slurm/{job}_{requeued}.out")))
        .unwrap_or_default();
    assert!(slurm_out.contains("REQUEUE"), "{slurm_out}");

    let run = run_dir(signalled);
    let log = std::fs::read_to_string(run.join("train.log")).unwrap();
    assert!(
        log.contains("SIGTERM: stopping") && log.contains("checkpoint written"),
        "the batch shell's SIGTERM reached the training process:\n{log}"
    );
    assert!(
        log.contains("not its time limit's") && log.contains("does not requeue it"),
        "a user's SIGTERM, long before the time limit, does not requeue the task:\n{log}"
    );
    let stopped_at = episodes_done(&run);
    assert!(
        stopped_at < EPISODES,
        "task {signalled} did not stop:\n{log}"
    );
    let status = pixel_perfect(dir, &conf, &["status", "sweep"]);
    let table = String::from_utf8_lossy(&status.stdout).into_owned();
    assert!(status.status.success(), "{table}");
    assert_eq!(
        table.lines().filter(|l| l.contains(" done ")).count(),
        3,
        "{table}"
    );
    assert!(
        table
            .lines()
            .any(|l| l.contains(&format!("{stopped_at}/60")) && l.contains(" stopped ")),
        "{table}"
    );

    // Resubmitted, the sweep's array has only the unfinished run.
    let again = submit(&["--resume"]);
    assert_ok(&again);
    let second = String::from_utf8_lossy(&again.stdout).trim().to_string();
    let script = std::fs::read_to_string(sweep.join("sweep.sbatch")).unwrap();
    assert!(
        script.contains(&format!("#SBATCH --array={signalled}\n")),
        "{script}"
    );
    wait_until("the resubmitted task to end", 300, &cluster, || {
        cluster.tasks(&second).is_empty()
    });

    let status = pixel_perfect(dir, &conf, &["status", "sweep"]);
    let table = String::from_utf8_lossy(&status.stdout);
    assert!(status.status.success(), "{table}");
    assert!(
        table.contains(&format!("Slurm job(s) {job}, {second}")),
        "{table}"
    );
    assert_eq!(
        table
            .lines()
            .filter(|l| l.contains("60/60") && l.contains(" done "))
            .count(),
        4,
        "{table}"
    );
    assert!(table.contains(&format!("{second}_{signalled}")), "{table}");
    eprintln!("{table}");

    for i in 0..4 {
        let (agent, seed) = [("a", "0"), ("a", "1"), ("b", "0"), ("b", "1")][i];
        let alone = dir.join("alone").join(agent).join(seed);
        let local = pixel_perfect(
            dir,
            &conf,
            &[
                "train",
                "--from",
                "tiny.toml",
                "--agent",
                agent,
                "--seed",
                seed,
                "--out",
                alone.to_str().unwrap(),
            ],
        );
        assert_ok(&local);
        assert_eq!(episodes_done(&run_dir(i)), EPISODES, "{agent} seed {seed}");
        assert_eq!(metrics(&run_dir(i)), metrics(&alone), "{agent} seed {seed}");
    }
    a_task_at_its_time_limit_requeues_itself(&cluster, dir);
}

/// The real time limit: a task of `--time 00:05:00` whose run needs about 480 s (sized by a
/// 20-second probe of the same agent here: a first attempt trains at most about 210 s, and a
/// machine whose load changes may run it twice as fast as the probe did) gets the
/// limit's SIGTERM 120 s before it, writes its checkpoint, requeues itself, comes back as
/// often as it takes (about 3 minutes each time) and ends with the metrics of a local run.
fn a_task_at_its_time_limit_requeues_itself(cluster: &Cluster, dir: &Path) {
    let conf = cluster.conf.clone();
    let write = |episodes: u64| {
        let agent = EXPERIMENT
            .split("[[agents]]")
            .nth(1)
            .unwrap()
            .replace("episodes = 60", &format!("episodes = {episodes}"))
            .replace("checkpoint_every = 2", "checkpoint_every = 50");
        std::fs::write(
            dir.join("limited.toml"),
            format!(
                "description = \"one tiny agent that outlasts its time limit\"\n[[agents]]{agent}"
            ),
        )
        .unwrap();
    };
    // The probe: the same agent for 20 s of training, at the speed it will train at.
    write(1_000_000);
    let probe = pixel_perfect(
        dir,
        &conf,
        &[
            "train",
            "--from",
            "limited.toml",
            "--seed",
            "7",
            "--out",
            "probe",
            "--max-minutes",
            "0.34",
        ],
    );
    assert_ok(&probe);
    let rows = pixel_perfect::metrics::read_metrics(&dir.join("probe/metrics.csv")).unwrap();
    let episodes_per_s = rows.len() as f64 / rows.last().unwrap().wall_clock_s;
    let episodes = ((episodes_per_s * 480.0) as u64).max(500);
    write(episodes);
    let submitted = pixel_perfect(
        dir,
        &conf,
        &[
            "sweep",
            "limited.toml",
            "--seeds",
            "7",
            "--out",
            "limited",
            "--slurm",
            "--time",
            "00:05:00",
        ],
    );
    assert_ok(&submitted);
    let job = String::from_utf8_lossy(&submitted.stdout)
        .trim()
        .to_string();
    // The same run here, meanwhile, on the other core.
    let alone = Command::new(BIN)
        .args([
            "train",
            "--from",
            "limited.toml",
            "--seed",
            "7",
            "--out",
            "limited-alone",
        ])
        .current_dir(dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let run = dir.join("limited/a/seed-7");
    let _explain = OnFailure(|| {
        let log = std::fs::read_to_string(run.join("train.log")).unwrap_or_default();
        eprintln!("--- limited/a/seed-7/train.log:\n{log}\n{}", cluster.logs());
    });
    let start = Instant::now();
    let mut pending_since = None;
    wait_until("the time-limited task to end", 1500, cluster, || {
        let tasks = cluster.tasks(&job);
        match tasks.first() {
            Some((task, state, _)) if state == "PENDING" => {
                cluster.start_soon(&format!("{job}_{task}"), &mut pending_since)
            }
            _ => pending_since = None,
        }
        tasks.is_empty()
    });
    let log = std::fs::read_to_string(run.join("train.log")).unwrap();
    let attempts: Vec<&str> = log.split("\n== ").collect();
    assert!(attempts.len() >= 2, "the task came back:\n{log}");
    for attempt in &attempts[..attempts.len() - 1] {
        assert!(
            attempt.contains("SIGTERM: stopping")
                && attempt.contains("s left of its time limit: requeued"),
            "each attempt but the last ended at the time limit and requeued itself:\n{log}"
        );
    }
    assert!(
        attempts
            .last()
            .unwrap()
            .contains(&format!("done: {episodes} episodes")),
        "{log}"
    );
    let alone_status = alone.wait_with_output().unwrap();
    assert_ok(&alone_status);
    assert_eq!(episodes_done(&run), episodes as usize);
    assert_eq!(metrics(&run), metrics(&dir.join("limited-alone")));
    let status = pixel_perfect(dir, &conf, &["status", "limited"]);
    let table = String::from_utf8_lossy(&status.stdout);
    assert!(
        table.contains(&format!("{episodes}/{episodes}")) && table.contains(" done "),
        "{table}"
    );
    eprintln!(
        "the time-limited task: {} attempts, {episodes} episodes, {:.0} s",
        attempts.len(),
        start.elapsed().as_secs_f64()
    );
}
