//! The robots a command can drive, by the URI `--robot` names: one table that crates extend.
//! This crate registers `udp://HOST:PORT` (a controller behind tenon's robot protocol,
//! `robot_udp::client::UdpRobot`); the `tenon` binary adds `sim`, the simulated cell, which
//! this crate cannot link (so `tenon-edge` links no simulator).
//!
//! ```
//! let robots = deploy::robots::Robots::standard();
//! assert!(robots.find("udp://127.0.0.1:7600").is_ok());
//! let Err(e) = robots.find("ftp://cell") else {
//!     panic!("ftp:// is no robot's URI");
//! };
//! assert!(e.to_string().contains("udp://HOST:PORT"), "{e}");
//! ```

use protocol::Robot;

use crate::{DeployError, SENSOR_HEIGHT_MM};

/// Opens a robot from its URI.
pub type Opener = Box<dyn Fn(&str) -> Result<Box<dyn Robot>, DeployError>>;

/// A kind of robot: the URIs it answers to, and how to open one.
pub struct RobotKind {
    /// The URI's form, for help and errors: `sim`, `udp://HOST:PORT`.
    pub form: &'static str,
    /// What it is, in a few words.
    pub about: &'static str,
    /// Whether a URI is this kind's.
    pub matches: fn(&str) -> bool,
    /// The F/T sensor's origin above the peg's tip, mm, where the robot does not say (the
    /// state's moment is taken about the tip).
    pub sensor_height_mm: f64,
    pub open: Opener,
}

/// The robots known to a command.
#[derive(Default)]
pub struct Robots {
    kinds: Vec<RobotKind>,
}

impl Robots {
    /// The robots every build knows: `udp://HOST:PORT`.
    pub fn standard() -> Self {
        let mut robots = Self::default();
        robots.register(RobotKind {
            form: "udp://HOST:PORT",
            about: "a controller speaking tenon's robot protocol (docs/robot-udp.md)",
            matches: |uri| uri.starts_with("udp://"),
            sensor_height_mm: SENSOR_HEIGHT_MM,
            open: Box::new(|uri| {
                let addr = robot_udp::client::parse_address(uri)
                    .map_err(|e| DeployError::Config(format!("--robot {e}")))?;
                let r = robot_udp::client::UdpRobot::connect_new_session(addr).map_err(|why| {
                    DeployError::Connect {
                        robot: uri.to_string(),
                        why,
                    }
                })?;
                eprintln!("connected to {} at {uri}", r.hello.name);
                Ok(Box::new(r))
            }),
        });
        robots
    }

    /// Adds a kind; the first registered that matches a URI opens it.
    pub fn register(&mut self, kind: RobotKind) {
        self.kinds.push(kind);
    }

    /// The kind of robot `uri` names, or an error listing the forms known.
    pub fn find(&self, uri: &str) -> Result<&RobotKind, DeployError> {
        self.kinds
            .iter()
            .find(|k| (k.matches)(uri))
            .ok_or_else(|| DeployError::Config(format!("--robot {uri}: expected {}", self.forms())))
    }

    /// The forms known, for help and errors: "`sim` (the simulated cell) or …".
    pub fn forms(&self) -> String {
        let forms: Vec<String> = self
            .kinds
            .iter()
            .map(|k| format!("{} ({})", k.form, k.about))
            .collect();
        forms.join(" or ")
    }

    /// Opens the robot `uri` names.
    pub fn open(&self, uri: &str) -> Result<Box<dyn Robot>, DeployError> {
        (self.find(uri)?.open)(uri)
    }
}
