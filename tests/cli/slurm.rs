//! A real one-node Slurm cluster on this machine (Debian's `slurm-wlm` and `munge`, which
//! `.ci/run` installs): munged, slurmctld and slurmd started as root from a slurm.conf written
//! into a temporary folder with the node's real CPUs and memory (`slurmd -C`). It runs the
//! README's array job (20 slices of 10 views: 200 views at an 8×8 film) and `separate` as a job
//! depending on the array, and checks the result equals a single-process render + separate bit
//! for bit. Skips, saying why, where Slurm is not installed or cannot be started (not root).
//! Every daemon is a child of the test and is killed when it ends, whatever happens.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use scene2nerf::cubes::CubeReader;
use serde_json::Value;

use crate::util::{fixture, run_ok, scene2nerf};

/// The daemons, killed (by their own pid) and reaped on drop.
struct Cluster {
    daemons: Vec<Child>,
    conf: PathBuf,
    dir: PathBuf,
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = Command::new("scancel").env("SLURM_CONF", &self.conf).arg("--full").arg("--user=root").status();
        for child in self.daemons.iter_mut().rev() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

impl Cluster {
    fn command(&self, program: &str) -> Command {
        let mut cmd = Command::new(program);
        cmd.env("SLURM_CONF", &self.conf).current_dir(&self.dir);
        cmd
    }

    /// The daemons' logs, for a failure message.
    fn logs(&self) -> String {
        ["slurmctld.log", "slurmd.log", "munged.log"]
            .iter()
            .map(|f| {
                let text = fs::read_to_string(self.dir.join("log").join(f)).unwrap_or_default();
                let tail: Vec<&str> = text.lines().rev().take(15).collect();
                format!("--- {f}\n{}", tail.into_iter().rev().collect::<Vec<_>>().join("\n"))
            })
            .collect::<Vec<_>>()
            .join("\n")
    }
}

fn which(program: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .chain([PathBuf::from("/usr/sbin"), PathBuf::from("/sbin")])
        .map(|d| d.join(program))
        .find(|p| p.is_file())
}

/// Two free TCP ports on loopback for slurmctld and slurmd.
fn free_ports() -> (u16, u16) {
    let a = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let b = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    (a.local_addr().unwrap().port(), b.local_addr().unwrap().port())
}

/// Starts the cluster in `dir`, or says why it cannot.
fn start(dir: &Path) -> Result<Cluster, String> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Err("the daemons must run as root".into());
    }
    let mut missing = Vec::new();
    for program in ["munged", "slurmctld", "slurmd", "sbatch", "squeue", "sinfo", "scancel"] {
        if which(program).is_none() {
            missing.push(program);
        }
    }
    if !missing.is_empty() {
        return Err(format!("{} not found (apt-get install slurm-wlm munge)", missing.join(", ")));
    }
    for sub in ["state", "spool", "log"] {
        fs::create_dir_all(dir.join(sub)).unwrap();
    }
    let key = dir.join("munge.key");
    let bytes: Vec<u8> =
        (0..1024u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8 ^ std::process::id() as u8).collect();
    fs::write(&key, bytes).unwrap();
    use std::os::unix::fs::PermissionsExt;
    fs::set_permissions(&key, fs::Permissions::from_mode(0o600)).unwrap();
    let socket = dir.join("munge.sock");
    let node = Command::new(which("slurmd").unwrap()).arg("-C").output().map_err(|e| format!("slurmd -C: {e}"))?;
    let node = String::from_utf8_lossy(&node.stdout).lines().next().unwrap_or_default().to_string();
    if !node.starts_with("NodeName=") {
        return Err(format!("slurmd -C printed no node line: {node:?}"));
    }
    let host = node.split_whitespace().next().unwrap().trim_start_matches("NodeName=").to_string();
    let (ctld_port, slurmd_port) = free_ports();
    let d = dir.display();
    let conf_text = format!(
        "ClusterName=s2ntest\nSlurmctldHost={host}(127.0.0.1)\nSlurmctldPort={ctld_port}\nSlurmdPort={slurmd_port}\n\
         SlurmUser=root\nSlurmdUser=root\nAuthType=auth/munge\nAuthInfo=socket={d}/munge.sock\nCredType=cred/munge\n\
         StateSaveLocation={d}/state\nSlurmdSpoolDir={d}/spool\nSlurmctldPidFile={d}/slurmctld.pid\n\
         SlurmdPidFile={d}/slurmd.pid\nSlurmctldLogFile={d}/log/slurmctld.log\nSlurmdLogFile={d}/log/slurmd.log\n\
         ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\nSwitchType=switch/none\nMpiDefault=none\n\
         SelectType=select/cons_tres\nSelectTypeParameters=CR_CPU\nSchedulerType=sched/backfill\nReturnToService=2\n\
         AccountingStorageType=accounting_storage/none\nJobCompType=jobcomp/none\n\
         JobAcctGatherType=jobacct_gather/none\n\
         {node} NodeAddr=127.0.0.1 State=UNKNOWN\nPartitionName=main Nodes=ALL Default=YES MaxTime=INFINITE State=UP\n"
    );
    let conf = dir.join("slurm.conf");
    fs::write(&conf, conf_text).unwrap();
    let mut cluster = Cluster { daemons: Vec::new(), conf: conf.clone(), dir: dir.to_path_buf() };
    let spawn = |cmd: &mut Command| cmd.stdout(Stdio::null()).stderr(Stdio::null()).spawn();
    let munged = spawn(
        Command::new(which("munged").unwrap())
            .args(["-F", "--force"])
            .arg(format!("--key-file={}", key.display()))
            .arg(format!("--socket={}", socket.display()))
            .arg(format!("--pid-file={d}/munged.pid"))
            .arg(format!("--log-file={d}/log/munged.log"))
            .arg(format!("--seed-file={d}/munge.seed")),
    )
    .map_err(|e| format!("munged: {e}"))?;
    cluster.daemons.push(munged);
    let deadline = Instant::now() + Duration::from_secs(10);
    while !socket.exists() {
        if Instant::now() > deadline {
            return Err(format!("munged did not create its socket\n{}", cluster.logs()));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let ctld = spawn(cluster.command("slurmctld").args(["-D", "-i", "-f"]).arg(&conf))
        .map_err(|e| format!("slurmctld: {e}"))?;
    cluster.daemons.push(ctld);
    let slurmd = spawn(cluster.command("slurmd").args(["-D", "-f"]).arg(&conf)).map_err(|e| format!("slurmd: {e}"))?;
    cluster.daemons.push(slurmd);
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let state = cluster.command("sinfo").args(["-h", "-o", "%t"]).output().ok();
        let state = state.map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string()).unwrap_or_default();
        if state == "idle" {
            return Ok(cluster);
        }
        if Instant::now() > deadline {
            return Err(format!("the node did not become idle (sinfo: {state:?})\n{}", cluster.logs()));
        }
        std::thread::sleep(Duration::from_millis(250));
    }
}

/// Submits `script` with sbatch and returns the job id.
fn sbatch(cluster: &Cluster, args: &[&str]) -> String {
    let out = cluster.command("sbatch").arg("--parsable").args(args).output().unwrap();
    assert!(out.status.success(), "sbatch {args:?}: {}\n{}", String::from_utf8_lossy(&out.stderr), cluster.logs());
    String::from_utf8_lossy(&out.stdout).trim().split(';').next().unwrap().to_string()
}

/// Waits until the queue is empty, at most `limit`.
fn wait_for_queue(cluster: &Cluster, limit: Duration) {
    let deadline = Instant::now() + limit;
    loop {
        let out = cluster.command("squeue").args(["-h", "-o", "%i %T %r"]).output().unwrap();
        let queue = String::from_utf8_lossy(&out.stdout).trim().to_string();
        if queue.is_empty() {
            return;
        }
        assert!(Instant::now() < deadline, "jobs still queued after {limit:?}:\n{queue}\n{}", cluster.logs());
        std::thread::sleep(Duration::from_millis(500));
    }
}

fn bits(path: &Path) -> Vec<u32> {
    let cube = CubeReader::open(path, "view").unwrap().read_all().unwrap();
    cube.data.iter().map(|v| v.to_bits()).collect()
}

#[test]
fn an_array_job_on_a_real_slurm_cluster_matches_one_process_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let cluster = match start(&tmp.path().join("slurm")) {
        Ok(c) => c,
        Err(why) => {
            eprintln!("SKIPPED: no Slurm cluster: {why}");
            return;
        }
    };
    let work = tmp.path().join("work");
    fs::create_dir_all(&work).unwrap();
    // The corner fixture with the meshes it references.
    for entry in fs::read_dir(fixture("mitsuba/corner")).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        if name.ends_with(".obj") || name == "corner.xml" {
            fs::copy(&path, work.join(if name == "corner.xml" { "scene.xml".into() } else { name })).unwrap();
        }
    }
    // 200 cameras on an arc facing the open side of the corner, at an 8×8 film.
    run_ok(scene2nerf(&work).args(["sweep", "--fit", "scene.xml", "--count", "200", "--pattern", "arc"]).args([
        "--start-angle",
        "-80",
        "--end-angle",
        "-10",
        "--elevation",
        "25",
        "--width",
        "8",
        "--height",
        "8",
        "--to",
        "blender",
        "-o",
        "cams.json",
    ]));
    // The README's array job, word for word but for the sample count and progress bar.
    let render =
        "scene2nerf render scene.xml --poses cams.json -o out --spp 8 --no-progress --no-error-vs-time \\\n    \
                  --views $((SLURM_ARRAY_TASK_ID*10))..$((SLURM_ARRAY_TASK_ID*10+10))";
    fs::write(work.join("render.sh"), format!("#!/bin/bash\n#SBATCH --array=0-19\n{render}\n")).unwrap();
    let bin_dir = Path::new(env!("CARGO_BIN_EXE_scene2nerf")).parent().unwrap().to_path_buf();
    let path = format!("--export=ALL,PATH={}:/usr/bin:/bin", bin_dir.display());
    let work_arg = format!("--chdir={}", work.display());
    let logs = format!("--output={}/job_%A_%a.log", work.display());
    let started = Instant::now();
    let array = sbatch(&cluster, &[&path, &work_arg, &logs, "render.sh"]);
    let dependency = format!("--dependency=afterok:{array}");
    sbatch(&cluster, &[&path, &work_arg, &logs, &dependency, "--wrap", "scene2nerf separate out -o split"]);
    wait_for_queue(&cluster, Duration::from_secs(240));
    eprintln!("slurm: 20 render slices and separate took {:.1} s", started.elapsed().as_secs_f64());
    let report = work.join("split/separation.json");
    let job_logs: String = fs::read_dir(&work)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with("job_"))
        .map(|e| fs::read_to_string(e.path()).unwrap_or_default())
        .collect();
    assert!(report.is_file(), "separate did not run after the array:\n{job_logs}\n{}", cluster.logs());
    drop(cluster);

    // The same work in one process.
    run_ok(
        scene2nerf(&work)
            .args(["render", "scene.xml", "--poses", "cams.json", "-o", "one", "--spp", "8"])
            .args(["--no-progress", "--no-error-vs-time"]),
    );
    run_ok(scene2nerf(&work).args(["separate", "one", "-o", "one_split"]));
    let json = |p: PathBuf| -> Value { serde_json::from_str(&fs::read_to_string(p).unwrap()).unwrap() };
    let (a, b) = (json(work.join("out/render.json")), json(work.join("one/render.json")));
    assert_eq!(a["views_complete"], 200);
    assert_eq!(a["views_complete"], b["views_complete"]);
    for view in 0..200 {
        let name = format!("view_{view:04}");
        assert_eq!(
            bits(&work.join("out").join(&name).join("transient.cube")),
            bits(&work.join("one").join(&name).join("transient.cube")),
            "{name}: cube"
        );
        for f in ["direct.exr", "indirect.exr"] {
            let (x, y) = (work.join("split").join(&name).join(f), work.join("one_split").join(&name).join(f));
            assert_eq!(fs::read(&x).unwrap(), fs::read(&y).unwrap(), "{name}: {f}");
        }
    }
    let (s, t) = (json(report), json(work.join("one_split/separation.json")));
    assert_eq!(s["mean"]["direct_psnr"], t["mean"]["direct_psnr"]);
    assert_eq!(s["mean"]["indirect_psnr"], t["mean"]["indirect_psnr"]);
}
