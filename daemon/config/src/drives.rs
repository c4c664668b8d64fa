//! The joint interface of a cell (its `[drives]`): the bus cycle, time-outs, heartbeats, the
//! set-point stream and per joint its amplifier's node id, scale and offset, with the joint's
//! limits from the robot file. Validation names the joint and key of a bad value.

use std::collections::BTreeMap;

use serde::Deserialize;

use vservo_canopen::cob::MAX_NODE_ID;
pub use vservo_math::robot::MAX_JOINTS;

/// The longest bus cycle: 0x60C2 holds the interpolation period as a u8 of milliseconds.
pub const MAX_CYCLE_MS: u64 = 255;

/// Why the drives' configuration cannot be used: the key (in the cell's `[drives]`, or of
/// one `[[drives.joints]]`) and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("{key}: {problem}")]
    Cell { key: &'static str, problem: Problem },
    #[error("joint {joint:?}: {key}: {problem}")]
    Joint {
        joint: String,
        key: &'static str,
        problem: Problem,
    },
    #[error("profiles.{profile}.init[{entry}]: {problem}")]
    ProfileInit {
        profile: String,
        entry: usize,
        problem: Problem,
    },
    #[error("profiles.{profile}.{key}: {problem}")]
    Profile {
        profile: String,
        key: &'static str,
        problem: Problem,
    },
}

/// What is wrong with a value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Problem {
    #[error("{0} is not a finite number")]
    NotFinite(f64),
    #[error("{0} must be greater than zero")]
    NotPositive(f64),
    #[error("{value} is outside {min}..={max}")]
    OutOfRange { value: i64, min: i64, max: i64 },
    #[error("must be below `upper`")]
    LowerNotBelowUpper,
    #[error("node id {0} is also used by joint {1:?}")]
    DuplicateNodeId(u8, String),
    #[error("{0} joints configured, 1..={MAX_JOINTS} supported")]
    JointCount(usize),
    #[error("the limit in counts does not fit a 32-bit position")]
    CountsOverflow,
    #[error("must be longer than the drives' heartbeat producer time")]
    ConsumerNotAboveProducer,
    #[error("no drive profile {0:?} in [drives.profiles]")]
    UnknownProfile(String),
    #[error("{bits} bits: an init SDO is 8, 16 or 32 bits")]
    SdoBits { bits: u8 },
    #[error("{value} does not fit {bits} bits")]
    SdoValue { value: i64, bits: u8 },
}

/// Bring-up and cycle time-outs.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Timeouts {
    /// Waiting for each node's boot-up or heartbeat.
    pub boot_ms: u64,
    /// One SDO transfer.
    pub sdo_ms: u64,
    /// One state-machine transition, in cycles of the cycle time.
    pub transition_ms: u64,
    /// How long after SYNC the TPDOs of that SYNC are collected (at most the cycle).
    pub tpdo_window_ms: u64,
    /// Consecutive cycles a drive's TPDO may be missing before it is a fault: 1 faults on the
    /// first miss; 2 (the default) rides out one late answer (a scheduling hiccup of the
    /// master or the drive) and still detects a silent drive within two cycles.
    #[serde(default = "default_missing_tpdo_cycles")]
    pub missing_tpdo_cycles: u32,
    /// Consecutive cycles in which a frame could not be sent (a full transmit queue, a
    /// controller that is down) before that is a fault. Each failed frame is dropped and
    /// counted; the cycle never waits for room longer than its share of the period.
    #[serde(default = "default_send_failure_cycles")]
    pub send_failure_cycles: u32,
}

fn default_missing_tpdo_cycles() -> u32 {
    2
}

fn default_send_failure_cycles() -> u32 {
    3
}

/// Heartbeat times: the master's own producer and what it writes to the drives.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Heartbeats {
    /// Node id the master's heartbeat is sent as (0x700 + id).
    pub master_node_id: u8,
    pub master_producer_ms: u16,
    /// Drives' 0x1017.
    pub drive_producer_ms: u16,
    /// Drives' 0x1016 for the master's heartbeat: they quick-stop when it stays away longer.
    pub drive_consumer_ms: u16,
    /// The master declares a drive lost when its heartbeat stays away longer.
    pub master_consumer_ms: u16,
}

/// The set-point stream supervision of the joint driver.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct StreamConfig {
    /// Cycles without a new set point before the joints hold (ramp to zero velocity).
    pub stale_cycles: u32,
    /// Further time without a set point before a controlled stop that needs a resume.
    pub stop_after_ms: u64,
}

/// What one drive model needs at bring-up (`[drives.profiles.NAME]`, named by a joint's
/// `profile`): the identity it must report, and the SDOs written after the PDOs.
#[derive(Clone, Debug, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct DriveProfile {
    /// 0x1018:1 the drive must report (absent: read and logged, not checked).
    pub vendor_id: Option<u32>,
    /// 0x1018:2 the drive must report (absent: not checked).
    pub product_code: Option<u32>,
    /// Written in this order after the PDO configuration, each read back and compared:
    /// quick-stop deceleration (0x6085), brake timing, vendor objects.
    #[serde(default)]
    pub init: Vec<InitSdo>,
    /// CiA 402 homing (mode 6), run on the operator's `vservoctl home` before the drive may
    /// be enabled. Absent: the drive's position is taken as absolute (an absolute encoder,
    /// or a reference the drive keeps itself).
    #[serde(default)]
    pub homing: Option<Homing>,
}

/// A drive profile's homing: the objects written at bring-up and how long it may take.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Homing {
    /// 0x6098, the drive's homing method (CiA 402-2: 1-35 with switches and index pulses,
    /// 37 on the current position).
    pub method: i8,
    /// 0x6099:1 and :2 (counts/s): the search for the switch, then for the index or zero.
    #[serde(default)]
    pub speed_switch: u32,
    #[serde(default)]
    pub speed_zero: u32,
    /// 0x609A (counts/s²); 0: not written, the drive keeps its own.
    #[serde(default)]
    pub acceleration: u32,
    /// 0x607C (counts): what the home position reads as.
    #[serde(default)]
    pub offset: i32,
    /// From the start to "homing attained", at most.
    pub timeout_ms: u64,
}

/// One SDO of a profile's `init` list.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct InitSdo {
    pub index: u16,
    #[serde(default)]
    pub sub: u8,
    /// The object's size: 8, 16 or 32.
    pub bits: u8,
    /// Signed or unsigned, it must fit `bits` either way.
    pub value: i64,
    /// What it is, for the log and the error messages.
    #[serde(default)]
    pub name: String,
}

impl InitSdo {
    /// The value's little-endian bytes, `bits` long.
    pub fn bytes(&self) -> Vec<u8> {
        self.value.to_le_bytes()[..usize::from(self.bits / 8)].to_vec()
    }

    fn validate(&self) -> Result<(), Problem> {
        if !matches!(self.bits, 8 | 16 | 32) {
            return Err(Problem::SdoBits { bits: self.bits });
        }
        let bits = u32::from(self.bits);
        let fits = self.value >= -(1i64 << (bits - 1)) && self.value < (1i64 << bits);
        if !fits {
            return Err(Problem::SdoValue {
                value: self.value,
                bits: self.bits,
            });
        }
        Ok(())
    }
}

/// One `[[drives.joints]]`: a joint's amplifier (its limits are the robot file's).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DriveSection {
    pub name: String,
    pub node_id: u8,
    /// The `[drives.profiles]` entry of this drive's model (absent: the generic CiA 402
    /// drive, no identity check, no init SDOs).
    #[serde(default)]
    pub profile: Option<String>,
    /// Counts per radian; negative when the encoder counts against the joint direction.
    pub counts_per_rad: f64,
    /// Counts at joint angle zero.
    pub offset_counts: i32,
    /// rad/s².
    pub max_acceleration: f64,
    /// Largest |commanded − actual| (rad) tolerated for `following_error_timeout_ms`.
    pub following_error_rad: f64,
    pub following_error_timeout_ms: u16,
}

/// The cell's `[drives]` as written.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DrivesSection {
    /// The bus cycle: a SYNC every `cycle_ms` on an absolute-deadline timer, whatever the
    /// camera does (1..=255; written to the drives' 0x60C2 and 0x1006).
    pub cycle_ms: u64,
    pub timeouts: Timeouts,
    pub heartbeat: Heartbeats,
    pub stream: StreamConfig,
    /// Drive models by name (see [`DriveProfile`]).
    #[serde(default)]
    pub profiles: BTreeMap<String, DriveProfile>,
    pub joints: Vec<DriveSection>,
}

/// One joint and its amplifier.
#[derive(Clone, Debug, PartialEq)]
pub struct JointConfig {
    pub name: String,
    pub node_id: u8,
    /// The drive model's profile name (`None`: generic) and the profile itself.
    pub profile_name: Option<String>,
    pub profile: DriveProfile,
    /// Counts per radian; negative when the encoder counts against the joint direction.
    pub counts_per_rad: f64,
    /// Counts at joint angle zero.
    pub offset_counts: i32,
    /// Position limits (rad).
    pub lower: f64,
    pub upper: f64,
    /// rad/s and rad/s².
    pub max_velocity: f64,
    pub max_acceleration: f64,
    /// Largest |commanded − actual| (rad) tolerated for `following_error_timeout_ms`.
    pub following_error_rad: f64,
    pub following_error_timeout_ms: u16,
}

impl JointConfig {
    /// Joint angle (rad) to drive counts.
    pub fn to_counts(&self, rad: f64) -> i32 {
        let counts = (rad * self.counts_per_rad).round() + f64::from(self.offset_counts);
        counts.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
    }

    /// Drive counts to joint angle (rad).
    pub fn to_rad(&self, counts: i32) -> f64 {
        (f64::from(counts) - f64::from(self.offset_counts)) / self.counts_per_rad
    }

    fn problem(&self, key: &'static str, problem: Problem) -> ConfigError {
        ConfigError::Joint {
            joint: self.name.clone(),
            key,
            problem,
        }
    }

    fn validate(&self) -> Result<(), ConfigError> {
        if !(1..=MAX_NODE_ID).contains(&self.node_id) {
            return Err(self.problem(
                "node_id",
                Problem::OutOfRange {
                    value: i64::from(self.node_id),
                    min: 1,
                    max: i64::from(MAX_NODE_ID),
                },
            ));
        }
        for (key, value) in [
            ("counts_per_rad", self.counts_per_rad),
            ("lower", self.lower),
            ("upper", self.upper),
        ] {
            if !value.is_finite() {
                return Err(self.problem(key, Problem::NotFinite(value)));
            }
        }
        if self.counts_per_rad == 0.0 {
            return Err(self.problem("counts_per_rad", Problem::NotPositive(0.0)));
        }
        for (key, value) in [
            ("max_velocity", self.max_velocity),
            ("max_acceleration", self.max_acceleration),
            ("following_error_rad", self.following_error_rad),
            (
                "following_error_timeout_ms",
                f64::from(self.following_error_timeout_ms),
            ),
        ] {
            if !value.is_finite() {
                return Err(self.problem(key, Problem::NotFinite(value)));
            }
            if value <= 0.0 {
                return Err(self.problem(key, Problem::NotPositive(value)));
            }
        }
        if self.lower >= self.upper {
            return Err(self.problem("lower", Problem::LowerNotBelowUpper));
        }

        for (key, value) in [("lower", self.lower), ("upper", self.upper)] {
            let counts = value * self.counts_per_rad + f64::from(self.offset_counts);
            if counts.abs() >= f64::from(i32::MAX) {
                return Err(self.problem(key, Problem::CountsOverflow));
            }
        }
        Ok(())
    }
}

/// The whole joint interface.
#[derive(Clone, Debug, PartialEq)]
pub struct JointsConfig {
    pub name: String,
    pub cycle_ms: u64,
    pub timeouts: Timeouts,
    pub heartbeat: Heartbeats,
    pub stream: StreamConfig,
    pub profiles: BTreeMap<String, DriveProfile>,
    pub joints: Vec<JointConfig>,
}

fn positive(key: &'static str, value: u64) -> Result<(), ConfigError> {
    if value == 0 {
        return Err(ConfigError::Cell {
            key,
            problem: Problem::NotPositive(0.0),
        });
    }
    Ok(())
}

impl JointsConfig {
    /// The drives of `section` on joints with these limits (`(lower, upper, max_velocity)`,
    /// base to tip; extra drives or joints are left for [`JointsConfig::validate`] to count).
    pub fn new(name: &str, section: DrivesSection, limits: &[(f64, f64, f64)]) -> Self {
        let profiles = section.profiles;
        let joints = section
            .joints
            .into_iter()
            .enumerate()
            .map(|(i, drive)| {
                let (lower, upper, max_velocity) =
                    limits.get(i).copied().unwrap_or((0.0, 0.0, 0.0));
                let profile = drive
                    .profile
                    .as_ref()
                    .and_then(|name| profiles.get(name))
                    .cloned()
                    .unwrap_or_default();
                JointConfig {
                    name: drive.name,
                    node_id: drive.node_id,
                    profile_name: drive.profile,
                    profile,
                    counts_per_rad: drive.counts_per_rad,
                    offset_counts: drive.offset_counts,
                    lower,
                    upper,
                    max_velocity,
                    max_acceleration: drive.max_acceleration,
                    following_error_rad: drive.following_error_rad,
                    following_error_timeout_ms: drive.following_error_timeout_ms,
                }
            })
            .collect();
        Self {
            name: name.to_owned(),
            cycle_ms: section.cycle_ms,
            timeouts: section.timeouts,
            heartbeat: section.heartbeat,
            stream: section.stream,
            profiles,
            joints,
        }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        // 0x60C2 holds the period as a u8 of milliseconds.
        if !(1..=MAX_CYCLE_MS).contains(&self.cycle_ms) {
            return Err(ConfigError::Cell {
                key: "cycle_ms",
                problem: Problem::OutOfRange {
                    value: self.cycle_ms.min(i64::MAX as u64) as i64,
                    min: 1,
                    max: MAX_CYCLE_MS as i64,
                },
            });
        }
        positive("timeouts.boot_ms", self.timeouts.boot_ms)?;
        positive("timeouts.sdo_ms", self.timeouts.sdo_ms)?;
        positive("timeouts.transition_ms", self.timeouts.transition_ms)?;
        positive("timeouts.tpdo_window_ms", self.timeouts.tpdo_window_ms)?;
        positive(
            "timeouts.missing_tpdo_cycles",
            u64::from(self.timeouts.missing_tpdo_cycles),
        )?;
        positive(
            "timeouts.send_failure_cycles",
            u64::from(self.timeouts.send_failure_cycles),
        )?;
        let hb = &self.heartbeat;
        positive("heartbeat.master_producer_ms", hb.master_producer_ms.into())?;
        positive("heartbeat.drive_producer_ms", hb.drive_producer_ms.into())?;
        positive("heartbeat.drive_consumer_ms", hb.drive_consumer_ms.into())?;
        positive("heartbeat.master_consumer_ms", hb.master_consumer_ms.into())?;
        positive("stream.stale_cycles", self.stream.stale_cycles.into())?;
        positive("stream.stop_after_ms", self.stream.stop_after_ms)?;
        if !(1..=MAX_NODE_ID).contains(&hb.master_node_id) {
            return Err(ConfigError::Cell {
                key: "heartbeat.master_node_id",
                problem: Problem::OutOfRange {
                    value: hb.master_node_id.into(),
                    min: 1,
                    max: MAX_NODE_ID.into(),
                },
            });
        }
        if hb.drive_consumer_ms <= hb.master_producer_ms {
            return Err(ConfigError::Cell {
                key: "heartbeat.drive_consumer_ms",
                problem: Problem::ConsumerNotAboveProducer,
            });
        }
        if hb.master_consumer_ms <= hb.drive_producer_ms {
            return Err(ConfigError::Cell {
                key: "heartbeat.master_consumer_ms",
                problem: Problem::ConsumerNotAboveProducer,
            });
        }
        for (profile, drive) in &self.profiles {
            if let Some(homing) = &drive.homing
                && homing.timeout_ms == 0
            {
                return Err(ConfigError::Profile {
                    profile: profile.clone(),
                    key: "homing.timeout_ms",
                    problem: Problem::NotPositive(0.0),
                });
            }
            for (entry, sdo) in drive.init.iter().enumerate() {
                sdo.validate().map_err(|problem| ConfigError::ProfileInit {
                    profile: profile.clone(),
                    entry,
                    problem,
                })?;
            }
        }
        if self.joints.is_empty() || self.joints.len() > MAX_JOINTS {
            return Err(ConfigError::Cell {
                key: "joints",
                problem: Problem::JointCount(self.joints.len()),
            });
        }
        for (i, joint) in self.joints.iter().enumerate() {
            if let Some(name) = &joint.profile_name
                && !self.profiles.contains_key(name)
            {
                return Err(joint.problem("profile", Problem::UnknownProfile(name.clone())));
            }
            joint.validate()?;
            let clash = self.joints[..i]
                .iter()
                .find(|other| other.node_id == joint.node_id);
            if let Some(other) = clash {
                return Err(joint.problem(
                    "node_id",
                    Problem::DuplicateNodeId(joint.node_id, other.name.clone()),
                ));
            }
            if joint.node_id == hb.master_node_id {
                return Err(joint.problem(
                    "node_id",
                    Problem::DuplicateNodeId(joint.node_id, "master".into()),
                ));
            }
        }
        Ok(())
    }

    pub fn cycle_ns(&self) -> u64 {
        self.cycle_ms * 1_000_000
    }

    pub fn cycle_s(&self) -> f64 {
        self.cycle_ms as f64 * 1e-3
    }

    /// The bus period in microseconds (CiA 301 0x1006).
    pub fn cycle_us(&self) -> u32 {
        (self.cycle_ms * 1_000) as u32
    }

    /// Bus cycles a set point spanning `span_ns` is spread over: the span rounded to whole
    /// cycles, at least one.
    pub fn cycles_for_span_ns(&self, span_ns: u64) -> u32 {
        let cycles = (span_ns + self.cycle_ns() / 2) / self.cycle_ns();
        cycles.clamp(1, u64::from(u32::MAX)) as u32
    }

    /// `ms` rounded up to whole cycles (at least one).
    pub fn cycles_for_ms(&self, ms: u64) -> u64 {
        ms.div_ceil(self.cycle_ms).max(1)
    }
}
