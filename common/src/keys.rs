//! Zenoh key expressions of one rig.
//!
//! Every key is `teleop/<rig>/...`; the rig name is checked so that it can
//! never inject a separator or a wildcard (`/`, `*`, `$`, `?`, `#`) into a key.

use thiserror::Error;

use crate::msg::Station;

/// Longest accepted rig name, in bytes.
pub const MAX_RIG_LEN: usize = 64;

/// A refused rig name.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum KeyError {
    /// The rig name is empty.
    #[error("rig name is empty")]
    Empty,
    /// The rig name is longer than [`MAX_RIG_LEN`] bytes.
    #[error("rig name is {len} bytes long, at most {MAX_RIG_LEN} allowed")]
    TooLong {
        /// Its length in bytes.
        len: usize,
    },
    /// The rig name holds a character outside `[A-Za-z0-9_-]`.
    #[error("rig name holds {ch:?} at byte {index}: only A-Z, a-z, 0-9, '_' and '-' are allowed")]
    InvalidChar {
        /// The offending character.
        ch: char,
        /// Its byte offset in the name.
        index: usize,
    },
}

/// All key expressions of one rig.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    /// The (checked) rig name.
    pub rig: String,
    /// `teleop/<rig>/operator/cmd`: [`crate::msg::Command`], operator → robot.
    pub operator_cmd: String,
    /// `teleop/<rig>/robot/state`: [`crate::msg::RobotState`], robot → operator.
    pub robot_state: String,
    /// `teleop/<rig>/robot/tuning`: [`crate::msg::TuningReport`].
    pub robot_tuning: String,
    /// `teleop/<rig>/robot/model`: [`crate::msg::ModelReport`], the shadow's online
    /// re-identification.
    pub robot_model: String,
    /// `teleop/<rig>/robot/tuner`: [`crate::msg::TunerState`], the live tuner's state.
    pub robot_tuner: String,
    /// `teleop/<rig>/robot/link`: the robot's [`crate::msg::LinkReport`].
    pub robot_link: String,
    /// `teleop/<rig>/operator/link`: the operator's [`crate::msg::LinkReport`].
    pub operator_link: String,
    /// `teleop/<rig>/robot/event`: the robot's [`crate::msg::Event`]s.
    pub robot_event: String,
    /// `teleop/<rig>/operator/event`: the operator's [`crate::msg::Event`]s.
    pub operator_event: String,
    /// `teleop/<rig>/alive/operator`: the operator's liveliness token.
    pub alive_operator: String,
    /// `teleop/<rig>/alive/robot`: the robot's liveliness token.
    pub alive_robot: String,
}

/// Checks a rig name: non-empty, at most [`MAX_RIG_LEN`] bytes, only `[A-Za-z0-9_-]`.
pub fn check_rig(rig: &str) -> Result<(), KeyError> {
    if rig.is_empty() {
        return Err(KeyError::Empty);
    }
    if let Some((index, ch)) = rig
        .char_indices()
        .find(|&(_, c)| !(c.is_ascii_alphanumeric() || c == '_' || c == '-'))
    {
        return Err(KeyError::InvalidChar { ch, index });
    }
    if rig.len() > MAX_RIG_LEN {
        return Err(KeyError::TooLong { len: rig.len() });
    }
    Ok(())
}

impl Keys {
    /// The keys of rig `rig`, refused if [`check_rig`] refuses the name.
    pub fn new(rig: &str) -> Result<Keys, KeyError> {
        check_rig(rig)?;
        let k = |suffix: &str| format!("teleop/{rig}/{suffix}");
        Ok(Keys {
            rig: rig.to_owned(),
            operator_cmd: k("operator/cmd"),
            robot_state: k("robot/state"),
            robot_tuning: k("robot/tuning"),
            robot_model: k("robot/model"),
            robot_tuner: k("robot/tuner"),
            robot_link: k("robot/link"),
            operator_link: k("operator/link"),
            robot_event: k("robot/event"),
            operator_event: k("operator/event"),
            alive_operator: k("alive/operator"),
            alive_robot: k("alive/robot"),
        })
    }

    /// The link-report key `station` publishes on.
    pub fn link(&self, station: Station) -> &str {
        match station {
            Station::Operator => &self.operator_link,
            Station::Robot => &self.robot_link,
        }
    }

    /// The event key `station` publishes on.
    pub fn event(&self, station: Station) -> &str {
        match station {
            Station::Operator => &self.operator_event,
            Station::Robot => &self.robot_event,
        }
    }

    /// The liveliness key `station` declares.
    pub fn alive(&self, station: Station) -> &str {
        match station {
            Station::Operator => &self.alive_operator,
            Station::Robot => &self.alive_robot,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_of_a_rig() {
        let k = Keys::new("bench-1_A").unwrap();
        assert_eq!(k.rig, "bench-1_A");
        assert_eq!(k.operator_cmd, "teleop/bench-1_A/operator/cmd");
        assert_eq!(k.robot_state, "teleop/bench-1_A/robot/state");
        assert_eq!(k.robot_tuning, "teleop/bench-1_A/robot/tuning");
        assert_eq!(k.robot_model, "teleop/bench-1_A/robot/model");
        assert_eq!(k.robot_tuner, "teleop/bench-1_A/robot/tuner");
        assert_eq!(k.robot_link, "teleop/bench-1_A/robot/link");
        assert_eq!(k.operator_link, "teleop/bench-1_A/operator/link");
        assert_eq!(k.robot_event, "teleop/bench-1_A/robot/event");
        assert_eq!(k.operator_event, "teleop/bench-1_A/operator/event");
        assert_eq!(k.alive_operator, "teleop/bench-1_A/alive/operator");
        assert_eq!(k.alive_robot, "teleop/bench-1_A/alive/robot");
        assert_eq!(k.link(Station::Robot), k.robot_link);
        assert_eq!(k.link(Station::Operator), k.operator_link);
        assert_eq!(k.event(Station::Robot), k.robot_event);
        assert_eq!(k.event(Station::Operator), k.operator_event);
        assert_eq!(k.alive(Station::Robot), k.alive_robot);
        assert_eq!(k.alive(Station::Operator), k.alive_operator);
    }

    #[test]
    fn refuses_bad_rig_names() {
        assert_eq!(Keys::new(""), Err(KeyError::Empty));
        for (bad, ch, index) in [
            ("a/b", '/', 1),
            ("*", '*', 0),
            ("**", '*', 0),
            ("a$b", '$', 1),
            ("a?", '?', 1),
            ("#x", '#', 0),
            ("a b", ' ', 1),
            ("a.b", '.', 1),
            ("rigé", 'é', 3),
            ("a\n", '\n', 1),
        ] {
            assert_eq!(
                Keys::new(bad),
                Err(KeyError::InvalidChar { ch, index }),
                "{bad:?}"
            );
        }
        assert!(Keys::new(&"a".repeat(MAX_RIG_LEN)).is_ok());
        assert_eq!(
            Keys::new(&"a".repeat(MAX_RIG_LEN + 1)),
            Err(KeyError::TooLong {
                len: MAX_RIG_LEN + 1
            })
        );
    }
}
