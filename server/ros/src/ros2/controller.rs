//! The lab's side of the ROS 2 contract, as a reference: a node that serves the
//! `noir_msgs/action/Skill` action and runs each goal on any [`RobotBackend`] with the same robot
//! thread and deadman as the ROS 1 reference controller (`crate::controller`). With NOIR's
//! simulator behind it, it is `noir robot-sim --middleware ros2`.
//!
//! No async runtime: one wire thread polls the action's services and the heartbeat every
//! [`POLL`] (ros2-client's action server answers through plain non-blocking reads and writes)
//! and turns them into robot-thread events; the robot thread's reports come back as feedback,
//! results and the status array.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use noir_robot::backend::RobotBackend;
use noir_robot::skills::RobotKind;
use ros2_client::action::{
    ActionServer, ActionServerQosPolicies, GetResultResponse, GoalId, GoalInfo, GoalStatusEnum,
    SendGoalResponse,
};
use ros2_client::action_msgs::{
    CancelGoalResponse, CancelGoalResponseEnum, GoalStatus, GoalStatusArray,
};
use ros2_client::qos::{Durability, History};
use ros2_client::service::RmwRequestId;
use ros2_client::{ActionTypeName, Context, Node, Publisher, QosProfile, Subscription};
use tokio::sync::mpsc as async_mpsc;

use crate::config::RosConfig;
use crate::controller::{Deadman, Event, FIRST_HEARTBEAT_WAIT, Outgoing, Pacing, run_robot};
use crate::error::RosError;
use crate::ros2::link::{open_node, ros2_name, service_mapping, service_qos};
use crate::ros2::msgs::{
    self, Header, JointState, OUTCOME_ABORTED, OUTCOME_DONE, OUTCOME_INTERRUPTED, SkillFeedback,
    SkillGoal, SkillResult, type_name,
};
use crate::wire::{ControllerState, GoalMessage};

type SkillServer = ActionServer<SkillGoal, SkillResult, SkillFeedback>;

/// How often the wire thread looks at the action's services and the heartbeat: a cancel is
/// seen at most this late.
pub const POLL: Duration = Duration::from_millis(2);

/// Finished goals kept for late result requests and in the status array.
const KEEP_FINISHED: usize = 16;

/// A running ROS 2 controller; dropping it stops its threads and leaves the domain.
#[derive(Debug)]
pub struct Ros2Controller {
    quit: Arc<AtomicBool>,
    wire: Option<std::thread::JoinHandle<()>>,
    robot: Option<std::thread::JoinHandle<()>>,
    /// The DDS domain it joined.
    pub domain_id: u16,
    /// The action it serves.
    pub action: String,
}

impl Drop for Ros2Controller {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::Relaxed);
        // The wire thread owns the event sender: its end ends the robot thread.
        if let Some(w) = self.wire.take() {
            let _ = w.join();
        }
        if let Some(r) = self.robot.take() {
            let _ = r.join();
        }
    }
}

/// One goal the server knows.
struct Goal {
    id: GoalId,
    /// The id the robot thread knows it by (the UUID as text).
    noir_id: String,
    status: GoalStatusEnum,
    accepted: ros2_client::builtin_interfaces::Time,
    result: Option<SkillResult>,
    /// Result requests that wait for the end.
    waiting: Vec<RmwRequestId>,
}

/// Serves the action of `config` (`topics.action` under `namespace`, on the domain of
/// `config.ros2`) with `robot` run on its own thread at `pacing`.
pub fn spawn_ros2_controller(
    robot: Box<dyn RobotBackend + Send>,
    config: &RosConfig,
    node_name: &str,
    pacing: Pacing,
) -> Result<Ros2Controller, RosError> {
    let topics = config.check()?;
    let mut own = config.clone();
    node_name.clone_into(&mut own.node_name);
    let (context, mut node, domain_id) = open_node(&own)?;
    let topic_err = |topic: &str, e: &dyn std::fmt::Display| RosError::Topic {
        topic: topic.to_owned(),
        message: e.to_string(),
    };
    let service_qos = service_qos();
    let qos = ActionServerQosPolicies {
        goal_service: service_qos.clone(),
        result_service: service_qos.clone(),
        cancel_service: service_qos.clone(),
        feedback_publisher: service_qos.clone(),
        status_publisher: service_qos
            .clone()
            .durability(Durability::TransientLocal)
            .history(History::KeepLast { depth: 1 }),
    };
    let mapping = service_mapping(config.ros2.service_mapping);
    let server = node
        .create_action_server::<SkillGoal, SkillResult, SkillFeedback>(
            mapping,
            &ros2_name("topics.action", &topics.action)?,
            &ActionTypeName::new("noir_msgs", "Skill"),
            qos,
        )
        .map_err(|e| topic_err(&topics.action, &e))?;
    // Best effort reads every heartbeat writer; the newest is all the deadman needs.
    let hb_qos = QosProfile::subscription_default();
    let hb_topic = node
        .create_topic(
            &ros2_name("topics.heartbeat", &topics.heartbeat)?,
            type_name::header(),
            &hb_qos,
        )
        .map_err(|e| topic_err(&topics.heartbeat, &e))?;
    let heartbeat = node
        .create_subscription::<Header>(&hb_topic, Some(hb_qos))
        .map_err(|e| topic_err(&topics.heartbeat, &e))?;
    let joints = match &topics.joint_states {
        Some(t) => {
            let topic = node
                .create_topic(
                    &ros2_name("topics.joint_states", t)?,
                    type_name::joint_state(),
                    &service_qos,
                )
                .map_err(|e| topic_err(t, &e))?;
            Some(
                node.create_publisher::<JointState>(&topic, Some(service_qos.clone()))
                    .map_err(|e| topic_err(t, &e))?,
            )
        }
        None => None,
    };

    let (ev_tx, ev_rx) = mpsc::channel::<Event>();
    let (out_tx, out_rx) = async_mpsc::unbounded_channel::<Outgoing>();
    let deadman = Deadman {
        timeout: Duration::from_secs_f64(config.deadman_timeout_s),
        first_wait: FIRST_HEARTBEAT_WAIT.max(Duration::from_secs_f64(config.deadman_timeout_s)),
        topic: topics.heartbeat.clone(),
    };
    let cancel_what = format!("{}/_action/cancel_goal", topics.action);
    let robot_thread = std::thread::Builder::new()
        .name("noir-ros2-robot".into())
        .spawn(move || run_robot(robot, &ev_rx, &out_tx, pacing, &deadman, &cancel_what))
        .map_err(|e| {
            topic_err(
                &topics.action,
                &format!("cannot start the robot thread: {e}"),
            )
        })?;
    let quit = Arc::new(AtomicBool::new(false));
    let wire = Wire {
        server,
        heartbeat,
        joints,
        events: ev_tx,
        reports: out_rx,
        goals: VecDeque::new(),
        robot: config.robot,
        _node: node,
        _context: context,
    };
    let q = quit.clone();
    let wire_thread = std::thread::Builder::new()
        .name("noir-ros2-wire".into())
        .spawn(move || wire.run(&q))
        .map_err(|e| {
            topic_err(
                &topics.action,
                &format!("cannot start the wire thread: {e}"),
            )
        })?;
    tracing::info!(
        domain_id,
        action = topics.action,
        "ROS 2 controller serving"
    );
    Ok(Ros2Controller {
        quit,
        wire: Some(wire_thread),
        robot: Some(robot_thread),
        domain_id,
        action: topics.action,
    })
}

struct Wire {
    server: SkillServer,
    heartbeat: Subscription<Header>,
    joints: Option<Publisher<JointState>>,
    events: mpsc::Sender<Event>,
    reports: async_mpsc::UnboundedReceiver<Outgoing>,
    goals: VecDeque<Goal>,
    robot: RobotKind,
    // Kept alive with the entities above. No spinner: RustDDS discovers on its own threads, and
    // the spinner only feeds ROS graph events, which this controller does not read.
    _node: Node,
    _context: Context,
}

fn now() -> ros2_client::builtin_interfaces::Time {
    ros2_client::builtin_interfaces::Time::now()
}

/// ros2-client keeps `CancelGoalRequest::goal_info` private to itself; its serde form is the
/// way to read it.
fn cancel_target(r: &ros2_client::action_msgs::CancelGoalRequest) -> Option<GoalInfo> {
    #[derive(serde::Deserialize)]
    struct Readable {
        goal_info: GoalInfo,
    }
    let v = serde_json::to_value(r).ok()?;
    serde_json::from_value::<Readable>(v)
        .ok()
        .map(|r| r.goal_info)
}

impl Wire {
    fn run(mut self, quit: &AtomicBool) {
        while !quit.load(Ordering::Relaxed) {
            let mut busy = false;
            while let Ok(Some(_)) = self.heartbeat.take() {
                busy = true;
                if self.events.send(Event::Heartbeat(Instant::now())).is_err() {
                    return;
                }
            }
            while let Ok(Some((req, r))) = self.server.receive_goal() {
                busy = true;
                self.on_goal(req, r.goal_id, &r.goal);
            }
            while let Ok(Some((req, r))) = self.server.receive_cancel_request() {
                busy = true;
                // Unreadable: cancel everything, the safe reading of a stop.
                let info = cancel_target(&r).unwrap_or(GoalInfo {
                    goal_id: GoalId::ZERO,
                    stamp: ros2_client::builtin_interfaces::Time::ZERO,
                });
                self.on_cancel(req, &info);
            }
            while let Ok(Some((req, r))) = self.server.receive_result_request() {
                busy = true;
                self.on_result_request(req, r.goal_id);
            }
            while let Ok(out) = self.reports.try_recv() {
                busy = true;
                self.on_report(out);
            }
            if !busy {
                std::thread::sleep(POLL);
            }
        }
    }

    fn on_goal(&mut self, req: RmwRequestId, id: GoalId, goal: &SkillGoal) {
        let command = goal.robot_kind().and_then(|robot| {
            if robot == self.robot {
                goal.to_command()
            } else {
                Err(msgs::GoalError {
                    field: "robot",
                    reason: format!("this controller drives a {:?}", self.robot),
                })
            }
        });
        let known = self.goals.iter().any(|g| g.id == id);
        let accepted = command.is_ok() && !known;
        let stamp = now();
        let _ = self
            .server
            .send_goal_response(req, SendGoalResponse { accepted, stamp });
        let command = match command {
            Ok(c) if !known => c,
            Ok(_) => return tracing::warn!("a goal id sent twice: rejected"),
            Err(e) => return tracing::warn!(error = %e, "goal rejected"),
        };
        let noir_id = id.uuid.to_string();
        self.goals.push_back(Goal {
            id,
            noir_id: noir_id.clone(),
            status: GoalStatusEnum::Executing,
            accepted: stamp,
            result: None,
            waiting: Vec::new(),
        });
        self.prune();
        self.publish_statuses();
        let _ = self.events.send(Event::Goal(GoalMessage {
            goal_id: noir_id,
            robot: self.robot,
            command,
        }));
    }

    fn on_cancel(&mut self, req: RmwRequestId, info: &GoalInfo) {
        let all = info.goal_id == GoalId::ZERO;
        let mut canceling = Vec::new();
        for g in self.goals.iter_mut() {
            let running = matches!(
                g.status,
                GoalStatusEnum::Accepted | GoalStatusEnum::Executing | GoalStatusEnum::Canceling
            );
            if running && (all || g.id == info.goal_id) {
                g.status = GoalStatusEnum::Canceling;
                canceling.push(GoalInfo {
                    goal_id: g.id,
                    stamp: g.accepted,
                });
            }
        }
        let return_code = if canceling.is_empty() {
            CancelGoalResponseEnum::Rejected
        } else {
            CancelGoalResponseEnum::None
        };
        let _ = self.server.send_cancel_response(
            req,
            CancelGoalResponse {
                return_code,
                goals_canceling: canceling.clone(),
            },
        );
        // A cancel of everything is a stop even with nothing known to run: harmless, and a
        // goal the robot thread has not reported yet is halted too.
        if !canceling.is_empty() || all {
            self.publish_statuses();
            let _ = self.events.send(Event::Stop);
        }
    }

    fn on_result_request(&mut self, req: RmwRequestId, id: GoalId) {
        match self.goals.iter_mut().find(|g| g.id == id) {
            Some(g) => match &g.result {
                Some(r) => {
                    let resp = GetResultResponse {
                        status: g.status,
                        result: r.clone(),
                    };
                    let _ = self.server.send_result(req, resp);
                }
                None => g.waiting.push(req),
            },
            // As rclcpp does: an unknown goal is answered at once, status UNKNOWN.
            None => {
                let resp = GetResultResponse {
                    status: GoalStatusEnum::Unknown,
                    result: SkillResult::default(),
                };
                let _ = self.server.send_result(req, resp);
            }
        }
    }

    fn on_report(&mut self, out: Outgoing) {
        let status = match out {
            Outgoing::Joints(js) => {
                if let Some(p) = &self.joints {
                    let _ = p.publish(JointState {
                        header: Header {
                            stamp: msgs::Time::now(),
                            frame_id: String::new(),
                        },
                        name: js.name,
                        position: js.position,
                        velocity: js.velocity,
                        effort: js.effort,
                    });
                }
                return;
            }
            Outgoing::Status(s) => s,
        };
        let Some(g) = self.goals.iter_mut().find(|g| g.noir_id == status.goal_id) else {
            return;
        };
        let (end, result) = match status.state {
            ControllerState::Running {
                waypoint,
                n_waypoints,
            } => {
                let _ = self.server.send_feedback(
                    g.id,
                    SkillFeedback {
                        waypoint: u32::try_from(waypoint).unwrap_or(u32::MAX),
                        n_waypoints: u32::try_from(n_waypoints).unwrap_or(u32::MAX),
                    },
                );
                return;
            }
            ControllerState::Done { held_object } => (
                GoalStatusEnum::Succeeded,
                SkillResult {
                    outcome: OUTCOME_DONE,
                    held_object: held_object.unwrap_or_default(),
                    waypoint: 0,
                    reason: String::new(),
                },
            ),
            ControllerState::Interrupted { waypoint, reason } => (
                // Canceled when a cancel asked for it; otherwise the robot stopped on its own
                // (its deadman): ABORTED, with the outcome saying it was an interruption.
                if g.status == GoalStatusEnum::Canceling {
                    GoalStatusEnum::Canceled
                } else {
                    GoalStatusEnum::Aborted
                },
                SkillResult {
                    outcome: OUTCOME_INTERRUPTED,
                    held_object: String::new(),
                    waypoint: u32::try_from(waypoint).unwrap_or(u32::MAX),
                    reason: reason.unwrap_or_else(|| "cancel requested".into()),
                },
            ),
            ControllerState::Aborted { reason } => (
                GoalStatusEnum::Aborted,
                SkillResult {
                    outcome: OUTCOME_ABORTED,
                    held_object: String::new(),
                    waypoint: 0,
                    reason,
                },
            ),
        };
        g.status = end;
        g.result = Some(result.clone());
        for req in std::mem::take(&mut g.waiting) {
            let _ = self.server.send_result(
                req,
                GetResultResponse {
                    status: end,
                    result: result.clone(),
                },
            );
        }
        self.publish_statuses();
    }

    fn prune(&mut self) {
        while self.goals.len() > KEEP_FINISHED
            && self.goals.front().is_some_and(|g| g.result.is_some())
        {
            self.goals.pop_front();
        }
    }

    fn publish_statuses(&mut self) {
        let status_list = self
            .goals
            .iter()
            .map(|g| GoalStatus {
                goal_info: GoalInfo {
                    goal_id: g.id,
                    stamp: g.accepted,
                },
                status: g.status,
            })
            .collect();
        let _ = self
            .server
            .send_goal_statuses(GoalStatusArray { status_list });
    }
}
