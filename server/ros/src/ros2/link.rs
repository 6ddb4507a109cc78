//! The ROS 2 wire: one DDS participant (ros2-client on RustDDS) with a node that is the client
//! of the controller's `noir_msgs/action/Skill` action, publishes the heartbeat and pose goals,
//! and reads joint states. Every action event becomes a [`StatusMessage`] for [`Shared`], so
//! the backend's rules (acknowledged goals, confirmed stops, drop stops) are the same on every
//! wire: accepted = acknowledged, feedback = running, result = ended; a stop is a cancel, and
//! it is confirmed by the goal's result (CANCELED, or SUCCEEDED when the stop crossed the end).

use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use futures_util::StreamExt;
use noir_robot::skills::RobotKind;
use ros2_client::action::{ActionClient, ActionClientQosPolicies, GoalId, GoalStatusEnum};
use ros2_client::qos::{Durability, History, Reliability, WhenFull};
use ros2_client::{
    ActionTypeName, Context, ContextOptions, Name, Node, NodeName, NodeOptions, Publisher,
    QosProfile,
};
use tokio::task::JoinHandle;

use crate::backend::Shared;
use crate::config::{ResolvedTopics, RosConfig, ServiceMapping};
use crate::error::RosError;
use crate::ros2::msgs::{
    self, Header, JointState, OUTCOME_DONE, OUTCOME_INTERRUPTED, PoseStamped, SkillFeedback,
    SkillGoal, SkillResult, type_name,
};
use crate::wire::{ControllerState, GoalMessage, StatusMessage};

type SkillClient = ActionClient<SkillGoal, SkillResult, SkillFeedback>;

/// The ros2-client layout for the configured RMW.
pub(crate) fn service_mapping(m: ServiceMapping) -> ros2_client::ServiceMapping {
    match m {
        ServiceMapping::Cyclone => ros2_client::ServiceMapping::Cyclone,
        ServiceMapping::Enhanced => ros2_client::ServiceMapping::Enhanced,
    }
}

/// The ROS 2 QoS of service calls and feedback (rmw's defaults): reliable, volatile, last 10.
pub(crate) const fn service_qos() -> QosProfile {
    QosProfile::publisher_default()
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}

/// Splits `/a/b/c` into ROS 2's namespace `/a/b` and base name `c`.
pub fn ros2_name(field: &str, full: &str) -> Result<Name, RosError> {
    let (ns, base) = match full.rsplit_once('/') {
        Some(("", b)) => ("/", b),
        Some((ns, b)) => (ns, b),
        None => ("/", full),
    };
    Name::new(ns, base).map_err(|e| RosError::Config {
        field: field.into(),
        reason: format!("{full:?} is not a ROS 2 name: {e}"),
    })
}

fn topic_err(topic: &str, e: impl std::fmt::Display) -> RosError {
    RosError::Topic {
        topic: topic.to_owned(),
        message: e.to_string(),
    }
}

/// The context and node, built with the domain and name from the config.
pub fn open_node(config: &RosConfig) -> Result<(Context, Node, u16), RosError> {
    let domain = config.ros2.domain()?;
    let uri = format!("ros2 domain {domain}");
    let context = Context::with_options(ContextOptions::new().domain_id(domain)).map_err(|e| {
        RosError::Connect {
            uri: uri.clone(),
            message: e.to_string(),
        }
    })?;
    let (ns, base) = match config.node_name.trim_start_matches('/').rsplit_once('/') {
        Some((ns, b)) => (format!("/{ns}"), b.to_owned()),
        None => (
            "/".to_owned(),
            config.node_name.trim_start_matches('/').to_owned(),
        ),
    };
    let name = NodeName::new(&ns, &base).map_err(|e| RosError::Config {
        field: "node_name".into(),
        reason: format!("{:?} is not a ROS 2 node name: {e}", config.node_name),
    })?;
    let node = context
        .new_node(name, NodeOptions::new().enable_rosout(false))
        .map_err(|e| RosError::Connect {
            uri,
            message: e.to_string(),
        })?;
    Ok((context, node, domain))
}

/// The ROS 2 link (see the module docs).
pub(crate) struct Ros2Link {
    uri: String,
    action_name: String,
    robot: RobotKind,
    action: Arc<SkillClient>,
    heartbeat: Publisher<Header>,
    pose: Option<(Publisher<PoseStamped>, String)>,
    /// NOIR's goal ids and the action's ids of the goals sent (the current one last).
    goals: Mutex<Vec<(String, GoalId)>>,
    shared: Arc<Shared>,
    tasks: Mutex<Vec<JoinHandle<()>>>,
    // Last: the node and the participant outlive the entities above.
    _node: Node,
    _context: Context,
}

impl std::fmt::Debug for Ros2Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Ros2Link({}, {})", self.uri, self.action_name)
    }
}

impl Drop for Ros2Link {
    fn drop(&mut self) {
        for t in self
            .tasks
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .iter()
        {
            t.abort();
        }
    }
}

impl Ros2Link {
    /// Joins the domain, creates the action client and the topics, and waits until the
    /// controller's action server is discovered (up to `connect_timeout_s`): without it no
    /// goal could be delivered, so connecting fails, naming the action.
    pub(crate) async fn connect(
        config: &RosConfig,
        topics: &ResolvedTopics,
        shared: Arc<Shared>,
    ) -> Result<Ros2Link, RosError> {
        let (context, mut node, domain) = open_node(config)?;
        let uri = format!("ros2 domain {domain}");
        let mapping = service_mapping(config.ros2.service_mapping);
        let qos = ActionClientQosPolicies {
            goal_service: service_qos(),
            result_service: service_qos(),
            cancel_service: service_qos(),
            feedback_subscription: service_qos(),
            // The action's status topic is latched (transient local, last 1) on the server.
            status_subscription: service_qos()
                .durability(Durability::TransientLocal)
                .history(History::KeepLast { depth: 1 }),
        };
        let action = node
            .create_action_client::<SkillGoal, SkillResult, SkillFeedback>(
                mapping,
                &ros2_name("topics.action", &topics.action)?,
                &ActionTypeName::new("noir_msgs", "Skill"),
                qos,
            )
            .map_err(|e| topic_err(&topics.action, e))?;
        // The deadman's input: reliable, only the newest matters.
        let heartbeat_qos = QosProfile::publisher_default()
            .reliability(Reliability::Reliable {
                when_full: WhenFull::Fail,
            })
            .history(History::KeepLast { depth: 1 });
        let topic = node
            .create_topic(
                &ros2_name("topics.heartbeat", &topics.heartbeat)?,
                type_name::header(),
                &heartbeat_qos,
            )
            .map_err(|e| topic_err(&topics.heartbeat, e))?;
        let heartbeat = node
            .create_publisher::<Header>(&topic, Some(heartbeat_qos))
            .map_err(|e| topic_err(&topics.heartbeat, e))?;
        let pose = match &topics.pose_goal {
            Some(t) => {
                let topic = node
                    .create_topic(
                        &ros2_name("topics.pose_goal", t)?,
                        type_name::pose_stamped(),
                        &service_qos(),
                    )
                    .map_err(|e| topic_err(t, e))?;
                let p = node
                    .create_publisher::<PoseStamped>(&topic, Some(service_qos()))
                    .map_err(|e| topic_err(t, e))?;
                Some((p, config.frame_id.clone()))
            }
            None => None,
        };
        let mut tasks = Vec::new();
        let spinner = node.spinner().map_err(|e| RosError::Connect {
            uri: uri.clone(),
            message: e.to_string(),
        })?;
        tasks.push(tokio::spawn(async move {
            if let Err(e) = spinner.spin().await {
                tracing::warn!(error = ?e, "the ROS 2 node's spinner ended");
            }
        }));
        if let Some(t) = &topics.joint_states {
            // Best effort reads from reliable and best-effort writers alike.
            let sub_qos = QosProfile::subscription_default();
            let topic = node
                .create_topic(
                    &ros2_name("topics.joint_states", t)?,
                    type_name::joint_state(),
                    &sub_qos,
                )
                .map_err(|e| topic_err(t, e))?;
            let sub = node
                .create_subscription::<JointState>(&topic, Some(sub_qos))
                .map_err(|e| topic_err(t, e))?;
            let shared = shared.clone();
            let t = t.clone();
            tasks.push(tokio::spawn(async move {
                let mut stream = std::pin::pin!(sub.async_stream());
                while let Some(m) = stream.next().await {
                    match m {
                        Ok((m, _)) => shared.on_joint_state(&m.name, &m.position, &m.velocity),
                        Err(e) => shared.record_error(topic_err(&t, e)),
                    }
                }
            }));
        }
        let timeout = Duration::from_secs_f64(config.connect_timeout_s);
        let found = tokio::time::timeout(timeout, async {
            action.goal_client().wait_for_service(&node).await;
            action.cancel_client().wait_for_service(&node).await;
            action.result_client().wait_for_service(&node).await;
            probe_until_answered(&action).await;
        })
        .await;
        if found.is_err() {
            for t in &tasks {
                t.abort();
            }
            return Err(RosError::Connect {
                uri,
                message: format!(
                    "no noir_msgs/action/Skill server on {} within {:.1} s",
                    topics.action,
                    timeout.as_secs_f64()
                ),
            });
        }
        tracing::info!(
            domain,
            action = topics.action,
            "ROS 2: the skill action server is up"
        );
        Ok(Ros2Link {
            uri,
            action_name: topics.action.clone(),
            robot: config.robot,
            action: Arc::new(action),
            heartbeat,
            pose,
            goals: Mutex::new(Vec::new()),
            shared,
            tasks: Mutex::new(tasks),
            _node: node,
            _context: context,
        })
    }

    pub(crate) fn uri(&self) -> &str {
        &self.uri
    }

    fn goals(&self) -> std::sync::MutexGuard<'_, Vec<(String, GoalId)>> {
        self.goals.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Sends the goal once: DDS delivers it reliably to the matched server, so the backend's
    /// repeats (for wires that can lose a message) are no-ops here. The answer, feedback and
    /// result come back as statuses.
    pub(crate) fn send_goal(&self, goal: &GoalMessage) -> Result<(), RosError> {
        if self.goals().iter().any(|(id, _)| *id == goal.goal_id) {
            return Ok(());
        }
        let request = SkillGoal::from_command(self.robot, &goal.command);
        let (req_id, action_id) = self
            .action
            .send_goal(request)
            .map_err(|e| topic_err(&format!("{}/_action/send_goal", self.action_name), e))?;
        {
            let mut goals = self.goals();
            goals.push((goal.goal_id.clone(), action_id));
            // Only the newest few can still be running or answering.
            let n = goals.len();
            if n > 8 {
                goals.drain(..n - 8);
            }
        }
        let action = self.action.clone();
        let shared = self.shared.clone();
        let noir_id = goal.goal_id.clone();
        let name = self.action_name.clone();
        let task = tokio::spawn(async move {
            follow_goal(action, shared, noir_id, action_id, req_id, name).await;
        });
        let mut tasks = self.tasks.lock().unwrap_or_else(PoisonError::into_inner);
        tasks.retain(|t| !t.is_finished());
        tasks.push(task);
        Ok(())
    }

    /// A cancel of the newest goal (of every goal when none was sent). A plain DDS write, done
    /// before this returns: the backend's drop relies on that.
    pub(crate) fn send_stop(&self) -> Result<(), RosError> {
        let current = self.goals().last().map(|(_, id)| *id);
        let r = match current {
            Some(id) => self.action.cancel_goal(id).map(|_| ()),
            None => self.action.cancel_all_goals().map(|_| ()),
        };
        r.map_err(|e| topic_err(&format!("{}/_action/cancel_goal", self.action_name), e))
    }

    pub(crate) fn publish_heartbeat(
        &self,
        topic: &str,
        msg: &crate::msgs::Header,
    ) -> Result<(), RosError> {
        let h = Header {
            stamp: msgs::Time {
                sec: i32::try_from(msg.stamp.secs).unwrap_or(i32::MAX),
                nanosec: msg.stamp.nsecs,
            },
            frame_id: msg.frame_id.clone(),
        };
        self.heartbeat.publish(h).map_err(|e| topic_err(topic, e))
    }

    pub(crate) fn publish_pose(
        &self,
        topic: &str,
        pose: &noir_robot::Pose,
    ) -> Result<(), RosError> {
        match &self.pose {
            Some((p, frame_id)) => p
                .publish(PoseStamped::from_pose(pose, frame_id))
                .map_err(|e| topic_err(topic, e)),
            None => Ok(()),
        }
    }
}

/// Asks the server for the result of a goal that does not exist until it answers (a server
/// answers that at once, with status UNKNOWN). Why: discovery is two-sided. Our writers can
/// have matched the server's readers before the server has matched our writers, and a volatile
/// reader drops what arrives before that; a goal sent then would be lost. One answered call
/// proves the server hears this participant's requests.
async fn probe_until_answered(action: &SkillClient) {
    loop {
        let Ok(req_id) = action.request_result(GoalId::new_random()) else {
            tokio::time::sleep(PROBE_PERIOD).await;
            continue;
        };
        let answer = tokio::time::timeout(
            PROBE_PERIOD,
            action.result_client().async_receive_response(req_id),
        )
        .await;
        if matches!(answer, Ok(Ok(_))) {
            return;
        }
    }
}

/// How long one probe waits for its answer before the next is sent.
const PROBE_PERIOD: Duration = Duration::from_millis(100);

/// Waits for the server's answer to one goal, then follows its feedback until its result, and
/// tells [`Shared`] each step under NOIR's goal id.
async fn follow_goal(
    action: Arc<SkillClient>,
    shared: Arc<Shared>,
    noir_id: String,
    action_id: GoalId,
    req_id: ros2_client::service::RmwRequestId,
    name: String,
) {
    let status = |state: ControllerState| {
        shared.on_status(
            &name,
            StatusMessage {
                goal_id: noir_id.clone(),
                state,
            },
        );
    };
    let answer = match action.goal_client().async_receive_response(req_id).await {
        Ok(a) => a,
        Err(e) => {
            shared.record_error(topic_err(&format!("{name}/_action/send_goal"), e));
            return;
        }
    };
    if !answer.accepted {
        status(ControllerState::Aborted {
            reason: "the controller rejected the goal".into(),
        });
        return;
    }
    status(ControllerState::Running {
        waypoint: 0,
        n_waypoints: 0,
    });
    let feedback = {
        let action = action.clone();
        let shared = shared.clone();
        let noir_id = noir_id.clone();
        let name = name.clone();
        tokio::spawn(async move {
            let mut stream = std::pin::pin!(action.feedback_stream(action_id));
            while let Some(f) = stream.next().await {
                match f {
                    Ok(f) => shared.on_status(
                        &name,
                        StatusMessage {
                            goal_id: noir_id.clone(),
                            state: ControllerState::Running {
                                waypoint: f.waypoint as usize,
                                n_waypoints: f.n_waypoints as usize,
                            },
                        },
                    ),
                    Err(e) => {
                        shared.record_error(topic_err(&format!("{name}/_action/feedback"), e))
                    }
                }
            }
        })
    };
    let result = action.async_request_result(action_id).await;
    feedback.abort();
    match result {
        Ok((goal_status, r)) => status(ended(goal_status, r)),
        Err(e) => shared.record_error(topic_err(&format!("{name}/_action/get_result"), e)),
    }
}

/// A result as the backend's controller state: the result's `outcome` when the controller
/// filled it in (it tells a deadman stop, an interruption, from a failure), else the action's
/// own status.
fn ended(goal_status: GoalStatusEnum, r: SkillResult) -> ControllerState {
    let held = (!r.held_object.is_empty()).then_some(r.held_object);
    let reason = (!r.reason.is_empty()).then_some(r.reason);
    let waypoint = r.waypoint as usize;
    match (r.outcome, goal_status) {
        (OUTCOME_DONE, _) | (0, GoalStatusEnum::Succeeded) => {
            ControllerState::Done { held_object: held }
        }
        (OUTCOME_INTERRUPTED, _) | (0, GoalStatusEnum::Canceled) => {
            ControllerState::Interrupted { waypoint, reason }
        }
        // OUTCOME_ABORTED, an outcome from a newer interface, or a plain ABORTED.
        _ => ControllerState::Aborted {
            reason: reason.unwrap_or_else(|| format!("ended with status {goal_status:?}")),
        },
    }
}
