//! `vservo demo`: the README's main command. Brings up the simulated cell (daemon/launcher),
//! waits until the tracker tracks, then drives the controller as an operator would
//! (`vservoctl`'s requests) through the chapter's sequence and measures every move on the
//! cell's ground truth:
//!
//! 1. general motion (config/scenarios/seed-general.toml) under PBVS, IBVS and HVS, the arm
//!    returned to the start pose (unmeasured) before each law;
//! 2. the pure rotation about the optical axis (seed-retreat.toml) under each law, with the
//!    largest camera retreat;
//! 3. a moving target: the stack restarted with the cell's `[object] velocity`, tracked under
//!    PBVS with feed-forward, and its steady tracking error.
//!
//! It prints one progress line per move, a summary table, and writes summary.json, one CSV
//! of the ground truth per move and the plots into `--out` (docs/running.md, "Demo").

mod binaries;
mod configs;
mod measure;
mod progress;
mod report;
mod session;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use vservo_launcher::{LaunchError, LauncherConfig, Plan, Stack, StopFlag, UpOptions, start};
use vservo_messages::{ControllerState, ControllerStatus, LawCode, MessageError, monotonic_now_ns};
use vservo_sim::cell::pose_from_array;

use measure::{Sample, settle_time, time_settled};
use progress::Progress;
use session::{POLL, Session};

/// What `vservo demo` was asked to do.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    pub config: PathBuf,
    pub out: PathBuf,
    /// Only the general motion under PBVS (a smoke test).
    pub quick: bool,
    /// Overrides vservo.toml's namespace (also names the user-space bus).
    pub namespace: Option<String>,
    /// Build the stack's binaries through cargo when run by cargo.
    pub build: bool,
    /// Every process at its SCHED_FIFO priority, as on the cell PC, where permitted.
    pub realtime: bool,
}

/// Why the demo could not run to its end.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error(transparent)]
    Launch(#[from] LaunchError),
    #[error(transparent)]
    Config(#[from] vservo_runtime::ConfigFileError),
    #[error(transparent)]
    Messages(#[from] MessageError),
    #[error("{missing} not found in {dir:?} (nor on PATH); build them with `{command}`")]
    MissingBinaries {
        dir: PathBuf,
        missing: String,
        command: String,
    },
    #[error("`{command}` failed ({status})")]
    Build { command: String, status: String },
    #[error(
        "{config:?} names no simulated cell (`sim_cell`, a cell with a [sim] table): the demo needs it"
    )]
    NoSimulatedCell { config: PathBuf },

    #[error("{path:?}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("the controller refused `{command}`: {reason}")]
    Refused {
        command: &'static str,
        reason: String,
    },
    #[error("the tracker did not track the object within {after:?}")]
    NotTracking { after: Duration },
    #[error("{phase}: the controller left servoing ({state}): {reason}")]
    LeftServoing {
        phase: String,
        state: String,
        reason: String,
    },
    #[error("{phase}: the stack stopped by itself")]
    StackEnded { phase: String },
    #[error(transparent)]
    Plot(#[from] vservo_sim::plots::PlotError),
    #[error("cannot write {path:?}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("interrupted")]
    Interrupted,
}

/// The phases of the sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    General,
    Retreat,
    Moving,
}

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Self::General => "general",
            Self::Retreat => "retreat",
            Self::Moving => "moving",
        }
    }
}

/// The chapter's start and goal poses (its scenarios 1 and 2).
const GENERAL_START: [f64; 6] = [0.0, 0.0, 30.0, 0.0, 0.0, 0.0];
const GENERAL_GOAL: [f64; 6] = [0.5, -0.5, 35.0, -0.3, 0.3, 0.0];
const RETREAT_START: [f64; 6] = [0.0, 0.0, 35.0, 0.0, 0.0, 0.0];
const RETREAT_GOAL: [f64; 6] = [0.0, 0.0, 35.0, std::f64::consts::FRAC_PI_4, 0.0, 0.0];
/// The moving target: base-frame velocity (cm/s), kept at the start view.
const TARGET_VELOCITY: [f64; 3] = [2.0, 0.0, 0.0];
/// The moving target's steady mean position error must stay below this (cm). The shipped
/// PBVS feed-forward (config/controller.toml) keeps only object motion beyond 2σ = 1 cm/s
/// (a soft threshold), which leaves a lag of 1 cm/s ÷ gain 5 = 0.2 cm for any faster
/// target; without feed-forward the 2 cm/s target lags 0.4 cm.
const MOVING_TOLERANCE_CM: f64 = 0.3;
const LAWS: [LawCode; 3] = [LawCode::Pbvs, LawCode::Ibvs, LawCode::Hvs];

/// A move has converged once it stayed within tolerance this long.
const HOLD_S: f64 = 1.0;
/// A measured move that has not converged by then has failed.
const MOVE_TIMEOUT_S: f64 = 25.0;
/// How long the moving target is tracked, and from when its error counts as steady.
const MOVING_DURATION_S: f64 = 12.0;
const MOVING_STEADY_FROM_S: f64 = 6.0;
const TRACKING_TIMEOUT: Duration = Duration::from_secs(30);
/// How often the controller's state is checked during a move.
const STATUS_EVERY: Duration = Duration::from_millis(200);

/// When a move ends.
#[derive(Debug, Clone, Copy)]
enum Until {
    /// Within tolerance for `HOLD_S`, or failed after the time-out.
    Settled { timeout_s: f64 },
    /// After this long, whatever the error.
    For { duration_s: f64 },
}

/// One move, as recorded.
#[derive(Debug, Clone)]
pub struct MoveRun {
    pub phase: Phase,
    pub law: LawCode,
    pub goal: [f64; 6],
    pub samples: Vec<Sample>,
    pub duration_s: f64,
    /// Truth sequence numbers the cell skipped (its missed deadlines).
    pub cell_skipped_cycles: u64,
    pub status_before: ControllerStatus,
    pub status_after: ControllerStatus,
}

/// The result of the whole demo.
#[derive(Debug, Clone)]
pub struct DemoOutcome {
    /// "phase/law" of every move that did not converge.
    pub failed: Vec<String>,
}

/// Hands a Ctrl-C (the process-wide flag) on to one stack's own stop flag, which
/// [`Stack::stop`] sets too — so stopping the first stack does not stop the second.
struct Relay {
    done: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Relay {
    fn new(signals: StopFlag, stack: StopFlag) -> Result<Self, DemoError> {
        let done = Arc::new(AtomicBool::new(false));
        let thread = {
            let done = Arc::clone(&done);
            std::thread::Builder::new()
                .name("vservo-demo-relay".into())
                .spawn(move || {
                    while !done.load(Ordering::SeqCst) {
                        if signals.is_requested() {
                            stack.request();
                            return;
                        }
                        std::thread::sleep(Duration::from_millis(20));
                    }
                })
                .map_err(|source| DemoError::Io {
                    path: PathBuf::from("(relay thread)"),
                    source,
                })?
        };
        Ok(Self {
            done,
            thread: Some(thread),
        })
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.done.store(true, Ordering::SeqCst);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// A running stack and the demo's connection to it (dropped in this order: a `?` anywhere
/// still stops the stack).
struct Running {
    session: Session,
    stack: Stack,
    _relay: Relay,
}

/// Runs the demo; the outcome's `failed` lists the moves that did not converge. Outputs are
/// written for whatever ran, also when a later step fails.
pub fn run(options: &DemoOptions) -> Result<DemoOutcome, DemoError> {
    // First, so that Ctrl-C at any later point stops whatever was started.
    let stop = StopFlag::on_signals()?;
    let config = LauncherConfig::load(&options.config)?;
    binaries::ensure(&config, options.build)?;
    let namespace = options
        .namespace
        .clone()
        .unwrap_or_else(|| config.namespace.clone());
    let mut demo = Demo {
        config,
        namespace,
        options: options.clone(),
        stop,
        progress: Progress::new(),
        runs: Vec::new(),
    };
    let result = demo.sequence();
    let written = if demo.runs.is_empty() {
        Ok(Vec::new())
    } else {
        report::write_outputs(&options.out, &demo.runs)
    };
    if !demo.runs.is_empty() {
        println!();
        print!("{}", report::table(&demo.runs));
    }
    result?;
    let files = written?;
    println!("wrote {} files to {}", files.len(), options.out.display());
    let failed = demo
        .runs
        .iter()
        .filter(|r| !report::converged(r))
        .map(|r| format!("{}/{}", r.phase.name(), report::law_label(r.law)))
        .collect();
    Ok(DemoOutcome { failed })
}

struct Demo {
    config: LauncherConfig,
    namespace: String,
    options: DemoOptions,
    stop: StopFlag,
    progress: Progress,
    runs: Vec<MoveRun>,
}

impl Demo {
    fn sequence(&mut self) -> Result<(), DemoError> {
        {
            let mut cell = self.bring_up("static", None)?;
            let laws: &[LawCode] = if self.options.quick {
                &LAWS[..1]
            } else {
                &LAWS
            };
            for &law in laws {
                self.measured_move(&mut cell, Phase::General, law, GENERAL_START, GENERAL_GOAL)?;
            }
            if !self.options.quick {
                for &law in laws {
                    self.measured_move(
                        &mut cell,
                        Phase::Retreat,
                        law,
                        RETREAT_START,
                        RETREAT_GOAL,
                    )?;
                }
            }
            self.bring_down(cell)?;
        }
        if !self.options.quick {
            let mut cell = self.bring_up("moving", Some(TARGET_VELOCITY))?;
            let run = self.run_move(
                &mut cell,
                Phase::Moving,
                LawCode::Pbvs,
                GENERAL_START,
                Until::For {
                    duration_s: MOVING_DURATION_S,
                },
                true,
            )?;
            self.runs.push(run);
            self.bring_down(cell)?;
        }
        Ok(())
    }

    /// Starts the stack with the run's overrides (recorded in `<out>/run-config/<tag>`), as
    /// on the cell PC — each process at its SCHED_FIFO priority — where this process may give
    /// them that, and waits until the tracker tracks.
    fn bring_up(&mut self, tag: &str, velocity: Option<[f64; 3]>) -> Result<Running, DemoError> {
        let dir = self.options.out.join("run-config").join(tag);
        let set = configs::overrides(&self.config, &dir, &self.namespace, velocity)?;
        let realtime = self.options.realtime && self.config.realtime_permitted();
        let plan = Plan::new(
            &self.config,
            &UpOptions {
                sim: true,
                namespace: Some(self.namespace.clone()),
                bin_dir: None,
                set,
                realtime,
            },
        )?;
        let what = match velocity {
            Some(v) => format!(
                "the simulated cell with the object moving at ({}, {}, {}) cm/s",
                v[0], v[1], v[2]
            ),
            None => "the simulated cell".to_owned(),
        };
        let scheduling = match (realtime, self.options.realtime) {
            (true, _) => "SCHED_FIFO as on the cell PC",
            (false, true) => "normal scheduling: SCHED_FIFO not permitted",
            (false, false) => "normal scheduling",
        };
        self.progress.say(&format!(
            "starting {what} ({} processes, {scheduling}, namespace {})",
            plan.processes.len(),
            self.namespace
        ));
        let began = Instant::now();
        let flag = StopFlag::new();
        let relay = Relay::new(self.stop.clone(), flag.clone())?;
        let stack = match start(plan, flag) {
            Ok(stack) => stack,
            Err(LaunchError::StopRequested) => return Err(DemoError::Interrupted),
            Err(error) => return Err(error.into()),
        };
        let mut session = Session::open(stack.namespace())?;
        session.wait_until_tracking(TRACKING_TIMEOUT, &self.stop)?;
        // The drives wait in Switched On: enabled as an operator does, `vservoctl enable`.
        session.enable_drives()?;
        self.progress.say(&format!(
            "stack up, tracking, drives enabled after {:.1} s",
            began.elapsed().as_secs_f64()
        ));
        Ok(Running {
            session,
            stack,
            _relay: relay,
        })
    }

    fn bring_down(&mut self, cell: Running) -> Result<(), DemoError> {
        let Running {
            session,
            stack,
            _relay,
        } = cell;
        drop(session);
        let report = stack.stop()?;
        let unclean: Vec<String> = report
            .stopped
            .iter()
            .filter(|c| c.how == vservo_launcher::ChildStop::Killed)
            .map(|c| c.name.clone())
            .collect();
        if !unclean.is_empty() {
            tracing::warn!(processes = ?unclean, "had to be killed at stop");
        }
        Ok(())
    }

    /// The unmeasured return to `start` under PBVS, then the measured move to `goal`
    /// under `law`.
    fn measured_move(
        &mut self,
        cell: &mut Running,
        phase: Phase,
        law: LawCode,
        start: [f64; 6],
        goal: [f64; 6],
    ) -> Result<(), DemoError> {
        let until = Until::Settled {
            timeout_s: MOVE_TIMEOUT_S,
        };
        let back = self.run_move(cell, phase, LawCode::Pbvs, start, until, false)?;
        if settle_time(&back.samples).is_none() {
            self.progress.say(&format!(
                "{}: the return to the start pose did not settle; measuring from where the arm is",
                phase.name()
            ));
        }
        let run = self.run_move(cell, phase, law, goal, until, true)?;
        self.runs.push(run);
        Ok(())
    }

    /// Sends the goal and records the truth until `until`.
    fn run_move(
        &mut self,
        cell: &mut Running,
        phase: Phase,
        law: LawCode,
        goal: [f64; 6],
        until: Until,
        measured: bool,
    ) -> Result<MoveRun, DemoError> {
        let label = if measured {
            format!("{} {}", phase.name(), report::law_label(law))
        } else {
            format!("{} (back to start)", phase.name())
        };
        let Running { session, stack, .. } = cell;
        let status_before = session.status()?;
        session.new_truths()?;
        let t0 = monotonic_now_ns();
        session.servo_to(goal, law)?;
        let mut samples: Vec<Sample> = Vec::new();
        let mut last_sequence: Option<u64> = None;
        let mut skipped = 0;
        let mut last_status = Instant::now();
        let began = Instant::now();
        loop {
            if self.stop.is_requested() {
                return Err(DemoError::Interrupted);
            }
            for truth in session.new_truths()? {
                if let Some(previous) = last_sequence {
                    skipped += truth.sequence.saturating_sub(previous + 1);
                }
                last_sequence = Some(truth.sequence);
                if truth.time_ns < t0 {
                    continue;
                }
                let mut joints = [0.0; 6];
                joints.copy_from_slice(&truth.joint_positions[..6]);
                samples.push(Sample::new(
                    (truth.time_ns - t0) as f64 * 1e-9,
                    &pose_from_array(&truth.object_in_camera),
                    &goal,
                    joints,
                ));
            }
            let elapsed = began.elapsed().as_secs_f64();
            let (position, rotation) = samples.last().map_or((f64::NAN, f64::NAN), |s| {
                (s.position_error_cm, s.rotation_error_rad)
            });
            self.progress.update(&label, elapsed, position, rotation);
            let done = match until {
                Until::Settled { timeout_s } => {
                    time_settled(&samples) >= HOLD_S || elapsed >= timeout_s
                }
                Until::For { duration_s } => elapsed >= duration_s,
            };
            if done {
                break;
            }
            if last_status.elapsed() >= STATUS_EVERY {
                last_status = Instant::now();
                if stack.has_ended() {
                    return Err(DemoError::StackEnded { phase: label });
                }
                let status = session.status()?;
                let state = ControllerState::from_code(status.state);
                if state != Some(ControllerState::Servoing) {
                    return Err(DemoError::LeftServoing {
                        phase: label,
                        state: vservo_ctl::StatusReport::new(&status).state,
                        reason: status.last_reason.as_str().to_owned(),
                    });
                }
            }
            std::thread::sleep(POLL);
        }
        let status_after = session.status()?;
        let run = MoveRun {
            phase,
            law,
            goal,
            duration_s: began.elapsed().as_secs_f64(),
            samples,
            cell_skipped_cycles: skipped,
            status_before,
            status_after,
        };
        let (position, rotation) = run.samples.last().map_or((f64::NAN, f64::NAN), |s| {
            (s.position_error_cm, s.rotation_error_rad)
        });
        let note = if !measured {
            String::new()
        } else if report::converged(&run) {
            match settle_time(&run.samples) {
                Some(t) => format!("settled in {t:.2} s"),
                None => "tracked".to_owned(),
            }
        } else {
            "NOT CONVERGED".to_owned()
        };
        self.progress
            .finish(&label, run.duration_s, position, rotation, &note);
        Ok(run)
    }
}
