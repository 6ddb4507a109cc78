//! What can go wrong between NOIR and a lab's controllers. Every error names the setting, topic
//! or address it is about.

use noir_robot::SkillError;
use thiserror::Error;

/// Why the ROS backend could not do what was asked.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum RosError {
    /// A roscore of our own could not be started.
    #[error("roscore: {message}")]
    Roscore {
        /// Why.
        message: String,
    },
    /// A setting is not usable.
    #[error("ros setting {field}: {reason}")]
    Config {
        /// The setting, as written in the config (`topics.command`, `master_uri`, ...).
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// The ROS master or the rosbridge server could not be reached.
    #[error("cannot connect to {uri}: {message}")]
    Connect {
        /// The master URI or rosbridge URL.
        uri: String,
        /// The client library's message.
        message: String,
    },
    /// A topic could not be advertised or subscribed.
    #[error("topic {topic}: {message}")]
    Topic {
        /// The resolved topic name.
        topic: String,
        /// What failed.
        message: String,
    },
    /// No controller acknowledged a goal (or a stop) sent on this topic.
    #[error("no controller answered on {topic} (repeated for {waited_s:.1} s)")]
    NoController {
        /// The command topic.
        topic: String,
        /// How long the backend waited, s.
        waited_s: f64,
    },
    /// A message from the controller did not parse.
    #[error("topic {topic}: unreadable message: {message}")]
    BadMessage {
        /// The topic it came on.
        topic: String,
        /// The parser's message.
        message: String,
    },
    /// The controller gave up on the goal.
    #[error("goal {goal_id}: the controller aborted it: {reason}")]
    Aborted {
        /// The goal.
        goal_id: String,
        /// The controller's reason.
        reason: String,
    },
    /// The controller stopped the goal on its own (its deadman, the lab's e-stop), not at
    /// NOIR's request.
    #[error("goal {goal_id}: the controller stopped it: {reason}")]
    Stopped {
        /// The goal.
        goal_id: String,
        /// The controller's reason.
        reason: String,
    },
    /// The link's background tasks have ended (connection closed).
    #[error("the link to {uri} is closed")]
    Closed {
        /// The master URI or rosbridge URL.
        uri: String,
    },
    /// The command was refused locally; nothing was sent.
    #[error(transparent)]
    Refused(#[from] SkillError),
}
