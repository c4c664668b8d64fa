//! Kinematics of the shipped CRS arms: Jacobian against finite differences, hand-computed
//! forward kinematics, damped least squares, and the chapter's start pose.

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use vservo_math::robot::{
    Damping, IkOptions, Jacobian, JointVector, MAX_JOINTS, RobotConfig, RobotModel, Screw,
    SerialArm, conditioning, damped_least_squares, end_effector_screw_to_base,
};

const A255_TOML: &str = include_str!("../../../config/robots/crs-a255.toml");
const A465_TOML: &str = include_str!("../../../config/robots/crs-a465.toml");
const FREE_TOML: &str = include_str!("../../../config/robots/free.toml");

/// Start joints quoted in the robot files' comments (elbow up, tool down, x_E radial).
const A255_START: [f64; 5] = [
    -0.0797818382,
    -0.4549422506,
    -0.0712258099,
    0.5261680605,
    0.0,
];
const A465_START: [f64; 6] = [
    -0.0797818382,
    -0.3406548877,
    -0.4620178002,
    0.0,
    0.8026726879,
    0.0,
];

fn arm(text: &str) -> SerialArm {
    let config: RobotConfig = toml::from_str(text).expect("robot file parses");
    match config.validate().expect("robot file validates").model {
        RobotModel::Arm(arm) => arm,
        RobotModel::Free => panic!("expected an arm"),
    }
}

fn a255() -> SerialArm {
    arm(A255_TOML)
}

fn a465() -> SerialArm {
    arm(A465_TOML)
}

fn joints(values: &[f64]) -> JointVector {
    let mut q = JointVector::zeros();
    q.rows_mut(0, values.len()).copy_from_slice(values);
    q
}

/// The chapter's start pose: flange 30 cm above the object, z_E straight down and x_E along
/// the arm's radial direction at that point.
fn chapter_start_pose() -> Isometry3<f64> {
    let q1 = (-2.64_f64).atan2(33.02);
    Isometry3::from_parts(
        Translation3::new(33.02, -2.64, 30.38),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q1)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI),
    )
}

/// Deterministic pseudo-random numbers (xorshift), so the tests need no extra crate.
struct Rng(u64);

impl Rng {
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        lo + (hi - lo) * ((self.0 >> 11) as f64 / (1u64 << 53) as f64)
    }

    /// A configuration inside the joint limits (shrunk by 10 % to stay off the stops).
    fn configuration(&mut self, arm: &SerialArm) -> JointVector {
        let mut q = JointVector::zeros();
        for i in 0..arm.dof() {
            let l = arm.limits().get(i).unwrap();
            let margin = 0.1 * (l.upper - l.lower);
            q[i] = self.uniform(l.lower + margin, l.upper - margin);
        }
        q
    }

    fn screw(&mut self, linear: f64, angular: f64) -> Screw {
        Screw::new(
            self.uniform(-linear, linear),
            self.uniform(-linear, linear),
            self.uniform(-linear, linear),
            self.uniform(-angular, angular),
            self.uniform(-angular, angular),
            self.uniform(-angular, angular),
        )
    }
}

fn finite_difference_jacobian(arm: &SerialArm, q: &JointVector) -> Jacobian {
    let h = 1e-6;
    let mut j = Jacobian::zeros();
    for i in 0..arm.dof() {
        let mut qp = *q;
        let mut qm = *q;
        qp[i] += h;
        qm[i] -= h;
        let tp = arm.forward_kinematics(&qp);
        let tm = arm.forward_kinematics(&qm);
        let linear = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
        // Base-frame angular velocity: R(q+h)·R(q−h)ᵀ = exp([ω]·2h).
        let angular = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&linear);
        j.fixed_view_mut::<3, 1>(3, i).copy_from(&angular);
    }
    j
}

fn check_jacobian_against_finite_differences(arm: &SerialArm, seed: u64) {
    let mut rng = Rng(seed);
    for _ in 0..50 {
        let q = rng.configuration(arm);
        let analytic = arm.jacobian(&q);
        let numeric = finite_difference_jacobian(arm, &q);
        let linear_err = (analytic.fixed_rows::<3>(0) - numeric.fixed_rows::<3>(0)).amax();
        let angular_err = (analytic.fixed_rows::<3>(3) - numeric.fixed_rows::<3>(3)).amax();
        assert!(
            linear_err < 1e-6,
            "linear part off by {linear_err} at {q:?}"
        );
        assert!(
            angular_err < 1e-8,
            "angular part off by {angular_err} at {q:?}"
        );
        for c in arm.dof()..MAX_JOINTS {
            assert!(analytic.column(c).iter().all(|&v| v == 0.0));
        }
    }
}

#[test]
fn jacobian_matches_finite_differences_a255() {
    check_jacobian_against_finite_differences(&a255(), 0x255);
}

#[test]
fn jacobian_matches_finite_differences_a465() {
    check_jacobian_against_finite_differences(&a465(), 0x465);
}

#[test]
fn jacobian_with_base_and_flange_offsets_matches_finite_differences() {
    let base = Isometry3::from_parts(
        Translation3::new(5.0, -3.0, 2.0),
        UnitQuaternion::from_euler_angles(0.1, -0.2, 0.7),
    );
    let flange = Isometry3::from_parts(
        Translation3::new(1.0, 2.0, 8.0),
        UnitQuaternion::from_euler_angles(-0.3, 0.4, 0.2),
    );
    let arm = a465().with_base(base).with_flange(flange);
    check_jacobian_against_finite_differences(&arm, 7);
}

fn assert_pose(t: &Isometry3<f64>, position: [f64; 3], rotation: Matrix3<f64>) {
    let p = Vector3::from(position);
    assert!(
        (t.translation.vector - p).norm() < 1e-9,
        "position {} vs {p}",
        t.translation.vector
    );
    let r = t.rotation.to_rotation_matrix().into_inner();
    assert!((r - rotation).amax() < 1e-12, "rotation {r} vs {rotation}");
}

/// Tool pointing down, flange x along base x: Rx(π).
fn tool_down() -> Matrix3<f64> {
    Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0)
}

#[test]
fn forward_kinematics_matches_hand_computed_geometry_a255() {
    let arm = a255();
    // Zero: shoulder at 25.4 cm, upper arm up to 50.8, forearm 25.4 forward, 5.08 tool down.
    assert_pose(
        &arm.forward_kinematics(&JointVector::zeros()),
        [25.4, 0.0, 45.72],
        tool_down(),
    );
    // Waist +90°: the same posture turned to face +Y; flange x follows to +Y.
    let turned = Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0);
    assert_pose(
        &arm.forward_kinematics(&joints(&[FRAC_PI_2, 0.0, 0.0, 0.0, 0.0])),
        [0.0, 25.4, 45.72],
        turned,
    );
    // Upper arm forward horizontal, forearm hanging down, tool pointing back along −X.
    let back = Matrix3::new(0.0, 0.0, -1.0, 0.0, -1.0, 0.0, -1.0, 0.0, 0.0);
    assert_pose(
        &arm.forward_kinematics(&joints(&[0.0, -FRAC_PI_2, 0.0, 0.0, 0.0])),
        [25.4 - 5.08, 0.0, 0.0],
        back,
    );
}

#[test]
fn forward_kinematics_matches_hand_computed_geometry_a465() {
    let arm = a465();
    // Zero: shoulder 33.02, elbow 63.5, wrist centre 33.02 forward, flange 7.62 below it.
    assert_pose(
        &arm.forward_kinematics(&JointVector::zeros()),
        [33.02, 0.0, 55.88],
        tool_down(),
    );
    // Wrist pitch +90°: tool points forward along +X from the wrist centre.
    let forward = Matrix3::new(0.0, 0.0, 1.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0);
    assert_pose(
        &arm.forward_kinematics(&joints(&[0.0, 0.0, 0.0, 0.0, FRAC_PI_2, 0.0])),
        [40.64, 0.0, 63.5],
        forward,
    );
    // Forearm roll by π with the wrist at zero flips the tool to point straight up; the flange
    // x-axis (along the forearm) stays, y and z turn over: the identity orientation.
    assert_pose(
        &arm.forward_kinematics(&joints(&[0.0, 0.0, 0.0, PI, 0.0, 0.0])),
        [33.02, 0.0, 71.12],
        Matrix3::identity(),
    );
}

#[test]
fn dls_reproduces_an_achievable_screw_on_the_6_axis_arm() {
    let arm = a465();
    let mut rng = Rng(42);
    let period = 0.01;
    let mut tested = 0;
    while tested < 20 {
        let q = rng.configuration(&arm);
        let (t_be, j) = arm.forward_kinematics_and_jacobian(&q);
        if conditioning(&j, 6).sigma_min < 0.2 {
            continue; // keep clear of the damped zone: this checks the exact solve
        }
        let screw_e = rng.screw(10.0, 0.5);
        let sol = arm
            .increment_from_end_effector_screw(&q, &screw_e, period)
            .unwrap();
        assert_eq!(sol.mu, 0.0);
        let achieved = j * sol.dq;
        let wanted = end_effector_screw_to_base(&t_be.rotation, &screw_e) * period;
        assert!(
            (achieved - wanted).amax() < 1e-10,
            "residual {}",
            (achieved - wanted).amax()
        );
        // The base-frame variant gives the same increments.
        let base = arm
            .increment_from_base_screw(&q, &(wanted / period), period)
            .unwrap();
        assert!((base.dq - sol.dq).amax() < 1e-12);
        tested += 1;
    }
}

#[test]
fn dls_gives_the_least_squares_motion_on_the_5_axis_arm() {
    let arm = a255();
    let mut rng = Rng(5);
    let period = 0.01;
    let mut tested = 0;
    while tested < 20 {
        let q = rng.configuration(&arm);
        let (t_be, j) = arm.forward_kinematics_and_jacobian(&q);
        if conditioning(&j, 5).sigma_min < 0.2 {
            continue;
        }
        let screw_e = rng.screw(10.0, 0.5);
        let wanted = end_effector_screw_to_base(&t_be.rotation, &screw_e) * period;
        let sol = arm
            .increment_from_end_effector_screw(&q, &screw_e, period)
            .unwrap();
        assert_eq!(sol.dq[5], 0.0);
        // Least squares ⇔ the residual is orthogonal to every joint's column (normal equations).
        let residual = wanted - j * sol.dq;
        let normal = j.transpose() * residual;
        assert!(
            normal.amax() < 1e-9 * wanted.norm().max(1.0),
            "Jᵀr = {normal}"
        );
        // A random 6-D screw is generally not achievable with 5 joints.
        assert!(residual.norm() > 1e-6);
        // And no other increment does better: perturbing the solution only increases the error.
        for k in 0..5 {
            let mut other = sol.dq;
            other[k] += 1e-4;
            assert!((wanted - j * other).norm() >= residual.norm());
        }
        tested += 1;
    }
}

#[test]
fn damping_bounds_the_increment_at_a_wrist_singularity() {
    // A465 with q5 = π/2: the tool points along the forearm, joints 4 and 6 are aligned.
    let arm = a465();
    let q = joints(&[0.0, -0.3, -0.4, 0.0, FRAC_PI_2, 0.0]);
    let j = arm.jacobian(&q);
    let c = conditioning(&j, 6);
    assert!(c.sigma_min < 1e-12 && c.condition_number > 1e10);
    assert!(c.manipulability < 1e-9);
    // Undamped: singular. Damped (the file's adaptive damping): finite, bounded increments.
    let s = Screw::new(0.0, 0.0, 0.0, 0.0, 0.1, 0.0) * 0.01;
    assert!(damped_least_squares(&j, 6, &s, &Damping::Constant(0.0)).is_err());
    let sol = arm
        .increment_from_base_screw(&q, &(s / 0.01), 0.01)
        .unwrap();
    assert!(sol.mu > 0.0);
    assert!(sol.dq.norm() <= s.norm() / (2.0 * sol.mu) + 1e-12);
}

#[test]
fn chapter_start_pose_a255() {
    let arm = a255();
    let q = joints(&A255_START);
    let target = chapter_start_pose();
    let t = arm.forward_kinematics(&q);
    assert!((t.translation.vector - target.translation.vector).norm() < 1e-8);
    assert!(t.rotation.angle_to(&target.rotation) < 1e-9);
    // Camera z-axis straight down.
    assert!((t.rotation * Vector3::z() + Vector3::z()).norm() < 1e-9);
    arm.limits()
        .check_position(&q)
        .expect("start inside the joint limits");
    // The iterative IK from the zero posture lands on the same elbow-up solution.
    let solved = arm.inverse_kinematics(&target, &JointVector::zeros(), &IkOptions::default());
    assert!((solved.unwrap() - q).amax() < 1e-9);
}

#[test]
fn chapter_start_pose_a465() {
    let arm = a465();
    let q = joints(&A465_START);
    let target = chapter_start_pose();
    let t = arm.forward_kinematics(&q);
    assert!((t.translation.vector - target.translation.vector).norm() < 1e-8);
    assert!(t.rotation.angle_to(&target.rotation) < 1e-9);
    arm.limits()
        .check_position(&q)
        .expect("start inside the joint limits");
    let solved = arm.inverse_kinematics(&target, &JointVector::zeros(), &IkOptions::default());
    assert!((solved.unwrap() - q).amax() < 1e-9);
    // Both arms put the camera at the same pose, so scenarios are arm-independent.
    let a255_pose = a255().forward_kinematics(&joints(&A255_START));
    assert!(a255_pose.rotation.angle_to(&t.rotation) < 1e-9);
}

#[test]
fn a255_start_cannot_rotate_about_flange_x_but_reproduces_the_rest() {
    let arm = a255();
    let q = joints(&A255_START);
    let (t_be, j) = arm.forward_kinematics_and_jacobian(&q);
    let period = 0.01;

    // The one screw direction the 5 joints cannot make: the left null vector of J.
    let svd = j.svd(true, false);
    let u = svd.u.unwrap();
    let k = (0..6)
        .min_by(|&a, &b| svd.singular_values[a].total_cmp(&svd.singular_values[b]))
        .unwrap();
    let null_b = u.column(k).into_owned();
    let r_eb = t_be.rotation.inverse();
    let null_v = r_eb * Vector3::new(null_b[0], null_b[1], null_b[2]);
    let null_w = r_eb * Vector3::new(null_b[3], null_b[4], null_b[5]);
    assert!(
        null_v.norm() < 1e-9,
        "the missing motion is a pure rotation"
    );
    assert!(
        (null_w.x.abs() - 1.0).abs() < 1e-9,
        "about the flange x-axis: {null_w}"
    );

    // Translations and rotations about y_E and z_E (the scenario's goal) are reproduced.
    let achievable = [
        Screw::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        Screw::new(0.0, 1.0, 0.0, 0.0, 0.0, 0.0),
        Screw::new(0.0, 0.0, 1.0, 0.0, 0.0, 0.0),
        Screw::new(0.0, 0.0, 0.0, 0.0, 0.3, 0.0),
        Screw::new(0.0, 0.0, 0.0, 0.0, 0.0, -0.3),
        Screw::new(0.5, -0.5, 5.0, 0.0, 0.3, -0.3),
    ];
    for screw_e in achievable {
        let sol = arm
            .increment_from_end_effector_screw(&q, &screw_e, period)
            .unwrap();
        let wanted = end_effector_screw_to_base(&t_be.rotation, &screw_e) * period;
        assert!(
            (j * sol.dq - wanted).amax() < 1e-10,
            "{screw_e} not reproduced"
        );
        // The real motion after the increment matches the commanded one to second order.
        let moved = arm.forward_kinematics(&(q + sol.dq));
        let expected = t_be
            * Isometry3::from_parts(
                Translation3::from(screw_e.fixed_rows::<3>(0).into_owned() * period),
                UnitQuaternion::from_scaled_axis(screw_e.fixed_rows::<3>(3).into_owned() * period),
            );
        assert!((moved.translation.vector - expected.translation.vector).norm() < 1e-3);
        assert!(moved.rotation.angle_to(&expected.rotation) < 1e-4);
    }

    // A rotation about x_E produces (almost) nothing of it.
    let about_x = Screw::new(0.0, 0.0, 0.0, 0.3, 0.0, 0.0);
    let sol = arm
        .increment_from_end_effector_screw(&q, &about_x, period)
        .unwrap();
    let achieved = j * sol.dq;
    let w_e = r_eb * Vector3::new(achieved[3], achieved[4], achieved[5]);
    assert!(w_e.x.abs() < 1e-9 * period);
}

#[test]
fn shipped_robot_files_parse_and_validate() {
    let a255 = a255();
    assert_eq!(a255.dof(), 5);
    assert_eq!(a255.lag().time_constant_s(), 0.02);
    assert_eq!(
        *a255.damping(),
        Damping::Adaptive {
            max: 0.05,
            threshold: 0.05
        }
    );
    let a465 = a465();
    assert_eq!(a465.dof(), 6);
    let free: RobotConfig = toml::from_str(FREE_TOML).unwrap();
    assert_eq!(free.validate().unwrap().model, RobotModel::Free);
}

#[test]
fn start_poses_are_well_conditioned() {
    for (arm, q) in [(a255(), joints(&A255_START)), (a465(), joints(&A465_START))] {
        let c = conditioning(&arm.jacobian(&q), arm.dof());
        // Far above the damping threshold: the controller's increments are exact there.
        assert!(c.sigma_min > 0.2, "sigma_min {}", c.sigma_min);
        assert!(c.condition_number.is_finite());
    }
}

/// The camera/end-effector screw conversions (moved here from vservo-sim) move the camera
/// rigidly with the end-effector, and the two directions invert each other.
#[test]
fn camera_and_end_effector_screws_describe_the_same_rigid_motion() {
    use vservo_math::pose::{exp_twist, isometry_from_pose_vector};
    use vservo_math::robot::{
        base_screw_to_end_effector, camera_screw_to_end_effector, end_effector_screw_to_camera,
    };
    let hand_eye =
        isometry_from_pose_vector(&nalgebra::Vector6::new(2.0, -1.0, 5.0, 0.3, -0.2, 0.1));
    let screw_c = Screw::new(1.0, 2.0, -0.5, 0.2, -0.4, 0.3);
    let screw_e = camera_screw_to_end_effector(&hand_eye, &screw_c);
    let dt = 0.01;
    let via_e = exp_twist(&screw_e, dt) * hand_eye;
    let direct = hand_eye * exp_twist(&screw_c, dt);
    assert!((via_e.translation.vector - direct.translation.vector).norm() < 1e-9);
    assert!(via_e.rotation.angle_to(&direct.rotation) < 1e-9);
    let back = end_effector_screw_to_camera(&hand_eye, &screw_e);
    assert!((back - screw_c).norm() < 1e-12);
    let r_be = UnitQuaternion::from_euler_angles(0.4, -0.7, 1.1);
    let round = base_screw_to_end_effector(&r_be, &end_effector_screw_to_base(&r_be, &screw_e));
    assert!((round - screw_e).norm() < 1e-12);
}
