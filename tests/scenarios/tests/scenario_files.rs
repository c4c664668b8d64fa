//! Bad scenario files give errors that name the file and the key, and nothing runs.

use std::path::Path;
use vservo_scenario_tests::scenarios_dir;
use vservo_sim::scenario::Scenario;
use vservo_test_support::ScratchDir;

fn seed_text() -> String {
    std::fs::read_to_string(scenarios_dir().join("seed-general.toml")).unwrap()
}

fn error_of(text: &str) -> String {
    Scenario::parse(text, Path::new("bad.toml"))
        .expect_err("must be rejected")
        .to_string()
}

#[test]
fn every_shipped_scenario_loads() {
    let mut count = 0;
    for entry in std::fs::read_dir(scenarios_dir()).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"));
            count += 1;
        }
    }
    assert!(count >= 6, "{count} scenarios");
}

#[test]
fn an_unknown_key_is_named() {
    let text = seed_text().replace(
        "focal_length = 1.723",
        "focal_length = 1.723\nfocal_lenght = 1.7",
    );
    let e = error_of(&text);
    assert!(e.contains("bad.toml") && e.contains("focal_lenght"), "{e}");
    let text = seed_text() + "\n[gains]\nk = 1\n";
    assert!(error_of(&text).contains("gains"));
}

#[test]
fn a_missing_required_key_is_named() {
    let text = seed_text().replace("rate_hz = 100.0\n", "");
    let e = error_of(&text);
    assert!(e.contains("bad.toml") && e.contains("rate_hz"), "{e}");
    let text = seed_text().replace("seed = 1\n", "");
    assert!(error_of(&text).contains("seed"));
}

#[test]
fn bad_values_name_their_field() {
    let cases = [
        ("rate_hz = 100.0", "rate_hz = 0.0", "rate_hz"),
        (
            "focal_length = 1.723",
            "focal_length = -1.0",
            "camera.focal_length",
        ),
        (
            "pose = [0.0, 0.0, 30.0, 0.0, 0.0, 0.0]",
            "pose = [0.0, 0.0, -3.0, 0.0, 0.0, 0.0]",
            "start.pose",
        ),
        (
            "pixel_sigma = 0.2",
            "pixel_sigma = -0.2",
            "noise.pixel_sigma",
        ),
        (
            "resolution = [128, 128]",
            "resolution = [0, 128]",
            "camera.resolution",
        ),
        (
            "points = [[5.0, 5.0, 0.0], [5.0, -5.0, 0.0], [-5.0, 5.0, 0.0], [-5.0, -5.0, 0.0], [0.0, 0.0, 3.0]]",
            "points = [[5.0, 5.0, 0.0], [5.0, -5.0, 0.0], [-5.0, 5.0, 0.0]]",
            "object.points",
        ),
        (
            "model = \"free\"",
            "model = \"crs-a255\"",
            "robot.joints_start",
        ),
    ];
    for (from, to, field) in cases {
        let text = seed_text().replacen(from, to, 1);
        assert_ne!(text, seed_text(), "{from}");
        let e = error_of(&text);
        assert!(e.contains("bad.toml") && e.contains(field), "{field}: {e}");
    }
}

#[test]
fn a_bad_robot_file_is_named_with_its_key() {
    let dir = ScratchDir::new("scenarios", "robot");
    std::fs::create_dir_all(dir.join("scenarios")).unwrap();
    std::fs::create_dir_all(dir.join("robots")).unwrap();
    let robot = std::fs::read_to_string(scenarios_dir().join("../robots/crs-a255.toml"))
        .unwrap()
        .replacen("upper = 0.3490658503988659", "upper = -2.0", 1);
    std::fs::write(dir.join("robots/crs-a255.toml"), robot).unwrap();
    let scenario_text = std::fs::read_to_string(scenarios_dir().join("a255-general.toml")).unwrap();
    let path = dir.join("scenarios/a255-general.toml");
    std::fs::write(&path, scenario_text).unwrap();
    let scenario = Scenario::load(&path).unwrap();
    let e = vservo_sim::runner::run(&scenario, vservo_math::servo::LawKind::Pbvs)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("crs-a255.toml") && e.contains("joints[1].upper"),
        "{e}"
    );
    // A start outside the joint limits is refused before anything moves.
    std::fs::copy(
        scenarios_dir().join("../robots/crs-a255.toml"),
        dir.join("robots/crs-a255.toml"),
    )
    .unwrap();
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replacen("-0.4549422506", "-2.5", 1);
    std::fs::write(&path, text).unwrap();
    let scenario = Scenario::load(&path).unwrap();
    let e = vservo_sim::runner::run(&scenario, vservo_math::servo::LawKind::Pbvs)
        .unwrap_err()
        .to_string();
    assert!(e.contains("robot.joints_start"), "{e}");
}
