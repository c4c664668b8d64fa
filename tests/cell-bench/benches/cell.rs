//! The cell benchmark: `cargo bench -p vservo-cell-bench [-- --seconds N] [-- --realtime]`.
//!
//! Brings up the simulated cell from the release binaries (`cargo build --release --bins`
//! first), starts PBVS, retargets between the start pose and the goal every few seconds so
//! the arm keeps moving, and records every frame's stamps from the bench's own subscriptions
//! (one more subscriber per stream). Prints the tables and writes them to
//! `target/cell-bench/cell-bench.md`. docs/benchmarks.md explains the figures.
//!
//! Options (or environment): `--seconds N` (`VSERVO_BENCH_SECONDS`, default 60),
//! `--realtime` (`VSERVO_BENCH_REALTIME=1`: a second run with SCHED_FIFO priorities, compared
//! with the first), `--cell-realtime` (SCHED_FIFO for the simulated cell alone),
//! `--machine-only` (only the CPU probes, nothing of the cell: the machine's own stalls),
//! `--retarget-every S` (default 4).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use vservo_cell_bench::cell_config::{self, Overrides};
use vservo_cell_bench::cpu::{self, CpuError, CpuTicks};
use vservo_cell_bench::record::{PROBE_LATE_NS, Recorder};
use vservo_cell_bench::report::{self, ProcessCpu, RunReport};
use vservo_launcher::{LaunchError, LauncherConfig, Plan, StopFlag, UpOptions, start};
use vservo_messages::iceoryx2::prelude::{IceoryxSend, ZeroCopySend};
use vservo_messages::{
    ControllerState, GoalKind, JointsCommand, JointsRequest, LawCode, MessageError,
    OperatorCommand, OperatorRequest, OperatorResponse, Services, Stream, drain, monotonic_now_ns,
    open_node,
};

/// The processes `vservo up --sim` starts (config/vservo.toml).
const BINARIES: [&str; 5] = [
    "vservo-sim-cell",
    "vservo-joints",
    "vservo-sim-camera",
    "vservo-tracker",
    "vservo-controller",
];
const BUILD_COMMAND: &str = "cargo build --release --bins";
/// The start pose and the goal of the seed scenario (cm, rad).
const START_POSE: [f64; 6] = [0.0, 0.0, 30.0, 0.0, 0.0, 0.0];
const GOAL_POSE: [f64; 6] = [0.5, -0.5, 35.0, -0.3, 0.3, 0.0];
const PERIOD_NS: u64 = 10_000_000;
/// After the window, how long the bench keeps reading so the window's last set points can be
/// seen applied.
const GRACE: Duration = Duration::from_millis(300);
/// SCHED_FIFO priorities of the real-time configuration: the cell PC's, each process's
/// `realtime_priority` of vservo.toml.
fn realtime_priorities() -> Result<Vec<(String, u32)>, BenchError> {
    let launcher = LauncherConfig::load(&workspace_root().join("config/vservo.toml"))?;
    Ok(launcher
        .processes
        .iter()
        .filter_map(|p| Some((p.name.clone(), u32::from(p.realtime_priority?))))
        .collect())
}

#[derive(Debug, thiserror::Error)]
enum BenchError {
    #[error("{0}")]
    Usage(String),
    #[error("release binaries missing in {dir:?}: {missing}; build them first: {BUILD_COMMAND}")]
    BinariesMissing { dir: PathBuf, missing: String },
    #[error(transparent)]
    Config(#[from] vservo_runtime::ConfigFileError),
    #[error(transparent)]
    Launch(#[from] LaunchError),
    #[error(transparent)]
    Messages(#[from] MessageError),
    #[error(transparent)]
    Cpu(#[from] CpuError),
    #[error("the controller refused `{command}`: {reason}")]
    Refused {
        command: &'static str,
        reason: String,
    },
    #[error("no set point within {0:?} of `start`: the loop did not close")]
    NoSetpoint(Duration),
    #[error(
        "a process of the cell died or was restarted during the run (see the processes' log lines above)"
    )]
    StackEnded,
    #[error("cannot write {path:?}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("the operator thread panicked")]
    OperatorPanicked,
    #[error("a probe thread panicked")]
    ProbePanicked,
}

#[derive(Debug, Clone)]
struct Options {
    seconds: f64,
    realtime: bool,
    /// SCHED_FIFO for the simulated cell alone (its drives stand in for amplifiers, which
    /// have CPUs of their own), in every run.
    cell_realtime: bool,
    /// Only the probes, with nothing of the cell running: how often the machine stalls.
    machine_only: bool,
    retarget_every: Duration,
}

fn parse_options() -> Result<Options, BenchError> {
    let positive = |what: &str, text: &str| {
        text.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v > 0.0)
            .ok_or_else(|| BenchError::Usage(format!("{what} must be seconds > 0, got {text:?}")))
    };
    let mut options = Options {
        seconds: 60.0,
        realtime: std::env::var("VSERVO_BENCH_REALTIME").is_ok_and(|v| v == "1"),
        cell_realtime: std::env::var("VSERVO_BENCH_CELL_REALTIME").is_ok_and(|v| v == "1"),
        machine_only: false,
        retarget_every: Duration::from_secs(4),
    };
    if let Ok(text) = std::env::var("VSERVO_BENCH_SECONDS") {
        options.seconds = positive("VSERVO_BENCH_SECONDS", &text)?;
    }
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = |name: &str| {
            args.next()
                .ok_or_else(|| BenchError::Usage(format!("{name} needs a value")))
        };
        match arg.as_str() {
            // cargo bench passes --bench to every bench target.
            "--bench" => {}
            "--seconds" => options.seconds = positive("--seconds", &value("--seconds")?)?,
            "--retarget-every" => {
                let every = positive("--retarget-every", &value("--retarget-every")?)?;
                options.retarget_every = Duration::from_secs_f64(every);
            }
            "--realtime" => options.realtime = true,
            "--cell-realtime" => options.cell_realtime = true,
            "--machine-only" => options.machine_only = true,
            other => {
                return Err(BenchError::Usage(format!(
                    "unknown argument {other:?} (options: --seconds N, --realtime, \
                     --cell-realtime, --machine-only, --retarget-every S)"
                )));
            }
        }
    }
    Ok(options)
}

/// `target/release` (this bench runs from `target/release/deps`).
fn release_dir() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent()?.parent().map(Path::to_owned))
        .unwrap_or_else(|| workspace_root().join("target/release"))
}

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn check_binaries(dir: &Path) -> Result<(), BenchError> {
    let missing: Vec<&str> = BINARIES
        .into_iter()
        .filter(|name| !dir.join(name).is_file())
        .collect();
    if missing.is_empty() {
        Ok(())
    } else {
        Err(BenchError::BinariesMissing {
            dir: dir.to_owned(),
            missing: missing.join(", "),
        })
    }
}

fn request(command: OperatorCommand) -> OperatorRequest {
    OperatorRequest {
        command: command as u32,
        ..OperatorRequest::default()
    }
}

fn state_text(response: &OperatorResponse) -> String {
    let state = ControllerState::from_code(response.status.state).map_or_else(
        || format!("state {}", response.status.state),
        |s| format!("{s:?}"),
    );
    match response.status.last_reason.as_str() {
        "" => state,
        reason => format!("{state} ({reason})"),
    }
}

/// What the operator thread did.
#[derive(Debug, Default)]
struct OperatorLog {
    accepted: u32,
    refused: u32,
    final_state: String,
}

/// A probe's late wake-ups (slept at, woke at; ns) and whether it ran SCHED_FIFO.
type ProbeRun = (Vec<(u64, u64)>, bool);

/// One thread per CPU, pinned to it, sleeping 1 ms at a time until `done`: the intervals in
/// which it woke more than [`PROBE_LATE_NS`] late. When every probe is late at once, the
/// whole VM stood still (docs/benchmarks.md). Each runs SCHED_FIFO 99 where permitted, so
/// that only its CPU not running can make it late; the flag says whether it did.
/// A member of the cell's user-space bus `bus` that notes when each SYNC arrives, until
/// `done` (nothing without such a bus).
fn spawn_sync_watch(bus: &str, done: &Arc<AtomicBool>) -> std::thread::JoinHandle<Vec<u64>> {
    let (bus, done) = (bus.to_owned(), Arc::clone(done));
    std::thread::spawn(move || {
        let sync = vservo_can::CanId::standard(0x080).expect("a standard id");
        let began = Instant::now();
        let mut member = loop {
            match vservo_can::ShmBusMember::open(&bus) {
                Ok(member) => break member,
                Err(_)
                    if began.elapsed() < Duration::from_secs(10)
                        && !done.load(Ordering::Relaxed) =>
                {
                    std::thread::sleep(Duration::from_millis(20));
                }
                Err(error) => {
                    eprintln!("cell-bench: no SYNC watch on bus {bus:?}: {error}");
                    return Vec::new();
                }
            }
        };
        let mut times = Vec::with_capacity(1 << 16);
        while !done.load(Ordering::Relaxed) {
            match vservo_can::CanTransport::receive(&mut member, Duration::from_millis(20)) {
                Ok(Some(frame)) if frame.id() == Some(sync) => times.push(monotonic_now_ns()),
                Ok(_) => {}
                Err(error) => {
                    eprintln!("cell-bench: SYNC watch ended: {error}");
                    break;
                }
            }
        }
        times
    })
}

fn spawn_probes(done: &Arc<AtomicBool>) -> Vec<std::thread::JoinHandle<ProbeRun>> {
    const SLEEP: Duration = Duration::from_millis(1);
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    (0..cpus)
        .map(|cpu| {
            let done = Arc::clone(done);
            std::thread::spawn(move || {
                // SAFETY: a zeroed cpu_set_t is empty; CPU_SET and sched_setaffinity get a
                // valid set of its own size, for this thread (pid 0).
                unsafe {
                    let mut set: libc::cpu_set_t = std::mem::zeroed();
                    libc::CPU_SET(cpu, &mut set);
                    libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
                }
                let param = libc::sched_param { sched_priority: 99 };
                // SAFETY: a valid sched_param, for this thread (pid 0).
                let realtime =
                    unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0;
                let mut gaps = Vec::with_capacity(1024);
                let mut slept_at = monotonic_now_ns();
                while !done.load(Ordering::Relaxed) {
                    std::thread::sleep(SLEEP);
                    let woke = monotonic_now_ns();
                    let due = slept_at + SLEEP.as_nanos() as u64;
                    if woke > due + PROBE_LATE_NS {
                        gaps.push((due, woke));
                    }
                    slept_at = woke;
                }
                (gaps, realtime)
            })
        })
        .collect()
}

/// How long the bench lets the stack run before `start`.
const STACK_SETTLE: Duration = Duration::from_secs(1);

/// Starts PBVS, then alternates the goal between the start pose and the seed goal every
/// `every` until `done`; reports `start`'s outcome on `started` first. Its own node, so the
/// recording loop never waits on a request.
fn operate(
    namespace: &str,
    every: Duration,
    done: &AtomicBool,
    started: &mpsc::Sender<Result<(), BenchError>>,
) -> Result<OperatorLog, BenchError> {
    let timeout = Duration::from_secs(2);
    let (node, _) = open_node("cell-bench-operator")?;
    let services = Services::new(&node, namespace);
    let client = services.operator()?.client()?;
    let mut start_request = request(OperatorCommand::Start);
    start_request.law = LawCode::Pbvs as u32;
    // An operator starts a stack that is up, not one still acquiring its first frame: the
    // acquisition takes a few periods and leaves the next two or three frames queued, whose
    // set points then come 0.1 ms apart and share a bus cycle — start-up, not the 100 Hz
    // loop this measures (CHANGELOG.md, the cell bench). The controller refuses `start`
    // until it has a recent, tracked frame anyway.
    std::thread::sleep(STACK_SETTLE);
    // The drives wait in Switched On: enabled as `vservoctl enable` does it.
    let enable = JointsRequest {
        command: JointsCommand::Enable as u32,
        ..JointsRequest::default()
    };
    let enabled = services
        .joints_commands()?
        .client()?
        .call(enable, timeout)?;
    if enabled.accepted == 0 {
        let reason = enabled.reason.as_str().to_owned();
        let _ = started.send(Err(BenchError::Refused {
            command: "enable",
            reason: reason.clone(),
        }));
        return Err(BenchError::Refused {
            command: "enable",
            reason,
        });
    }
    let patience = Instant::now() + Duration::from_secs(5);
    let mut response = client.call(start_request, timeout)?;
    while response.accepted == 0 && Instant::now() < patience {
        std::thread::sleep(Duration::from_millis(100));
        response = client.call(start_request, timeout)?;
    }
    if response.accepted == 0 {
        let refused = BenchError::Refused {
            command: "start",
            reason: response.reason.as_str().to_owned(),
        };
        let _ = started.send(Err(BenchError::Refused {
            command: "start",
            reason: response.reason.as_str().to_owned(),
        }));
        return Err(refused);
    }
    let _ = started.send(Ok(()));
    let mut log = OperatorLog::default();
    let mut next = Instant::now() + every;
    let mut towards_start = true;
    while !done.load(Ordering::SeqCst) {
        if Instant::now() < next {
            std::thread::sleep(Duration::from_millis(20));
            continue;
        }
        next += every;
        let mut retarget = request(OperatorCommand::Retarget);
        retarget.goal_kind = GoalKind::Pose as u32;
        retarget.goal_pose = if towards_start { START_POSE } else { GOAL_POSE };
        towards_start = !towards_start;
        let response = client.call(retarget, timeout)?;
        if response.accepted == 1 {
            log.accepted += 1;
        } else {
            log.refused += 1;
            eprintln!("cell-bench: retarget refused: {}", response.reason.as_str());
        }
    }
    let status = client.call(request(OperatorCommand::Status), timeout)?;
    log.final_state = state_text(&status);
    Ok(log)
}

/// Names the stream in a receive error.
fn receive_error<P, H, E>(stream: &Stream<P, H>) -> impl Fn(E) -> MessageError + '_
where
    P: std::fmt::Debug + IceoryxSend + ?Sized + 'static,
    H: std::fmt::Debug + ZeroCopySend + 'static,
    E: std::error::Error + Send + Sync + 'static,
{
    move |error| MessageError::receive(stream.name(), error)
}

/// CPU ticks of every process of the stack and of the bench.
fn cpu_snapshot(pids: &[(String, u32)]) -> Result<(Vec<CpuTicks>, CpuTicks), BenchError> {
    let processes = pids
        .iter()
        .map(|(_, pid)| cpu::read_ticks(Some(*pid)))
        .collect::<Result<Vec<_>, _>>()?;
    Ok((processes, cpu::read_ticks(None)?))
}

fn run_once(
    label: &str,
    tag: &str,
    options: &Options,
    priorities: &[(String, u32)],
) -> Result<RunReport, BenchError> {
    let namespace = format!("cellbench{}{tag}", std::process::id());
    let overrides = Overrides {
        bus: namespace.clone(),
        priorities: priorities.to_vec(),
    };
    measure(
        label,
        &workspace_root().join("config/vservo.toml"),
        &namespace,
        &overrides,
        options,
    )
}

fn measure(
    label: &str,
    vservo_toml: &Path,
    namespace: &str,
    overrides: &Overrides,
    options: &Options,
) -> Result<RunReport, BenchError> {
    let config = LauncherConfig::load(vservo_toml)?;
    let plan = Plan::new(
        &config,
        &UpOptions {
            sim: true,
            namespace: Some(namespace.to_owned()),
            bin_dir: Some(release_dir()),
            set: cell_config::overrides(&config, overrides)?,
            realtime: false,
        },
    )?;
    eprintln!("cell-bench [{label}]: starting the simulated cell in namespace {namespace}");
    let bus_cycle_ns = match config.cell_for(true) {
        Some(cell) => vservo_config::Cell::load(cell, &[])?.joints.cycle_ns(),
        None => 0,
    };
    let stack = start(plan, StopFlag::new())?;
    let syncs_done = Arc::new(AtomicBool::new(false));
    let sync_watch = spawn_sync_watch(&overrides.bus, &syncs_done);

    let (node, _) = open_node("cell-bench")?;
    let services = Services::new(&node, namespace);
    let frames_stream = services.frames()?;
    let features_stream = services.features()?;
    let setpoints_stream = services.joint_setpoints()?;
    let states_stream = services.joint_states()?;
    let truth_stream = services.sim_truth()?;
    let frames = frames_stream.inlet()?;
    let features = features_stream.inlet()?;
    let setpoints = setpoints_stream.inlet()?;
    let states = states_stream.inlet()?;
    let truths = truth_stream.inlet()?;
    let listeners = [
        &frames.listener,
        &features.listener,
        &setpoints.listener,
        &states.listener,
        &truths.listener,
    ];
    let mut recorder = Recorder::with_capacity((options.seconds * 120.0) as usize);
    let read_all = |recorder: &mut Recorder| -> Result<(), MessageError> {
        drain(&listeners)?;
        while let Some(s) = frames
            .subscriber
            .receive()
            .map_err(receive_error(&frames_stream))?
        {
            recorder.on_frame(s.user_header());
        }
        while let Some(s) = features
            .subscriber
            .receive()
            .map_err(receive_error(&features_stream))?
        {
            recorder.on_features(s.payload());
        }
        while let Some(s) = setpoints
            .subscriber
            .receive()
            .map_err(receive_error(&setpoints_stream))?
        {
            recorder.on_setpoint(s.payload());
        }
        while let Some(s) = states
            .subscriber
            .receive()
            .map_err(receive_error(&states_stream))?
        {
            recorder.on_joint_state(s.payload());
        }
        while let Some(s) = truths
            .subscriber
            .receive()
            .map_err(receive_error(&truth_stream))?
        {
            recorder.on_truth(s.payload());
        }
        Ok(())
    };

    let done = Arc::new(AtomicBool::new(false));
    let (started_tx, started_rx) = mpsc::channel();
    let operator = {
        let done = Arc::clone(&done);
        let namespace = namespace.to_owned();
        let every = options.retarget_every;
        std::thread::spawn(move || operate(&namespace, every, &done, &started_tx))
    };
    let finish_operator = |operator: std::thread::JoinHandle<Result<OperatorLog, BenchError>>| {
        done.store(true, Ordering::SeqCst);
        operator.join().map_err(|_| BenchError::OperatorPanicked)?
    };
    match started_rx.recv_timeout(STACK_SETTLE + Duration::from_secs(6)) {
        Ok(Ok(())) => {}
        Ok(Err(error)) => return Err(error),
        Err(_) => {
            return Err(finish_operator(operator)
                .err()
                .unwrap_or(BenchError::OperatorPanicked));
        }
    }

    let started_ns = monotonic_now_ns();
    // The window starts with the first frame the controller answered after the start.
    let patience = Duration::from_secs(5);
    let asked = Instant::now();
    let window_start_ns = loop {
        read_all(&mut recorder)?;
        // Set points still queued from before the operator's enable and start (the drives
        // standing by: nothing applied) are not the loop this measures.
        if let Some(capture) = recorder.first_setpoint_capture_ns(started_ns) {
            break capture;
        }
        if asked.elapsed() > patience {
            finish_operator(operator)?;
            return Err(BenchError::NoSetpoint(patience));
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    let probes_done = Arc::new(AtomicBool::new(false));
    let probes = spawn_probes(&probes_done);
    let window_ns = (options.seconds * 1e9) as u64;
    let window_end_ns = window_start_ns + window_ns;
    let pids = stack.pids();
    let cpu_before = cpu_snapshot(&pids)?;
    let steal_before = cpu::read_steal().ok();
    let mut steal_after = None;
    let cpu_started = Instant::now();
    eprintln!(
        "cell-bench [{label}]: servoing; recording {:.0} s (pids: {})",
        options.seconds,
        pids.iter()
            .map(|(name, pid)| format!("{name} {pid}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let mut cpu_after = None;
    let mut next_progress = Instant::now() + Duration::from_secs(10);
    let grace_ns = GRACE.as_nanos() as u64;
    while monotonic_now_ns() < window_end_ns + grace_ns {
        read_all(&mut recorder)?;
        // Each loop (about 1 ms): where the hypervisor's stalls fall, for the losses.
        if let Ok(ticks) = cpu::read_steal() {
            recorder.on_steal(monotonic_now_ns(), ticks);
        }
        if cpu_after.is_none() && monotonic_now_ns() >= window_end_ns {
            cpu_after = Some((cpu_snapshot(&pids)?, cpu_started.elapsed()));
            steal_after = cpu::read_steal().ok();
        }
        if stack.has_ended() || stack.pids() != pids {
            finish_operator(operator)?;
            return Err(BenchError::StackEnded);
        }
        if Instant::now() >= next_progress {
            next_progress += Duration::from_secs(10);
            let left = window_end_ns.saturating_sub(monotonic_now_ns()) / 1_000_000_000;
            eprintln!("cell-bench [{label}]: {left} s left");
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    probes_done.store(true, Ordering::Relaxed);
    syncs_done.store(true, Ordering::Relaxed);
    let syncs = sync_watch.join().map_err(|_| BenchError::ProbePanicked)?;
    recorder.on_syncs(syncs, bus_cycle_ns);
    let mut probes_realtime = true;
    for probe in probes {
        let (gaps, realtime) = probe.join().map_err(|_| BenchError::ProbePanicked)?;
        recorder.on_probe(gaps);
        probes_realtime &= realtime;
    }
    let log = finish_operator(operator)?;
    let ((after, bench_after), elapsed) = match cpu_after {
        Some(after) => after,
        None => (cpu_snapshot(&pids)?, cpu_started.elapsed()),
    };
    let (before, bench_before) = cpu_before;
    let stolen_ms = steal_before
        .zip(steal_after.or_else(|| cpu::read_steal().ok()))
        .map(|(b, a)| a.saturating_sub(b) as f64 * 1e3 / cpu::ticks_per_second() as f64);
    let mut cpu_use: Vec<ProcessCpu> = pids
        .iter()
        .zip(before.iter().zip(&after))
        .map(|((name, pid), (b, a))| ProcessCpu {
            name: name.clone(),
            percent: cpu::percent_of_one_core(*b, *a, elapsed),
            fifo_threads: cpu::fifo_threads(*pid),
        })
        .collect();
    cpu_use.push(ProcessCpu {
        name: "cell-bench (this bench)".into(),
        percent: cpu::percent_of_one_core(bench_before, bench_after, elapsed),
        fifo_threads: cpu::fifo_threads(std::process::id()),
    });
    let report = stack.stop()?;
    for child in &report.stopped {
        eprintln!(
            "cell-bench [{label}]: {} stopped ({:?}, {})",
            child.name,
            child.how,
            child.status.as_deref().unwrap_or("-")
        );
    }
    Ok(RunReport {
        label: label.to_owned(),
        seconds: options.seconds,
        summary: recorder.summarise(window_start_ns, window_end_ns, PERIOD_NS),
        cpu: cpu_use,
        retargets_accepted: log.accepted,
        retargets_refused: log.refused,
        final_state: log.final_state,
        stolen_ms,
        probes_realtime,
    })
}

fn command_output(program: &str, args: &[&str]) -> String {
    std::process::Command::new(program)
        .args(args)
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
        .unwrap_or_else(|| "unknown".into())
}

/// The probes alone for `seconds`: the machine's own stalls, before judging the cell on it.
fn measure_machine(seconds: f64) -> Result<String, BenchError> {
    let done = Arc::new(AtomicBool::new(false));
    let probes = spawn_probes(&done);
    eprintln!("cell-bench [machine only]: probing the CPUs for {seconds:.0} s");
    std::thread::sleep(Duration::from_secs_f64(seconds));
    done.store(true, Ordering::Relaxed);
    let mut gaps = Vec::with_capacity(probes.len());
    let mut realtime = true;
    for probe in probes {
        let (late, fifo) = probe.join().map_err(|_| BenchError::ProbePanicked)?;
        gaps.push(late);
        realtime &= fifo;
    }
    Ok(report::machine_markdown(seconds, &gaps, realtime))
}

fn run() -> Result<(), BenchError> {
    let options = parse_options()?;
    if options.machine_only {
        let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
        let text = measure_machine(options.seconds)?;
        println!(
            "\nLoad average before: {}.\n\n{text}",
            load.split_whitespace()
                .take(3)
                .collect::<Vec<_>>()
                .join(" ")
        );
        return Ok(());
    }
    let bin_dir = release_dir();
    check_binaries(&bin_dir)?;
    let root = workspace_root();
    let root_text = root.to_string_lossy().into_owned();
    let commit = command_output("git", &["-C", &root_text, "rev-parse", "--short", "HEAD"]);
    let dirty = command_output(
        "git",
        &[
            "-C",
            &root_text,
            "status",
            "--porcelain",
            "--untracked-files=no",
        ],
    );
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());

    let priorities = realtime_priorities()?;
    let cell_only: Vec<(String, u32)> = if options.cell_realtime {
        priorities
            .iter()
            .filter(|(name, _)| name == "sim-cell")
            .cloned()
            .collect()
    } else {
        Vec::new()
    };
    let mut runs = vec![run_once("normal scheduling", "n", &options, &cell_only)?];
    if options.realtime {
        runs.push(run_once("SCHED_FIFO", "rt", &options, &priorities)?);
    }

    let mut text = format!(
        "Measured at commit {commit}{} on {cores} cores; load average before the run: {}; \
         {:.0} s per configuration, retarget every {:.1} s; binaries from {}.\n\n",
        if dirty.is_empty() || dirty == "unknown" {
            ""
        } else {
            " (with uncommitted changes)"
        },
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" "),
        options.seconds,
        options.retarget_every.as_secs_f64(),
        bin_dir.display()
    );
    for run in &runs {
        text.push_str(&report::markdown(run));
        text.push('\n');
    }
    if let [first, second] = runs.as_slice() {
        text.push_str(&report::comparison_markdown(first, second));
    }
    println!("\n{text}");
    let out_dir = bin_dir
        .parent()
        .map_or_else(|| root.join("target"), Path::to_owned)
        .join("cell-bench");
    let path = out_dir.join("cell-bench.md");
    std::fs::create_dir_all(&out_dir)
        .and_then(|()| std::fs::write(&path, &text))
        .map_err(|source| BenchError::Write {
            path: path.clone(),
            source,
        })?;
    println!("written to {}", path.display());
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("cell-bench: {}", vservo_runtime::shell::error_chain(&error));
            ExitCode::FAILURE
        }
    }
}
