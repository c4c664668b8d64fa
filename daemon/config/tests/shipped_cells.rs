//! Every shipped cell description loads, and a typo or a wrong type in any of its files is
//! refused naming the file, the line and the key.

use std::path::{Path, PathBuf};

use vservo_config::{Cell, ConfigFileError};

fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config")
}

fn cells() -> Vec<PathBuf> {
    let mut cells: Vec<PathBuf> = std::fs::read_dir(config_dir().join("cells"))
        .unwrap()
        .map(|entry| entry.unwrap().path())
        .filter(|path| path.extension().is_some_and(|e| e == "toml"))
        .collect();
    cells.sort();
    cells
}

#[test]
fn every_shipped_cell_loads() {
    let names: Vec<String> = cells()
        .iter()
        .map(|path| path.file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["crs-a255", "crs-a465", "sim-a465"]);
    for path in cells() {
        let cell = Cell::load(&path, &[]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!(cell.joints.joints.len(), cell.arm().dof(), "{}", cell.name);
        assert_eq!(cell.holes.len(), 5);
        let simulated = path.ends_with("sim-a465.toml");
        assert_eq!(cell.sim.is_some(), simulated, "{}", cell.name);
    }
    let sim = Cell::load(&config_dir().join("cells/sim-a465.toml"), &[]).unwrap();
    let real = Cell::load(&config_dir().join("cells/crs-a465.toml"), &[]).unwrap();
    // The simulated cell is the real one on another bus.
    assert_eq!(sim.interface, "user:vservo-cell");
    assert_eq!(real.interface, "can0");
    assert_eq!(sim.joints.joints, real.joints.joints);
    assert_eq!(sim.camera, real.camera);
    // The limits are the robot file's.
    let waist = &real.joints.joints[0];
    assert_eq!(
        (waist.lower, waist.upper),
        (-175f64.to_radians(), 175f64.to_radians())
    );
}

/// The files a cell is made of: itself, what it is based on, its robot file.
fn files_of(cell: &Path) -> Vec<PathBuf> {
    let loaded = Cell::load(cell, &[]).unwrap();
    let mut files = vec![cell.to_owned(), loaded.robot_path.clone()];
    let text = std::fs::read_to_string(cell).unwrap();
    if let Some(line) = text.lines().find(|l| l.starts_with("based_on")) {
        let base = line.split('"').nth(1).unwrap();
        files.push(cell.parent().unwrap().join(base));
    }
    files
}

/// Loads `cell` with `file` (one of its files) replaced by `text` in a scratch copy of the
/// config tree.
fn load_with(cell: &Path, file: &Path, text: &str) -> ConfigFileError {
    let scratch = std::env::temp_dir().join(format!(
        "vservo-config-shipped-{}-{}",
        std::process::id(),
        file.file_stem().unwrap().to_string_lossy()
    ));
    let _ = std::fs::remove_dir_all(&scratch);
    for sub in ["cells", "robots"] {
        std::fs::create_dir_all(scratch.join(sub)).unwrap();
        for entry in std::fs::read_dir(config_dir().join(sub)).unwrap() {
            let entry = entry.unwrap();
            std::fs::copy(entry.path(), scratch.join(sub).join(entry.file_name())).unwrap();
        }
    }
    let relative = |path: &Path| {
        let path = std::fs::canonicalize(path).unwrap();
        let root = std::fs::canonicalize(config_dir()).unwrap();
        path.strip_prefix(&root).unwrap().to_owned()
    };
    std::fs::write(scratch.join(relative(file)), text).unwrap();
    let result = Cell::load(&scratch.join(relative(cell)), &[]);
    let _ = std::fs::remove_dir_all(&scratch);
    result.expect_err("a broken file must not load")
}

#[test]
fn an_unknown_key_or_a_wrong_type_in_any_file_names_the_file_line_and_key() {
    for cell in cells() {
        for file in files_of(&cell) {
            let text = std::fs::read_to_string(&file).unwrap();
            let name = file.file_name().unwrap().to_string_lossy().into_owned();
            let lines = text.lines().count();
            // A typo as the file's last key: after its last table header.
            let typo = format!("{text}\ncycle_msec = 10\n");
            let error = load_with(&cell, &file, &typo);
            let message = error.to_string();
            assert!(
                matches!(error, ConfigFileError::Key { line: Some(line), .. } if line == lines + 2),
                "{}: {message}",
                cell.display()
            );
            assert!(
                message.contains(&name) && message.contains("cycle_msec"),
                "{message}"
            );
            // A wrong type: the first number made a string (numbers, unlike names, are not
            // set again by the files based on this one).
            let (line, broken) = text
                .lines()
                .enumerate()
                .find_map(|(i, line)| {
                    let (key, value) = line.split_once(" = ")?;
                    if key.starts_with('#') || key.contains('[') {
                        return None;
                    }
                    value.split('#').next()?.trim().parse::<f64>().ok()?;
                    let broken = format!("{key} = \"ten\"");
                    Some((i + 1, text.replacen(line, &broken, 1)))
                })
                .unwrap();
            let error = load_with(&cell, &file, &broken);
            let message = error.to_string();
            assert!(
                matches!(error, ConfigFileError::Key { line: Some(at), .. } if at == line),
                "{} ({name} line {line}): {message}",
                cell.display()
            );
            assert!(message.contains(&name), "{message}");
        }
    }
}

#[test]
fn overrides_change_a_cell_without_a_copy() {
    let path = config_dir().join("cells/sim-a465.toml");
    let overrides = [
        "bus.interface=vcan0".parse().unwrap(),
        "drives.cycle_ms=40".parse().unwrap(),
        "sim.rate_hz=25".parse().unwrap(),
    ];
    let cell = Cell::load(&path, &overrides).unwrap();
    assert_eq!(cell.interface, "vcan0");
    assert_eq!(cell.joints.cycle_ms, 40);
    assert_eq!(cell.sim.unwrap().rate_hz, 25.0);
    let error = Cell::load(&path, &["drives.cycle_ms=0".parse().unwrap()])
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("--set \"drives.cycle_ms=0\"") && error.contains("drives.cycle_ms"),
        "{error}"
    );
}

/// Where each key of the physical cell is written in `config/` (the offline scenarios, which
/// describe experiments with cameras of their own, aside): every such key in one file only.
#[test]
fn every_value_of_the_physical_cell_is_written_once() {
    let mut files = Vec::new();
    let mut stack = vec![config_dir()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                if !path.ends_with("scenarios") {
                    stack.push(path);
                }
            } else if path.extension().is_some_and(|e| e == "toml") {
                files.push(path);
            }
        }
    }
    let written_in = |key: &str| -> Vec<String> {
        let mut found: Vec<String> = files
            .iter()
            .filter(|path| {
                std::fs::read_to_string(path).unwrap().lines().any(|line| {
                    let line = line.trim_start();
                    line.starts_with(&format!("{key} =")) || line == format!("[{key}]")
                })
            })
            .map(|path| {
                path.strip_prefix(config_dir())
                    .unwrap()
                    .display()
                    .to_string()
            })
            .collect();
        found.sort();
        found
    };
    for key in [
        "focal_length",
        "pixel_pitch",
        "resolution",
        "principal_point",
        "distortion",
        "hand_eye",
        "cycle_ms",
    ] {
        assert_eq!(written_in(key), ["cells/crs-a465.toml"], "{key}");
    }
    // Limits: each robot's own file.
    for key in ["lower", "upper", "max_velocity"] {
        assert_eq!(
            written_in(key),
            ["robots/crs-a255.toml", "robots/crs-a465.toml"],
            "{key}"
        );
    }
    // The amplifiers: each arm's cell.
    assert_eq!(
        written_in("counts_per_rad"),
        ["cells/crs-a255.toml", "cells/crs-a465.toml"]
    );
    // The bus: the real cell's, and the simulated cell's own.
    assert_eq!(
        written_in("interface"),
        ["cells/crs-a465.toml", "cells/sim-a465.toml"]
    );
}
