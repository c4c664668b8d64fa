//! The launcher with stand-in children: start order and readiness, stop order, restarts,
//! `never` deaths, SIGKILL after the stop time-out, shared-memory clean-up.

mod common;

use std::time::{Duration, Instant};

use common::{Bench, alive, eventually};
use vservo_launcher::{ChildStop, LaunchError, Plan, StopFlag, UpOptions, start};

fn plan(bench: &Bench, entries: &[String]) -> Plan {
    Plan::new(&bench.config(entries), &UpOptions::default()).expect("plan")
}

#[test]
fn starts_in_order_waiting_for_readiness_and_stops_in_reverse_order() {
    let bench = Bench::new("order");
    // `a` publishes only after 0.3 s: `b` must not start before.
    bench.standin("a", "publish = \"a/out\"\npublish_after_s = 0.3");
    bench.standin("b", "");
    bench.standin("c", "publish = \"c/out\"");
    let plan = plan(
        &bench,
        &[
            bench.entry("a", "restart = \"never\"\nready_service = \"a/out\""),
            bench.entry("b", "restart = \"never\"\nready_after_s = 0.1"),
            bench.entry("c", "restart = \"on-failure\"\nready_service = \"c/out\""),
        ],
    );
    let stack = start(plan, StopFlag::new()).expect("stack starts");
    // `c` is ready once its service exists; its "publish" line follows its publisher.
    assert!(eventually(Duration::from_secs(2), || bench.events().len() == 5));
    assert_eq!(
        bench.event_names(),
        ["start a", "publish a", "start b", "start c", "publish c"],
        "each process starts once the one before is ready"
    );
    let pids: Vec<u32> = stack.pids().into_iter().map(|(_, pid)| pid).collect();
    assert_eq!(pids, bench.pids());
    assert_eq!(stack.namespace(), bench.namespace);
    assert!(!bench.services_left().is_empty());
    assert!(eventually(Duration::from_secs(2), || bench
        .events()
        .iter()
        .filter(|e| e.what == "publish")
        .count()
        == 2));
    let shm_ids = bench.shm_ids();
    assert_eq!(shm_ids.len(), 4, "two services, two publishers");
    assert_eq!(
        Bench::shm_files(&shm_ids).len(),
        4,
        "their files in /dev/shm"
    );

    let report = stack.stop().expect("a requested stop is a clean stop");
    let order: Vec<&str> = report.stopped.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(order, ["c", "b", "a"]);
    assert!(
        report
            .stopped
            .iter()
            .all(|c| c.how == ChildStop::Terminated && c.status.as_deref() == Some("exit 0"))
    );
    let stops: Vec<String> = bench
        .event_names()
        .into_iter()
        .filter(|e| e.starts_with("stop"))
        .collect();
    assert_eq!(stops, ["stop c", "stop b", "stop a"]);
    assert!(pids.iter().all(|&pid| !alive(pid)), "no child left");
    assert_eq!(
        bench.services_left(),
        Vec::<String>::new(),
        "no service of the namespace left"
    );
    assert_eq!(bench.nodes_of(&pids), 0, "no node of a child left");
    assert_eq!(
        Bench::shm_files(&shm_ids),
        Vec::<String>::new(),
        "nothing left in /dev/shm"
    );
}

#[test]
fn readiness_time_out_names_the_process_and_stops_the_others() {
    let bench = Bench::new("ready-timeout");
    bench.standin("a", "");
    bench.standin("slow", "publish = \"slow/out\"\npublish_after_s = 30.0");
    bench.standin("never-started", "");
    let plan = plan(
        &bench,
        &[
            bench.entry("a", "restart = \"never\"\nready_after_s = 0.2"),
            bench.entry(
                "slow",
                "restart = \"on-failure\"\nready_service = \"slow/out\"\nready_timeout_s = 0.3",
            ),
            bench.entry("never-started", "restart = \"never\"\nready_after_s = 0.0"),
        ],
    );
    let began = Instant::now();
    let error = start(plan, StopFlag::new()).expect_err("slow is never ready");
    let elapsed = began.elapsed();
    match &error {
        LaunchError::NotReady { process, after, .. } => {
            assert_eq!(process, "slow");
            assert_eq!(*after, Duration::from_millis(300));
        }
        other => panic!("expected NotReady, got {other:?}"),
    }
    assert!(error.to_string().contains("`slow`"), "{error}");
    assert!(
        elapsed >= Duration::from_millis(300) && elapsed < Duration::from_secs(5),
        "{elapsed:?}"
    );
    assert_eq!(
        bench.event_names(),
        ["start a", "start slow", "stop slow", "stop a"]
    );
    assert!(bench.pids().iter().all(|&pid| !alive(pid)));
}

#[test]
fn a_crashing_restartable_child_is_restarted_after_its_back_off() {
    let bench = Bench::new("restart");
    bench.standin("steady", "");
    // Crashes 0.1 s after each of its first two starts, then stays up.
    bench.standin(
        "camera",
        "publish = \"camera/frames\"\nexit_after_s = 0.1\nexit_code = 3\nexit_times = 2",
    );
    let plan = plan(
        &bench,
        &[
            bench.entry("steady", "restart = \"never\"\nready_after_s = 0.0"),
            bench.entry(
                "camera",
                "restart = \"on-failure\"\nrestart_backoff_s = 0.2\nmax_restarts = 3\nready_service = \"camera/frames\"",
            ),
        ],
    );
    let stack = start(plan, StopFlag::new()).expect("stack starts");
    assert!(
        eventually(Duration::from_secs(5), || stack.restarts("camera")
            == Some(2)
            && bench
                .events()
                .iter()
                .filter(|e| e.what == "publish" && e.name == "camera")
                .count()
                == 3),
        "restarted twice and ready again: {:?}",
        bench.event_names()
    );
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        stack.restarts("camera"),
        Some(2),
        "stays up after the crashes stop"
    );
    assert!(!stack.has_ended());
    // The back-off separates each crash from the next start.
    let events = bench.events();
    let camera: Vec<_> = events.iter().filter(|e| e.name == "camera").collect();
    let mut gaps = 0;
    for pair in camera.windows(2) {
        if pair[0].what == "exit" {
            assert_eq!(pair[1].what, "start", "{camera:?}");
            let gap_us = pair[1].micros - pair[0].micros;
            assert!(gap_us >= 200_000, "restart {gap_us} µs after the crash");
            gaps += 1;
        }
    }
    assert_eq!(gaps, 2);

    let camera_pid = stack
        .pids()
        .into_iter()
        .find(|(n, _)| n == "camera")
        .map(|(_, p)| p);
    let report = stack.stop().expect("clean stop");
    assert_eq!(report.stopped[0].name, "camera");
    assert_eq!(report.stopped[0].restarts, 2);
    assert!(!alive(camera_pid.expect("camera runs")));
    assert_eq!(bench.services_left(), Vec::<String>::new());
    assert_eq!(bench.nodes_of(&bench.pids()), 0);
}

#[test]
fn a_child_failing_beyond_its_restart_limit_stops_the_stack() {
    let bench = Bench::new("give-up");
    bench.standin("other", "");
    bench.standin("tracker", "exit_after_s = 0.05\nexit_code = 2");
    let plan = plan(
        &bench,
        &[
            bench.entry("other", "restart = \"never\"\nready_after_s = 0.0"),
            bench.entry(
                "tracker",
                "restart = \"on-failure\"\nrestart_backoff_s = 0.05\nmax_restarts = 2\nready_after_s = 0.0",
            ),
        ],
    );
    let stack = start(plan, StopFlag::new()).expect("stack starts");
    match stack.wait() {
        Err(LaunchError::GaveUp {
            process,
            restarts,
            status,
        }) => {
            assert_eq!(process, "tracker");
            assert_eq!(restarts, 2);
            assert_eq!(status, "exit 2");
        }
        other => panic!("expected GaveUp, got {other:?}"),
    }
    let starts = bench
        .event_names()
        .iter()
        .filter(|e| *e == "start tracker")
        .count();
    assert_eq!(starts, 3, "first start + 2 restarts");
    assert!(bench.event_names().contains(&"stop other".to_owned()));
    assert!(bench.pids().iter().all(|&pid| !alive(pid)));
}

#[test]
fn the_death_of_a_never_child_stops_everything_and_names_it() {
    let bench = Bench::new("never");
    bench.standin(
        "joints",
        "publish = \"joints/states\"\nexit_after_s = 0.4\nexit_code = 1",
    );
    bench.standin("camera", "");
    bench.standin("tracker", "");
    let plan = plan(
        &bench,
        &[
            bench.entry(
                "joints",
                "restart = \"never\"\nready_service = \"joints/states\"",
            ),
            bench.entry("camera", "restart = \"on-failure\"\nready_after_s = 0.0"),
            bench.entry("tracker", "restart = \"on-failure\"\nready_after_s = 0.0"),
        ],
    );
    let stack = start(plan, StopFlag::new()).expect("stack starts");
    let error = stack.wait().expect_err("joints died");
    match &error {
        LaunchError::Died { process, status } => {
            assert_eq!(process, "joints");
            assert_eq!(status, "exit 1");
        }
        other => panic!("expected Died, got {other:?}"),
    }
    assert!(error.to_string().contains("`joints`"), "{error}");
    let names = bench.event_names();
    assert_eq!(
        names
            .iter()
            .filter(|e| e.starts_with("start joints"))
            .count(),
        1,
        "never restarted"
    );
    let stops: Vec<&String> = names.iter().filter(|e| e.starts_with("stop")).collect();
    assert_eq!(stops, ["stop tracker", "stop camera"]);
    assert!(bench.pids().iter().all(|&pid| !alive(pid)));
    assert_eq!(bench.services_left(), Vec::<String>::new());
}

#[test]
fn a_child_exiting_cleanly_by_itself_stops_the_stack() {
    let bench = Bench::new("own-exit");
    bench.standin("camera", "exit_after_s = 0.2\nexit_code = 0");
    let plan = plan(
        &bench,
        &[bench.entry("camera", "restart = \"on-failure\"\nready_after_s = 0.0")],
    );
    let stack = start(plan, StopFlag::new()).expect("stack starts");
    assert!(matches!(
        stack.wait(),
        Err(LaunchError::ExitedOnItsOwn { process, .. }) if process == "camera"
    ));
}

#[test]
fn a_child_that_ignores_sigterm_is_killed_after_its_stop_time_out() {
    let bench = Bench::new("stubborn");
    bench.standin("stubborn", "ignore_sigterm = true");
    bench.standin("polite", "");
    let plan = plan(
        &bench,
        &[
            bench.entry("polite", "restart = \"never\"\nready_after_s = 0.0"),
            bench.entry(
                "stubborn",
                "restart = \"never\"\nready_after_s = 0.1\nstop_timeout_s = 0.3",
            ),
        ],
    );
    let stack = start(plan, StopFlag::new()).expect("stack starts");
    let began = Instant::now();
    let report = stack.stop().expect("stop");
    let elapsed = began.elapsed();
    assert_eq!(report.stopped[0].name, "stubborn");
    assert_eq!(report.stopped[0].how, ChildStop::Killed);
    assert_eq!(report.stopped[0].status.as_deref(), Some("signal 9"));
    assert_eq!(report.stopped[1].how, ChildStop::Terminated);
    assert!(
        elapsed >= Duration::from_millis(300) && elapsed < Duration::from_secs(3),
        "{elapsed:?}"
    );
    assert!(bench.pids().iter().all(|&pid| !alive(pid)));
}

#[test]
fn a_sigkilled_child_is_restarted_and_its_shared_memory_removed() {
    let bench = Bench::new("sigkill-child");
    bench.standin("camera", "publish = \"camera/frames\"");
    let plan = plan(
        &bench,
        &[bench.entry(
            "camera",
            "restart = \"on-failure\"\nrestart_backoff_s = 0.1\nready_service = \"camera/frames\"",
        )],
    );
    let stack = start(plan, StopFlag::new()).expect("stack starts");
    let first = stack.pids()[0].1;
    // Ready means the service exists with the camera's node; its publisher (and the port id
    // in the events file) follows a moment later.
    assert!(
        eventually(Duration::from_secs(2), || Bench::shm_files(
            &bench.shm_ids()
        )
        .len()
            == 2),
        "dynamic config and data segment in /dev/shm"
    );
    let shm_ids = bench.shm_ids();
    // SAFETY: kill has no memory-safety preconditions.
    unsafe {
        libc::kill(i32::try_from(first).expect("pid"), libc::SIGKILL);
    }
    assert!(eventually(Duration::from_secs(5), || stack
        .restarts("camera")
        == Some(1)
        && stack.pids().first().is_some_and(|(_, pid)| *pid != first)));
    assert!(
        eventually(Duration::from_secs(2), || bench.nodes_of(&[first]) == 0),
        "the dead node of the killed camera is removed"
    );
    // The killed camera's data segment and service went with its dead node (the restarted
    // camera created the service anew, under a new id).
    let left = |ids: &[u128]| Bench::shm_files(ids).len();
    assert!(
        eventually(Duration::from_secs(2), || left(&shm_ids) == 0),
        "{:?} of {shm_ids:?}; now {:?}",
        Bench::shm_files(&shm_ids),
        bench.shm_ids()
    );
    let shm_ids = [shm_ids, bench.shm_ids()].concat();
    stack.stop().expect("clean stop");
    assert_eq!(bench.services_left(), Vec::<String>::new());
    assert_eq!(bench.nodes_of(&bench.pids()), 0);
    assert_eq!(
        Bench::shm_files(&shm_ids),
        Vec::<String>::new(),
        "nothing left in /dev/shm"
    );
}

#[test]
fn a_stop_during_start_up_stops_what_was_started() {
    let bench = Bench::new("stop-early");
    bench.standin("a", "");
    bench.standin("slow", "publish = \"slow/out\"\npublish_after_s = 30.0");
    let plan = plan(
        &bench,
        &[
            bench.entry("a", "restart = \"never\"\nready_after_s = 0.2"),
            bench.entry("slow", "restart = \"never\"\nready_service = \"slow/out\""),
        ],
    );
    let stop = StopFlag::new();
    let stopper = stop.clone();
    let trigger = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(500));
        stopper.request();
    });
    assert!(matches!(start(plan, stop), Err(LaunchError::StopRequested)));
    trigger.join().expect("trigger");
    assert_eq!(
        bench.event_names(),
        ["start a", "start slow", "stop slow", "stop a"]
    );
}

#[test]
fn a_missing_binary_is_an_error_naming_it_before_anything_starts() {
    let bench = Bench::new("missing");
    bench.standin("a", "");
    let config = bench.config(&[
        bench.entry("a", "restart = \"never\"\nready_after_s = 0.0"),
        "[[process]]\nname = \"camera\"\nbinary = \"vservo-no-such-camera\"\nconfig = \"a.toml\"\nrestart = \"never\"\nready_after_s = 0.0\n".to_owned(),
    ]);
    let error = Plan::new(&config, &UpOptions::default()).expect_err("no such binary");
    assert!(
        matches!(&error, LaunchError::BinaryNotFound { process, binary, .. }
            if process == "camera" && binary == "vservo-no-such-camera"),
        "{error:?}"
    );
    assert!(
        error.to_string().contains("vservo-no-such-camera"),
        "{error}"
    );
    assert!(bench.events().is_empty(), "nothing started");
}

#[test]
fn dropping_the_stack_stops_it() {
    let bench = Bench::new("drop");
    bench.standin("a", "");
    bench.standin("b", "");
    let plan = plan(
        &bench,
        &[
            bench.entry("a", "restart = \"never\"\nready_after_s = 0.1"),
            bench.entry("b", "restart = \"never\"\nready_after_s = 0.1"),
        ],
    );
    let stack = start(plan, StopFlag::new()).expect("stack starts");
    let pids: Vec<u32> = stack.pids().into_iter().map(|(_, pid)| pid).collect();
    assert_eq!(pids.len(), 2);
    drop(stack);
    assert!(pids.iter().all(|&pid| !alive(pid)));
    let stops: Vec<String> = bench
        .event_names()
        .into_iter()
        .filter(|e| e.starts_with("stop"))
        .collect();
    assert_eq!(stops, ["stop b", "stop a"]);
}

#[test]
fn sim_selects_the_sim_only_processes_their_sim_binary_and_sim_config() {
    let bench = Bench::new("sim-plan");
    bench.standin("plant", "");
    bench.standin("camera", "");
    bench.standin("camera-sim", "");
    // The simulated cell's camera: another executable (here a link to the stand-in).
    let sim_camera = bench.dir.join("sim-camera");
    std::os::unix::fs::symlink(common::STANDIN, &sim_camera).expect("link the stand-in");
    let config = bench.config(&[
        bench.entry(
            "plant",
            "sim_only = true\nrestart = \"never\"\nready_after_s = 0.0",
        ),
        bench.entry(
            "camera",
            "sim_binary = \"./sim-camera\"\nsim_config = \"camera-sim.toml\"\n\
             restart = \"on-failure\"\nready_after_s = 0.0",
        ),
    ]);
    let real = Plan::new(&config, &UpOptions::default()).expect("plan");
    let names: Vec<&str> = real.processes.iter().map(|p| p.name()).collect();
    assert_eq!(names, ["camera"]);
    assert_eq!(real.processes[0].config, bench.dir.join("camera.toml"));
    assert_eq!(
        real.processes[0].executable,
        std::path::Path::new(common::STANDIN)
    );
    assert_eq!(real.namespace, bench.namespace);

    let sim = Plan::new(
        &config,
        &UpOptions {
            sim: true,
            namespace: Some("elsewhere".into()),
            bin_dir: None,
            set: Vec::new(),
            realtime: false,
        },
    )
    .expect("plan");
    let names: Vec<&str> = sim.processes.iter().map(|p| p.name()).collect();
    assert_eq!(names, ["plant", "camera"]);
    assert_eq!(sim.processes[1].config, bench.dir.join("camera-sim.toml"));
    assert_eq!(sim.processes[1].executable, bench.dir.join("./sim-camera"));
    assert_eq!(sim.namespace, "elsewhere");
}

#[test]
fn the_cell_and_the_overrides_reach_each_process_and_unknown_ones_are_refused() {
    let bench = Bench::new("overrides");
    bench.standin("plant", "");
    bench.standin("camera", "");
    let text = format!(
        "namespace = \"{}\"\ncell = \"cells/real.toml\"\nsim_cell = \"cells/sim.toml\"\n\n{}\n{}",
        bench.namespace,
        bench.entry(
            "plant",
            "restart = \"never\"\nready_after_s = 0.0\nrealtime_priority = 85"
        ),
        bench.entry("camera", "restart = \"never\"\nready_after_s = 0.0"),
    );
    let path = bench.dir.join("vservo.toml");
    std::fs::write(&path, &text).expect("write vservo.toml");
    let config = vservo_launcher::LauncherConfig::load(&path).expect("valid");
    let set = [
        "camera.source.stall_timeout_ms=500",
        "cell.bus.interface=vcan0",
    ]
    .iter()
    .map(|text| text.parse().unwrap())
    .collect();
    let plan = Plan::new(
        &config,
        &UpOptions {
            sim: true,
            set,
            ..UpOptions::default()
        },
    )
    .expect("plan");
    let [plant, camera] = &plan.processes[..] else {
        panic!("two processes");
    };
    assert_eq!(plant.cell, Some(bench.dir.join("cells/sim.toml")));
    let keys = |p: &vservo_launcher::PlannedProcess| -> Vec<String> {
        p.set.iter().map(|o| o.key.clone()).collect()
    };
    assert_eq!(keys(plant), ["cell.bus.interface"]);
    assert_eq!(
        keys(camera),
        ["source.stall_timeout_ms", "cell.bus.interface"]
    );
    let real = Plan::new(&config, &UpOptions::default()).expect("plan");
    assert_eq!(
        real.processes[0].cell,
        Some(bench.dir.join("cells/real.toml"))
    );

    let unknown = UpOptions {
        set: vec!["tracker.tracker.period_s=0.04".parse().unwrap()],
        ..UpOptions::default()
    };
    let error = Plan::new(&config, &unknown).expect_err("no process `tracker`");
    assert!(
        error.to_string().contains("tracker.tracker.period_s"),
        "{error}"
    );

    std::fs::write(&path, text.replace("name = \"plant\"", "name = \"cell\"")).unwrap();
    let error = vservo_launcher::LauncherConfig::load(&path).expect_err("a process named cell");
    assert!(error.to_string().contains("cell"), "{error}");
}

#[test]
fn bare_binary_names_are_found_in_the_bin_dir_then_on_path() {
    let bench = Bench::new("find");
    bench.standin("a", "");
    let standin = std::path::Path::new(common::STANDIN);
    let config = bench.config(&[
        "[[process]]\nname = \"a\"\nbinary = \"vservo-standin\"\nconfig = \"a.toml\"\nrestart = \"never\"\nready_after_s = 0.0\n".to_owned(),
    ]);
    let options = UpOptions {
        bin_dir: standin.parent().map(std::path::Path::to_owned),
        ..UpOptions::default()
    };
    let plan = Plan::new(&config, &options).expect("found in the bin dir");
    assert_eq!(plan.processes[0].executable, standin);

    let elsewhere = UpOptions {
        bin_dir: Some(bench.dir.to_path_buf()),
        ..UpOptions::default()
    };
    let error = Plan::new(&config, &elsewhere).expect_err("not in the bench folder nor on PATH");
    assert!(
        error.to_string().contains(&bench.dir.display().to_string()),
        "names where it looked: {error}"
    );

    std::fs::remove_file(bench.dir.join("a.toml")).expect("remove");
    let error = Plan::new(&config, &options).expect_err("config missing");
    assert!(
        matches!(&error, LaunchError::ChildConfigMissing { process, .. } if process == "a"),
        "{error:?}"
    );
}
