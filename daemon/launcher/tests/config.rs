//! vservo.toml: the shipped file for the simulated A465 cell, and errors that name the key.

use std::path::Path;
use std::time::Duration;

use vservo_launcher::{BinarySpec, LauncherConfig, Readiness, RestartPolicy};

fn shipped() -> LauncherConfig {
    LauncherConfig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/vservo.toml"))
        .expect("config/vservo.toml is valid")
}

#[test]
fn the_shipped_configuration_starts_the_cell_in_data_flow_order() {
    let config = shipped();
    assert_eq!(config.namespace, "vservo");
    let names: Vec<&str> = config.processes.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(
        names,
        ["sim-cell", "joints", "camera", "tracker", "controller"]
    );
    let binaries: Vec<BinarySpec> = config.processes.iter().map(|p| p.binary.clone()).collect();
    assert_eq!(
        binaries,
        [
            "vservo-sim-cell",
            "vservo-joints",
            "vservo-camera",
            "vservo-tracker",
            "vservo-controller"
        ]
        .map(|b| BinarySpec::Name(b.into()))
    );
    for process in &config.processes {
        let expected = match process.name.as_str() {
            // Neither may ever come back by itself.
            "sim-cell" | "joints" => RestartPolicy::Never,
            _ => RestartPolicy::OnFailure,
        };
        assert_eq!(process.restart, expected, "{}", process.name);
        assert!(
            matches!(process.ready, Readiness::Service(_)),
            "{}",
            process.name
        );
    }
    assert!(config.processes[0].sim_only);
    assert!(config.processes[1..].iter().all(|p| !p.sim_only));
    let camera = &config.processes[2];
    assert!(camera.config_for(false).ends_with("config/camera.toml"));
    assert!(camera.config_for(true).ends_with("config/camera-sim.toml"));
    // The production camera has no renderer in it: --sim starts the simulated cell's camera.
    assert_eq!(
        camera.binary_for(false),
        &BinarySpec::Name("vservo-camera".into())
    );
    assert_eq!(
        camera.binary_for(true),
        &BinarySpec::Name("vservo-sim-camera".into())
    );
    for process in config.processes.iter().filter(|p| p.name != "camera") {
        assert_eq!(process.sim_binary, None, "{}", process.name);
    }
    let cell = &config.processes[0];
    assert!(cell.config_for(true).ends_with("config/sim-cell.toml"));
    assert!(
        config
            .cell_for(false)
            .unwrap()
            .ends_with("config/cells/crs-a465.toml")
    );
    assert!(
        config
            .cell_for(true)
            .unwrap()
            .ends_with("config/cells/sim-a465.toml")
    );
    assert_eq!(camera.max_restarts, 3);
    assert_eq!(camera.restart_backoff, Duration::from_secs(1));
}

#[test]
fn errors_name_the_file_and_the_key() {
    let path = Path::new("/etc/vservo/vservo.toml");
    let entry = |extra: &str| {
        format!(
            "namespace = \"x\"\n[[process]]\nname = \"camera\"\nbinary = \"vservo-camera\"\n\
             config = \"camera.toml\"\nrestart = \"on-failure\"\n{extra}\n"
        )
    };
    let cases = [
        (entry(""), "process[0].ready_service"),
        (
            entry("ready_service = \"camera/frames\"\nready_after_s = 1.0"),
            "process[0].ready_service",
        ),
        (
            entry("ready_after_s = 0.5\nstop_timeout_s = -1.0"),
            "process[0].stop_timeout_s",
        ),
        (
            entry("ready_after_s = 0.5\nrestart_backof_s = 1.0"),
            "restart_backof_s",
        ),
        (
            entry("ready_after_s = 0.5").replace("on-failure", "always"),
            "always",
        ),
        (
            entry("ready_after_s = 0.5").replace("namespace = \"x\"", "namespace = \"\""),
            "namespace",
        ),
        (
            entry("ready_after_s = 0.5\nsim_binary = \"\""),
            "process[0].sim_binary",
        ),
        (
            entry("ready_after_s = 0.5\nsim_only = true\nsim_binary = \"vservo-sim-camera\""),
            "process[0].sim_binary",
        ),
    ];
    for (text, key) in cases {
        let error = LauncherConfig::parse(&text, path)
            .expect_err(key)
            .to_string();
        assert!(
            error.contains("vservo.toml") && error.contains(key),
            "{key}: {error}"
        );
    }
    let twice = format!(
        "{}{}",
        entry("ready_after_s = 0.5"),
        entry("ready_after_s = 0.5").replace("namespace = \"x\"\n", "")
    );
    let error = LauncherConfig::parse(&twice, path)
        .expect_err("duplicate")
        .to_string();
    assert!(
        error.contains("process[1].name") && error.contains("twice"),
        "{error}"
    );
}

#[test]
fn relative_binary_and_config_paths_are_relative_to_the_file() {
    let text = "namespace = \"x\"\n[[process]]\nname = \"a\"\nbinary = \"bin/a\"\n\
                config = \"a.toml\"\nrestart = \"never\"\nready_after_s = 0.0\n";
    let config = LauncherConfig::parse(text, Path::new("/opt/cell/vservo.toml")).expect("valid");
    assert_eq!(
        config.processes[0].binary,
        BinarySpec::Path("/opt/cell/bin/a".into())
    );
    assert_eq!(config.processes[0].config, Path::new("/opt/cell/a.toml"));
    let with_sim = text.replace(
        "binary = \"bin/a\"\n",
        "binary = \"bin/a\"\nsim_binary = \"bin/a-sim\"\n",
    );
    let config =
        LauncherConfig::parse(&with_sim, Path::new("/opt/cell/vservo.toml")).expect("valid");
    assert_eq!(
        config.processes[0].binary_for(true),
        &BinarySpec::Path("/opt/cell/bin/a-sim".into())
    );
    assert_eq!(
        config.processes[0].binary_for(false),
        &BinarySpec::Path("/opt/cell/bin/a".into())
    );
}
