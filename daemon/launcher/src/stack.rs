//! The supervisor: one thread that spawns every child (so `PR_SET_PDEATHSIG`, which fires
//! when the *thread* that forked the child ends, fires exactly when the supervisor ends or
//! the launcher process dies), waits for readiness, restarts per policy and stops the stack.

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tracing::{error, info, warn};
use vservo_messages::iceoryx2::node::Node;
use vservo_messages::iceoryx2::prelude::ipc;

use crate::config::{Readiness, RestartPolicy};
use crate::plan::{Plan, PlannedProcess};
use crate::readiness::service_published_by;
use crate::{LaunchError, StopFlag};

/// How often the supervisor looks at its children and the stop flag.
const TICK: Duration = Duration::from_millis(10);

/// How a child ended when the stack was stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChildStop {
    /// Exited after SIGTERM within its `stop_timeout_s`.
    Terminated,
    /// Still running after `stop_timeout_s`: SIGKILLed.
    Killed,
    /// It was not running (already dead, or waiting for a restart).
    NotRunning,
}

/// One child at the end of the run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StoppedChild {
    pub name: String,
    pub how: ChildStop,
    /// Its exit status as text ("exit 0", "signal 9"), when it was running.
    pub status: Option<String>,
    pub restarts: u32,
}

/// What [`Stack::stop`] / [`Stack::wait`] report: children in the order they were stopped
/// (reverse start order) and the dead iceoryx2 nodes removed.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StopReport {
    pub stopped: Vec<StoppedChild>,
    pub cleaned_dead_nodes: u64,
}

/// What the caller can see of a running stack.
#[derive(Debug, Clone, Default)]
struct Status {
    /// (name, pid of the current instance, restarts so far), in start order.
    children: Vec<(String, Option<u32>, u32)>,
}

/// A started stack, supervised by its own thread until [`stop`](Self::stop) or until it
/// ends by itself ([`wait`](Self::wait)). Dropping it stops it too (so an early `?` in a
/// demo never leaves the processes running).
#[derive(Debug)]
pub struct Stack {
    namespace: String,
    stop: StopFlag,
    status: Arc<Mutex<Status>>,
    /// `None` only once [`wait`](Self::wait) has taken it.
    supervisor: Option<JoinHandle<Result<StopReport, LaunchError>>>,
}

/// Starts `plan` in order and returns once every process is ready. On any failure (or a
/// stop request on `stop`) during start-up the processes already started are stopped and
/// the error names the process concerned.
pub fn start(plan: Plan, stop: StopFlag) -> Result<Stack, LaunchError> {
    let status = Arc::new(Mutex::new(Status {
        children: plan
            .processes
            .iter()
            .map(|p| (p.name().to_owned(), None, 0))
            .collect(),
    }));
    let namespace = plan.namespace.clone();
    let (started_tx, started_rx) = mpsc::channel();
    let supervisor = {
        let stop = stop.clone();
        let status = Arc::clone(&status);
        std::thread::Builder::new()
            .name("vservo-supervisor".into())
            .spawn(move || Supervisor::new(plan, stop, status).run(&started_tx))
            .map_err(LaunchError::Thread)?
    };
    match started_rx.recv() {
        Ok(Ok(())) => Ok(Stack {
            namespace,
            stop,
            status,
            supervisor: Some(supervisor),
        }),
        Ok(Err(error)) => {
            let _ = supervisor.join();
            Err(error)
        }
        // The supervisor ended without a word: its result says why.
        Err(mpsc::RecvError) => match supervisor.join() {
            Ok(Err(error)) => Err(error),
            Ok(Ok(_)) | Err(_) => Err(LaunchError::SupervisorPanicked),
        },
    }
}

impl Stack {
    /// The iceoryx2 namespace of every process (where a client such as `vservoctl` connects).
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// (name, pid) of every child running now, in start order.
    pub fn pids(&self) -> Vec<(String, u32)> {
        let status = self.status.lock().unwrap_or_else(|e| e.into_inner());
        status
            .children
            .iter()
            .filter_map(|(name, pid, _)| pid.map(|pid| (name.clone(), pid)))
            .collect()
    }

    /// How often `name` was restarted so far.
    pub fn restarts(&self, name: &str) -> Option<u32> {
        let status = self.status.lock().unwrap_or_else(|e| e.into_inner());
        status
            .children
            .iter()
            .find(|(n, _, _)| n == name)
            .map(|(_, _, restarts)| *restarts)
    }

    /// Whether the stack ended by itself (a `never` child died, a restart limit was hit).
    pub fn has_ended(&self) -> bool {
        self.supervisor
            .as_ref()
            .is_none_or(|supervisor| supervisor.is_finished())
    }

    /// The flag that stops this stack (hand it to whoever should be able to stop it).
    pub fn stop_flag(&self) -> &StopFlag {
        &self.stop
    }

    /// Stops every child in reverse start order and reports how each ended.
    pub fn stop(self) -> Result<StopReport, LaunchError> {
        self.stop.request();
        self.wait()
    }

    /// Supervises until the stop flag is set (then `Ok`) or the stack ends by itself (the
    /// error names the child and why).
    pub fn wait(mut self) -> Result<StopReport, LaunchError> {
        self.supervisor
            .take()
            .ok_or(LaunchError::SupervisorPanicked)?
            .join()
            .map_err(|_| LaunchError::SupervisorPanicked)?
    }
}

impl Drop for Stack {
    fn drop(&mut self) {
        if let Some(supervisor) = self.supervisor.take() {
            self.stop.request();
            let _ = supervisor.join();
        }
    }
}

/// Text for an exit status: "exit 3" or "signal 9".
fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit {code}"),
        (None, Some(signal)) => format!("signal {signal}"),
        (None, None) => status.to_string(),
    }
}

/// A running instance of a process.
struct Running {
    child: Child,
    pid: u32,
    started: Instant,
    ready: bool,
    forwarders: Vec<JoinHandle<()>>,
}

enum Slot {
    Running(Running),
    /// Died; restarts at this instant.
    RestartAt(Instant),
    /// Not started (start-up failed before it) or finished.
    Idle,
}

struct Supervisor {
    plan: Plan,
    stop: StopFlag,
    status: Arc<Mutex<Status>>,
    slots: Vec<Slot>,
    restarts: Vec<u32>,
    cleaned: u64,
}

impl Supervisor {
    fn new(plan: Plan, stop: StopFlag, status: Arc<Mutex<Status>>) -> Self {
        let count = plan.processes.len();
        Self {
            plan,
            stop,
            status,
            slots: (0..count).map(|_| Slot::Idle).collect(),
            restarts: vec![0; count],
            cleaned: 0,
        }
    }

    fn run(
        mut self,
        started: &mpsc::Sender<Result<(), LaunchError>>,
    ) -> Result<StopReport, LaunchError> {
        // The launcher's own node exists to remove dead nodes' resources, now and later.
        let node = match vservo_messages::open_node("vservo-launcher") {
            Ok((node, cleaned)) => {
                if cleaned > 0 {
                    info!(cleaned, "removed the resources of dead iceoryx2 nodes");
                }
                self.cleaned += cleaned;
                node
            }
            Err(error) => {
                let _ = started.send(Err(error.into()));
                return Ok(StopReport::default());
            }
        };
        if let Err(error) = self.start_all() {
            let report = self.stop_all(&node);
            let _ = started.send(Err(error));
            return Ok(report);
        }
        info!(
            namespace = %self.plan.namespace,
            processes = self.plan.processes.len(),
            "all processes ready"
        );
        let _ = started.send(Ok(()));
        let outcome = self.supervise(&node);
        let report = self.stop_all(&node);
        outcome.map(|()| report)
    }

    fn start_all(&mut self) -> Result<(), LaunchError> {
        for index in 0..self.plan.processes.len() {
            let running = spawn(&self.plan.processes[index], &self.plan.namespace)?;
            self.set_pid(index, Some(running.pid));
            self.slots[index] = Slot::Running(running);
            self.await_ready(index)?;
        }
        Ok(())
    }

    /// Blocks until child `index` is ready, exits, times out or a stop is requested.
    fn await_ready(&mut self, index: usize) -> Result<(), LaunchError> {
        let process = &self.plan.processes[index];
        loop {
            if self.stop.is_requested() {
                return Err(LaunchError::StopRequested);
            }
            let Slot::Running(running) = &mut self.slots[index] else {
                unreachable!("await_ready is called right after spawn");
            };
            if let Ok(Some(status)) = running.child.try_wait() {
                return Err(LaunchError::ExitedDuringStart {
                    process: process.name().to_owned(),
                    status: describe(status),
                });
            }
            if is_ready(process, &self.plan.namespace, running) {
                running.ready = true;
                info!(process = process.name(), pid = running.pid, "ready");
                return Ok(());
            }
            if running.started.elapsed() > process.spec.ready_timeout {
                return Err(not_ready(process));
            }
            std::thread::sleep(TICK);
        }
    }

    fn supervise(&mut self, node: &Node<ipc::Service>) -> Result<(), LaunchError> {
        while !self.stop.is_requested() {
            for index in 0..self.slots.len() {
                self.check(index, node)?;
            }
            std::thread::sleep(TICK);
        }
        info!("stop requested");
        Ok(())
    }

    /// One look at child `index`: exited? ready again? due for a restart?
    fn check(&mut self, index: usize, node: &Node<ipc::Service>) -> Result<(), LaunchError> {
        let process = &self.plan.processes[index];
        let name = process.name().to_owned();
        match &mut self.slots[index] {
            Slot::Idle => Ok(()),
            Slot::RestartAt(when) => {
                if Instant::now() < *when {
                    return Ok(());
                }
                let running = spawn(process, &self.plan.namespace)?;
                info!(process = %name, pid = running.pid, restart = self.restarts[index], "restarted");
                self.set_pid(index, Some(running.pid));
                self.slots[index] = Slot::Running(running);
                Ok(())
            }
            Slot::Running(running) => {
                let exited = match running.child.try_wait() {
                    Ok(Some(status)) => Some((status.success(), describe(status))),
                    Ok(None) if !running.ready => {
                        if is_ready(process, &self.plan.namespace, running) {
                            running.ready = true;
                            info!(process = %name, pid = running.pid, "ready again");
                            None
                        } else if running.started.elapsed() > process.spec.ready_timeout {
                            // A restart that never gets ready is a failure like a crash.
                            error!("{}", not_ready(process));
                            kill_group(running.pid, libc::SIGKILL);
                            let status = running.child.wait().ok();
                            Some((
                                false,
                                status.map_or("not ready".into(), |s| {
                                    format!("not ready, {}", describe(s))
                                }),
                            ))
                        } else {
                            None
                        }
                    }
                    Ok(None) => None,
                    Err(error) => Some((false, format!("cannot wait for it: {error}"))),
                };
                let Some((success, status)) = exited else {
                    return Ok(());
                };
                if let Slot::Running(running) =
                    std::mem::replace(&mut self.slots[index], Slot::Idle)
                {
                    join_forwarders(running.forwarders);
                }
                self.set_pid(index, None);
                self.cleaned += cleanup(node);
                if success {
                    error!(process = %name, %status, "exited by itself");
                    return Err(LaunchError::ExitedOnItsOwn {
                        process: name,
                        status,
                    });
                }
                match process.spec.restart {
                    RestartPolicy::Never => {
                        error!(process = %name, %status, "died; restart policy `never`: stopping the stack");
                        Err(LaunchError::Died {
                            process: name,
                            status,
                        })
                    }
                    RestartPolicy::OnFailure
                        if self.restarts[index] >= process.spec.max_restarts =>
                    {
                        error!(process = %name, %status, restarts = self.restarts[index], "failed too often: stopping the stack");
                        Err(LaunchError::GaveUp {
                            process: name,
                            status,
                            restarts: self.restarts[index],
                        })
                    }
                    RestartPolicy::OnFailure => {
                        self.restarts[index] += 1;
                        let backoff = process.spec.restart_backoff;
                        warn!(process = %name, %status, restart = self.restarts[index], ?backoff, "died; restarting after the back-off");
                        self.slots[index] = Slot::RestartAt(Instant::now() + backoff);
                        self.set_restarts(index);
                        Ok(())
                    }
                }
            }
        }
    }

    /// Stops every child in reverse start order, then removes what dead nodes left.
    fn stop_all(&mut self, node: &Node<ipc::Service>) -> StopReport {
        let mut report = StopReport::default();
        for index in (0..self.slots.len()).rev() {
            let process = &self.plan.processes[index];
            let name = process.name().to_owned();
            let (how, status) = match std::mem::replace(&mut self.slots[index], Slot::Idle) {
                Slot::Running(running) => {
                    let (how, status) = stop_child(running, process);
                    info!(process = %name, ?how, status = %status, "stopped");
                    (how, Some(status))
                }
                Slot::RestartAt(_) | Slot::Idle => (ChildStop::NotRunning, None),
            };
            self.set_pid(index, None);
            report.stopped.push(StoppedChild {
                name,
                how,
                status,
                restarts: self.restarts[index],
            });
        }
        self.cleaned += cleanup(node);
        report.cleaned_dead_nodes = self.cleaned;
        report
    }

    fn set_pid(&self, index: usize, pid: Option<u32>) {
        let mut status = self.status.lock().unwrap_or_else(|e| e.into_inner());
        status.children[index].1 = pid;
    }

    fn set_restarts(&self, index: usize) {
        let mut status = self.status.lock().unwrap_or_else(|e| e.into_inner());
        status.children[index].2 = self.restarts[index];
    }
}

/// Removes the resources of dead nodes (a SIGKILLed child leaves its shared memory behind);
/// returns how many nodes were cleaned.
fn cleanup(node: &Node<ipc::Service>) -> u64 {
    let state = node.try_cleanup_dead_nodes();
    if state.cleanups > 0 || state.failed_cleanups > 0 {
        info!(
            cleaned = state.cleanups,
            failed = state.failed_cleanups,
            "removed the resources of dead iceoryx2 nodes"
        );
    }
    state.cleanups
}

fn not_ready(process: &PlannedProcess) -> LaunchError {
    LaunchError::NotReady {
        process: process.name().to_owned(),
        after: process.spec.ready_timeout,
        criterion: match &process.spec.ready {
            Readiness::Service(service) => format!("waited for it to publish `{service}`"),
            Readiness::AliveFor(after) => format!("waited for it to run {after:?}"),
        },
    }
}

fn is_ready(process: &PlannedProcess, namespace: &str, running: &Running) -> bool {
    match &process.spec.ready {
        Readiness::Service(service) => {
            service_published_by(&format!("{namespace}/{service}"), running.pid)
        }
        Readiness::AliveFor(after) => running.started.elapsed() >= *after,
    }
}

/// Signals the child's process group (the child leads its own group, so the terminal's
/// Ctrl-C reaches only the launcher, which then stops the children in order), or the child
/// alone if it left that group.
fn kill_group(pid: u32, signal: libc::c_int) {
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return;
    };
    // SAFETY: kill has no memory-safety preconditions.
    unsafe {
        if libc::kill(-pid, signal) != 0 {
            libc::kill(pid, signal);
        }
    }
}

/// SIGTERM, wait up to the stop time-out, then SIGKILL.
fn stop_child(mut running: Running, process: &PlannedProcess) -> (ChildStop, String) {
    let result = match running.child.try_wait() {
        Ok(Some(status)) => (ChildStop::NotRunning, describe(status)),
        _ => {
            kill_group(running.pid, libc::SIGTERM);
            let deadline = Instant::now() + process.spec.stop_timeout;
            loop {
                match running.child.try_wait() {
                    Ok(Some(status)) => break (ChildStop::Terminated, describe(status)),
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(2))
                    }
                    _ => {
                        warn!(process = process.name(), timeout = ?process.spec.stop_timeout, "did not stop after SIGTERM: SIGKILL");
                        kill_group(running.pid, libc::SIGKILL);
                        let status = running
                            .child
                            .wait()
                            .map_or_else(|e| e.to_string(), describe);
                        break (ChildStop::Killed, status);
                    }
                }
            }
        }
    };
    join_forwarders(running.forwarders);
    result
}

/// Lets the forwarders print the last lines (they end when the child's pipes close; a
/// grandchild that keeps a pipe open is not waited for).
fn join_forwarders(forwarders: Vec<JoinHandle<()>>) {
    let deadline = Instant::now() + Duration::from_millis(200);
    for forwarder in forwarders {
        while !forwarder.is_finished() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(1));
        }
        if forwarder.is_finished() {
            let _ = forwarder.join();
        }
    }
}

fn spawn(process: &PlannedProcess, namespace: &str) -> Result<Running, LaunchError> {
    let mut command = Command::new(&process.executable);
    command
        .arg("--config")
        .arg(&process.config)
        .arg("--namespace")
        .arg(namespace);
    if let Some(cell) = &process.cell {
        command.arg("--cell").arg(cell);
    }
    for item in &process.set {
        command
            .arg("--set")
            .arg(format!("{}={}", item.key, item.value));
    }
    command
        // The children are not the service manager's units: their READY=1 and watchdog
        // pings must not reach a unit that runs `vservo up` itself.
        .env_remove("NOTIFY_SOCKET")
        .env_remove("WATCHDOG_USEC")
        .env_remove("WATCHDOG_PID")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0);
    // SAFETY: only async-signal-safe calls between fork and exec (prctl, getppid, _exit).
    let launcher = std::process::id();
    unsafe {
        command.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The launcher died between fork and prctl: nobody would stop this child.
            if u32::try_from(libc::getppid()).ok() != Some(launcher) {
                libc::_exit(1);
            }
            Ok(())
        });
    }
    let mut child = command.spawn().map_err(|source| LaunchError::Spawn {
        process: process.name().to_owned(),
        path: process.executable.clone(),
        source,
    })?;
    let pid = child.id();
    info!(process = process.name(), pid, "started");
    let mut forwarders = Vec::with_capacity(2);
    if let Some(stdout) = child.stdout.take() {
        forwarders.push(forward(stdout, process.name(), false));
    }
    if let Some(stderr) = child.stderr.take() {
        forwarders.push(forward(stderr, process.name(), true));
    }
    Ok(Running {
        child,
        pid,
        started: Instant::now(),
        ready: false,
        forwarders,
    })
}

/// Copies the child's lines to the launcher's stdout or stderr as `[name] line`.
fn forward(stream: impl Read + Send + 'static, name: &str, to_stderr: bool) -> JoinHandle<()> {
    let prefix = format!("[{name}] ");
    std::thread::spawn(move || {
        let mut reader = BufReader::new(stream);
        let mut line = Vec::new();
        loop {
            line.clear();
            match reader.read_until(b'\n', &mut line) {
                Ok(0) | Err(_) => break,
                Ok(_) => {
                    if line.last() != Some(&b'\n') {
                        line.push(b'\n');
                    }
                    let _ = if to_stderr {
                        write_line(&mut std::io::stderr().lock(), &prefix, &line)
                    } else {
                        write_line(&mut std::io::stdout().lock(), &prefix, &line)
                    };
                }
            }
        }
    })
}

fn write_line(out: &mut impl Write, prefix: &str, line: &[u8]) -> std::io::Result<()> {
    out.write_all(prefix.as_bytes())?;
    out.write_all(line)?;
    out.flush()
}
