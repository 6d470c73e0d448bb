//! Key expressions (DESIGN §4). This module is the only place in the code base where key strings
//! are written; every publisher, subscriber, queryable and ACL rule asks it.
//!
//! Every key is `aorta/<site>/<cell>/<suffix>`; `site` is the clinic and `cell` one robot station
//! (defaults `local` and `cell0`).

use std::fmt;

/// Root of every aorta key expression.
pub const ROOT: &str = "aorta";
/// Default site name.
pub const DEFAULT_SITE: &str = "local";
/// Default cell name.
pub const DEFAULT_CELL: &str = "cell0";

/// Every data key of DESIGN §4 (liveliness tokens are separate: [`KeySpace::alive`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    /// `robot/state` — RobotState, 100 Hz, robot → all.
    RobotState,
    /// `robot/cmd/twist` — TwistCommand, ≥ 66 Hz, mpc → robot.
    TwistCommand,
    /// `robot/cmd/impedance` — ImpedanceTarget, on event, planner → robot.
    ImpedanceTarget,
    /// `us/frame` — UltrasoundFrame, 30 Hz, robot → perception.
    UltrasoundFrame,
    /// `us/preview` — UltrasoundPreview (JPEG with overlay), 10 Hz, perception → gateway.
    UltrasoundPreview,
    /// `perception/aorta` — AortaMeasurement, per frame.
    AortaMeasurement,
    /// `planner/reference` — ReferenceTrajectory, 10–66 Hz, planner → mpc.
    ReferenceTrajectory,
    /// `planner/status` — ExamStatus, 5 Hz.
    ExamStatus,
    /// `exam/command` — queryable: ExamCommand → ExamReply.
    ExamCommand,
    /// `exam/report` — ExamReport, once per exam.
    ExamReport,
    /// `humans/capsules` — HumanState, 66 Hz, tracker → mpc.
    HumanCapsules,
    /// `mpc/safety` — SafetyStatus, 66 Hz.
    SafetyStatus,
    /// `mpc/diag` — MpcDiagnostics, 10 Hz.
    MpcDiagnostics,
    /// `estop` — EStop, on event, any authorised identity → robot and all.
    EStop,
    /// `robot/diag` — RobotDiagnostics (loop timing, safety counters), 1 Hz, robot → gateway.
    RobotDiagnostics,
    /// `us/settings` — ScannerSettings (depth, gain, focal depth, frequency), on event, planner
    /// and teleop → the robot's scanner (DESIGN §10); acknowledged in each `us/frame`.
    ScannerSettings,
}

impl Topic {
    /// All topics, in DESIGN §4 order, then §10's.
    pub const ALL: [Topic; 16] = [
        Topic::RobotState,
        Topic::TwistCommand,
        Topic::ImpedanceTarget,
        Topic::UltrasoundFrame,
        Topic::UltrasoundPreview,
        Topic::AortaMeasurement,
        Topic::ReferenceTrajectory,
        Topic::ExamStatus,
        Topic::ExamCommand,
        Topic::ExamReport,
        Topic::HumanCapsules,
        Topic::SafetyStatus,
        Topic::MpcDiagnostics,
        Topic::EStop,
        Topic::RobotDiagnostics,
        Topic::ScannerSettings,
    ];

    /// Key suffix after `aorta/<site>/<cell>/`.
    pub const fn suffix(self) -> &'static str {
        match self {
            Topic::RobotState => "robot/state",
            Topic::TwistCommand => "robot/cmd/twist",
            Topic::ImpedanceTarget => "robot/cmd/impedance",
            Topic::UltrasoundFrame => "us/frame",
            Topic::UltrasoundPreview => "us/preview",
            Topic::AortaMeasurement => "perception/aorta",
            Topic::ReferenceTrajectory => "planner/reference",
            Topic::ExamStatus => "planner/status",
            Topic::ExamCommand => "exam/command",
            Topic::ExamReport => "exam/report",
            Topic::HumanCapsules => "humans/capsules",
            Topic::SafetyStatus => "mpc/safety",
            Topic::MpcDiagnostics => "mpc/diag",
            Topic::RobotDiagnostics => "robot/diag",
            Topic::EStop => "estop",
            Topic::ScannerSettings => "us/settings",
        }
    }

    /// Fully qualified protobuf type carried on the key (the MCAP schema name). For the
    /// `exam/command` queryable this is the request type.
    pub const fn message_type(self) -> &'static str {
        match self {
            Topic::RobotState => "aorta.v1.RobotState",
            Topic::TwistCommand => "aorta.v1.TwistCommand",
            Topic::ImpedanceTarget => "aorta.v1.ImpedanceTarget",
            Topic::UltrasoundFrame => "aorta.v1.UltrasoundFrame",
            Topic::UltrasoundPreview => "aorta.v1.UltrasoundPreview",
            Topic::AortaMeasurement => "aorta.v1.AortaMeasurement",
            Topic::ReferenceTrajectory => "aorta.v1.ReferenceTrajectory",
            Topic::ExamStatus => "aorta.v1.ExamStatus",
            Topic::ExamCommand => "aorta.v1.ExamCommand",
            Topic::ExamReport => "aorta.v1.ExamReport",
            Topic::HumanCapsules => "aorta.v1.HumanState",
            Topic::SafetyStatus => "aorta.v1.SafetyStatus",
            Topic::MpcDiagnostics => "aorta.v1.MpcDiagnostics",
            Topic::EStop => "aorta.v1.EStop",
            Topic::RobotDiagnostics => "aorta.v1.RobotDiagnostics",
            Topic::ScannerSettings => "aorta.v1.ScannerSettings",
        }
    }

    /// The topic whose suffix is `suffix`, if any.
    pub fn from_suffix(suffix: &str) -> Option<Topic> {
        Topic::ALL.into_iter().find(|t| t.suffix() == suffix)
    }
}

impl fmt::Display for Topic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.suffix())
    }
}

/// A site, cell or service name that cannot be used in a key expression.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what} {value:?} is not a valid key chunk: use 1–64 characters from [A-Za-z0-9_-]")]
pub struct KeyError {
    /// Which name was wrong ("site", "cell", "service").
    pub what: &'static str,
    /// The rejected value.
    pub value: String,
}

fn check_chunk(what: &'static str, value: &str) -> Result<(), KeyError> {
    let ok = !value.is_empty()
        && value.len() <= 64
        && value.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok { Ok(()) } else { Err(KeyError { what, value: value.to_owned() }) }
}

/// The key expressions of one cell: `aorta/<site>/<cell>/…`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct KeySpace {
    prefix: String,
    site: String,
    cell: String,
}

impl Default for KeySpace {
    fn default() -> Self {
        Self {
            prefix: format!("{ROOT}/{DEFAULT_SITE}/{DEFAULT_CELL}"),
            site: DEFAULT_SITE.to_owned(),
            cell: DEFAULT_CELL.to_owned(),
        }
    }
}

impl KeySpace {
    /// Key space of `site`/`cell`; both must be plain names (no `/`, wildcards or `$`).
    pub fn new(site: &str, cell: &str) -> Result<Self, KeyError> {
        check_chunk("site", site)?;
        check_chunk("cell", cell)?;
        Ok(Self { prefix: format!("{ROOT}/{site}/{cell}"), site: site.to_owned(), cell: cell.to_owned() })
    }

    /// The site name.
    pub fn site(&self) -> &str {
        &self.site
    }

    /// The cell name.
    pub fn cell(&self) -> &str {
        &self.cell
    }

    /// `aorta/<site>/<cell>`.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Key of a data topic.
    pub fn topic(&self, topic: Topic) -> String {
        format!("{}/{}", self.prefix, topic.suffix())
    }

    /// Liveliness token of one service: `aorta/<site>/<cell>/alive/<service>`.
    pub fn alive(&self, service: &str) -> Result<String, KeyError> {
        check_chunk("service", service)?;
        Ok(format!("{}/alive/{service}", self.prefix))
    }

    /// Every liveliness token of this cell: `aorta/<site>/<cell>/alive/*`.
    pub fn alive_all(&self) -> String {
        format!("{}/alive/*", self.prefix)
    }

    /// Every liveliness token of every site and cell: `aorta/*/*/alive/*`.
    pub fn alive_everywhere() -> String {
        format!("{ROOT}/*/*/alive/*")
    }

    /// Everything of this cell (the recorder's subscription): `aorta/<site>/<cell>/**`.
    pub fn everything(&self) -> String {
        format!("{}/**", self.prefix)
    }

    /// Key of a benchmark channel: `aorta/<site>/<cell>/bench/<name>` (`aorta bench`).
    pub fn bench(&self, name: &str) -> Result<String, KeyError> {
        check_chunk("bench channel", name)?;
        Ok(format!("{}/bench/{name}", self.prefix))
    }

    /// Splits a liveliness key into (site, cell, service).
    pub fn parse_alive(key: &str) -> Option<(&str, &str, &str)> {
        let mut parts = key.split('/');
        let (root, site, cell, alive, service) =
            (parts.next()?, parts.next()?, parts.next()?, parts.next()?, parts.next()?);
        (root == ROOT && alive == "alive" && parts.next().is_none()).then_some((site, cell, service))
    }

    /// The topic of a concrete key of this cell, if it is one.
    pub fn topic_of(&self, key: &str) -> Option<Topic> {
        let rest = key.strip_prefix(self.prefix.as_str())?.strip_prefix('/')?;
        Topic::from_suffix(rest)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_prefix_matches_design() {
        let k = KeySpace::default();
        assert_eq!(k.topic(Topic::TwistCommand), "aorta/local/cell0/robot/cmd/twist");
        assert_eq!(k.alive("mpc").unwrap(), "aorta/local/cell0/alive/mpc");
        assert_eq!(k.everything(), "aorta/local/cell0/**");
        assert_eq!(k.topic(Topic::ScannerSettings), "aorta/local/cell0/us/settings");
    }

    #[test]
    fn rejects_wildcards_and_separators() {
        for bad in ["", "a/b", "*", "**", "a$b", "x y", &"z".repeat(65)] {
            let e = KeySpace::new(bad, "cell0").unwrap_err();
            assert_eq!(e.what, "site");
            assert!(e.to_string().contains("site"), "{e}");
        }
        assert_eq!(KeySpace::new("clinic-1", "c?").unwrap_err().what, "cell");
        assert!(KeySpace::default().alive("rob*").is_err());
    }

    #[test]
    fn topics_round_trip_and_are_unique() {
        let k = KeySpace::new("s", "c").unwrap();
        let mut seen = std::collections::HashSet::new();
        for t in Topic::ALL {
            assert!(seen.insert(t.suffix()));
            assert_eq!(k.topic_of(&k.topic(t)), Some(t));
            assert!(t.message_type().starts_with("aorta.v1."));
        }
        assert_eq!(k.topic_of("aorta/s/c/robot/nope"), None);
        assert_eq!(k.topic_of("aorta/s/other/robot/state"), None);
    }

    #[test]
    fn parses_liveliness_keys() {
        assert_eq!(KeySpace::parse_alive("aorta/local/cell0/alive/robot"), Some(("local", "cell0", "robot")));
        assert_eq!(KeySpace::parse_alive("aorta/local/cell0/robot/state"), None);
        assert_eq!(KeySpace::parse_alive("aorta/local/cell0/alive/robot/x"), None);
    }
}
