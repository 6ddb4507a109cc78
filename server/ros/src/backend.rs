//! [`RosBackend`]: NOIR's [`RobotBackend`] for a real robot behind ROS. Commands are validated
//! here first (an invalid one is never published), sent as a goal to the lab's controller,
//! and its status messages drive [`SkillStatus`]. A stop goes out at once on its own task so it
//! never waits behind a goal, and a skill counts as stopped only once the controller says so.
//! A heartbeat goes out from connect until drop: the controller's deadman halts the robot when
//! it stops (a killed or hung server), docs/robot-bridge.md.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use futures_util::FutureExt;

use noir_robot::backend::{JointState, RobotBackend, RobotState, SkillStatus};
use noir_robot::skills::{self, RobotKind, SkillCommand, SkillName, SkillSchema, Workspace};
use noir_robot::{Pose, SkillError};
use tokio::sync::{Notify, mpsc};
use tokio::task::JoinHandle;

use crate::config::{ResolvedTopics, RosConfig};
use crate::error::RosError;
use crate::link::Link;
use crate::msgs::{Header, now_stamp};
use crate::wire::{ControllerState, GoalMessage, StatusMessage, pose_goal};

/// What the background tasks and the caller share.
#[derive(Debug)]
struct Inner {
    status: SkillStatus,
    /// The goal in flight or the last one, and its skill.
    goal: Option<(String, SkillName)>,
    /// Whether NOIR asked the controller to stop the current goal (or gave it up): it is not
    /// sent again, and it is stopped once the controller reports it ended (`ended_there`).
    interrupted_here: bool,
    /// When the current goal's first stop was asked for (for the log's confirmation time).
    stop_asked_at: Option<Instant>,
    /// Whether the controller has sent any status for the current goal (it has the goal).
    acked: bool,
    /// Whether the controller has reported the current goal finished, stopped or aborted.
    ended_there: bool,
    held_object: Option<String>,
    last_error: Option<RosError>,
    statuses_received: u64,
    statuses_ignored: u64,
    /// The last `sensor_msgs/JointState`.
    joints: Vec<JointState>,
}

impl Default for Inner {
    fn default() -> Self {
        Inner {
            status: SkillStatus::Idle,
            goal: None,
            interrupted_here: false,
            stop_asked_at: None,
            acked: false,
            ended_there: false,
            held_object: None,
            last_error: None,
            statuses_received: 0,
            statuses_ignored: 0,
            joints: Vec::new(),
        }
    }
}

/// The state behind a mutex, a condition variable for blocking waits (the synchronous trait)
/// and a [`Notify`] for async ones.
#[derive(Debug, Default)]
pub(crate) struct Shared {
    inner: Mutex<Inner>,
    changed: Condvar,
    notify: Notify,
    /// Heartbeats published (outside the mutex: 10 a second).
    heartbeats_sent: AtomicU64,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A panic while holding the lock leaves plain data behind; keep going with it.
        self.inner.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn wake(&self) {
        self.changed.notify_all();
        self.notify.notify_waiters();
    }

    pub(crate) fn record_error(&self, e: RosError) {
        self.lock().last_error = Some(e);
        self.wake();
    }

    fn is_current(&self, goal_id: &str) -> bool {
        let g = self.lock();
        !g.interrupted_here && g.goal.as_ref().is_some_and(|(id, _)| id == goal_id)
    }

    fn is_goal(g: &Inner, goal_id: &str) -> bool {
        g.goal.as_ref().is_some_and(|(id, _)| id == goal_id)
    }

    /// Blocks the thread until `done` holds or `timeout` passes; true if it holds.
    fn block_until(&self, timeout: Duration, done: impl Fn(&Inner) -> bool) -> bool {
        let deadline = Instant::now() + timeout;
        let mut g = self.lock();
        while !done(&g) {
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            g = match self.changed.wait_timeout(g, deadline - now) {
                Ok((g, _)) => g,
                Err(p) => p.into_inner().0,
            };
        }
        true
    }

    /// Marks the current goal `goal_id` as one NOIR wants stopped; false if it is not current.
    fn ask_stop(g: &mut Inner, goal_id: &str) -> bool {
        if !Self::is_goal(g, goal_id) {
            return false;
        }
        g.interrupted_here = true;
        g.stop_asked_at.get_or_insert_with(Instant::now);
        true
    }

    /// Waits until `done` holds or `timeout` passes; true if it holds.
    async fn wait_until(&self, timeout: Duration, done: impl Fn(&Inner) -> bool) -> bool {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let notified = self.notify.notified();
            tokio::pin!(notified);
            // Registered before the check, so a change between check and wait is not missed.
            notified.as_mut().enable();
            if done(&self.lock()) {
                return true;
            }
            if tokio::time::timeout_at(deadline, notified).await.is_err() {
                return done(&self.lock());
            }
        }
    }

    /// The goal could not be delivered (never acknowledged, or the link failed): it ends as
    /// interrupted on waypoint 0, the error is kept for [`RosBackend::last_error`], and it
    /// counts as a goal to stop (the caller sends the stop: a controller that got it without
    /// its acknowledgement reaching us must not run it).
    fn fail(&self, goal_id: &str, e: RosError) {
        tracing::warn!(goal_id, error = %e, "ROS goal given up");
        let mut g = self.lock();
        if let Some((id, skill)) = &g.goal
            && id == goal_id
            && g.status.is_running()
        {
            g.status = SkillStatus::Interrupted {
                skill: *skill,
                waypoint: 0,
            };
        }
        Self::ask_stop(&mut g, goal_id);
        g.last_error = Some(e);
        drop(g);
        self.wake();
    }

    /// A stop of `goal_id` repeated for `waited_s` without the controller reporting the goal
    /// ended. Acknowledged: it may still be moving, so the status stays `Running` (the stop
    /// is unconfirmed, [`RosBackend::stop_confirmed`]). Never acknowledged: no sign that any
    /// controller has it, so it ends interrupted on waypoint 0 like a goal given up.
    fn stop_unanswered(&self, goal_id: &str, topics: &ResolvedTopics, waited_s: f64) {
        let mut g = self.lock();
        if !Self::is_goal(&g, goal_id) || g.ended_there {
            return;
        }
        if g.acked {
            tracing::warn!(
                goal_id,
                waited_s,
                "the controller has not confirmed the stop: the robot may still be moving"
            );
            g.last_error = Some(RosError::NoController {
                topic: topics.stop.clone(),
                waited_s,
            });
        } else {
            tracing::warn!(
                goal_id,
                waited_s,
                "no controller acknowledged the goal or its stop"
            );
            if let (SkillStatus::Running { .. }, Some((_, skill))) = (&g.status, &g.goal) {
                g.status = SkillStatus::Interrupted {
                    skill: *skill,
                    waypoint: 0,
                };
            }
            g.last_error = Some(RosError::NoController {
                topic: topics.command.clone(),
                waited_s,
            });
        }
        drop(g);
        self.wake();
    }

    /// The link has gone (connection closed): a running goal's fate is unknown, so it ends
    /// as interrupted where it was last reported, with the reason kept. (The robot halts by
    /// the controller's deadman: the heartbeat does not reach it over a closed link either.)
    pub(crate) fn link_lost(&self, e: RosError) {
        let mut g = self.lock();
        if let SkillStatus::Running {
            skill, waypoint, ..
        } = g.status
        {
            g.status = SkillStatus::Interrupted { skill, waypoint };
        }
        g.last_error = Some(e);
        drop(g);
        self.wake();
    }

    /// A joint state: names with positions and (when given) speeds.
    pub(crate) fn on_joint_state(&self, names: &[String], position: &[f64], velocity: &[f64]) {
        let joints = names
            .iter()
            .zip(position)
            .enumerate()
            .map(|(i, (name, p))| JointState {
                name: name.clone(),
                position: *p,
                velocity: velocity.get(i).copied().unwrap_or(0.0),
            })
            .collect();
        self.lock().joints = joints;
    }

    /// A rosbridge frame: a `publish` on the status topic carries a status, one on the joint
    /// states topic a joint state; a `status` op at level `error` is the server refusing
    /// something we sent.
    pub(crate) fn on_rosbridge_text(&self, topics: &ResolvedTopics, text: &str) {
        let v: serde_json::Value = match serde_json::from_str(text) {
            Ok(v) => v,
            Err(e) => {
                return self.record_error(RosError::BadMessage {
                    topic: topics.status.clone(),
                    message: format!("rosbridge frame is not JSON: {e}"),
                });
            }
        };
        let topic = v["topic"].as_str();
        match v["op"].as_str() {
            Some("publish") if topic == Some(topics.status.as_str()) => {
                match v["msg"]["data"].as_str() {
                    Some(data) => self.on_status_text(&topics.status, data),
                    None => self.record_error(RosError::BadMessage {
                        topic: topics.status.clone(),
                        message: "publish without msg.data string".into(),
                    }),
                }
            }
            Some("publish") if topic.is_some() && topic == topics.joint_states.as_deref() => {
                let m = &v["msg"];
                let strings = |k: &str| -> Vec<String> {
                    m[k].as_array()
                        .map(|a| {
                            a.iter()
                                .filter_map(|x| x.as_str().map(String::from))
                                .collect()
                        })
                        .unwrap_or_default()
                };
                let numbers = |k: &str| -> Vec<f64> {
                    m[k].as_array()
                        .map(|a| a.iter().filter_map(serde_json::Value::as_f64).collect())
                        .unwrap_or_default()
                };
                self.on_joint_state(&strings("name"), &numbers("position"), &numbers("velocity"));
            }
            Some("status") if v["level"].as_str() == Some("error") => {
                self.record_error(RosError::Topic {
                    topic: v["id"].as_str().unwrap_or("rosbridge").into(),
                    message: v["msg"].as_str().unwrap_or("error").into(),
                })
            }
            _ => {}
        }
    }

    /// One status message from the controller, as JSON (ROS 1, rosbridge).
    pub(crate) fn on_status_text(&self, topic: &str, text: &str) {
        match serde_json::from_str(text) {
            Ok(m) => self.on_status(topic, m),
            Err(e) => self.record_error(RosError::BadMessage {
                topic: topic.into(),
                message: e.to_string(),
            }),
        }
    }

    /// One status from the controller (any wire; `_from` names where it came from).
    pub(crate) fn on_status(&self, _from: &str, msg: StatusMessage) {
        let mut g = self.lock();
        g.statuses_received += 1;
        let skill = match &g.goal {
            Some((id, skill)) if *id == msg.goal_id => *skill,
            _ => {
                // A status of an earlier goal (or another NOIR's): not ours to act on.
                g.statuses_ignored += 1;
                return;
            }
        };
        g.acked = true;
        if !matches!(msg.state, ControllerState::Running { .. }) {
            g.ended_there = true;
            if let Some(t) = g.stop_asked_at.filter(|_| g.interrupted_here) {
                tracing::debug!(
                    goal_id = msg.goal_id,
                    after_ms = t.elapsed().as_secs_f64() * 1e3,
                    "the controller confirmed the stop"
                );
            }
        }
        let last_waypoint = match g.status {
            SkillStatus::Running { waypoint, .. } | SkillStatus::Interrupted { waypoint, .. } => {
                waypoint
            }
            _ => 0,
        };
        match msg.state {
            ControllerState::Running {
                waypoint,
                n_waypoints,
            } => {
                // Progress is reported while a stop is on its way too: the robot is moving
                // until the controller says it stopped.
                if g.status.is_running() {
                    g.status = SkillStatus::Running {
                        skill,
                        waypoint,
                        n_waypoints,
                    };
                }
            }
            ControllerState::Done { held_object } => {
                g.held_object = held_object.clone();
                // Interrupted here and done there (the stop crossed the finish): the robot has
                // stopped either way; keep the interruption the session asked for.
                g.status = if g.interrupted_here {
                    SkillStatus::Interrupted {
                        skill,
                        waypoint: last_waypoint,
                    }
                } else {
                    SkillStatus::Done { skill, held_object }
                };
            }
            ControllerState::Interrupted { waypoint, reason } => {
                g.status = SkillStatus::Interrupted { skill, waypoint };
                // Stopped without NOIR asking (its deadman, the lab's e-stop): say why.
                if !g.interrupted_here
                    && let Some(reason) = reason
                {
                    tracing::warn!(
                        goal_id = msg.goal_id,
                        reason,
                        "the controller stopped the skill"
                    );
                    g.last_error = Some(RosError::Stopped {
                        goal_id: msg.goal_id,
                        reason,
                    });
                }
            }
            ControllerState::Aborted { reason } => {
                g.status = SkillStatus::Interrupted {
                    skill,
                    waypoint: last_waypoint,
                };
                g.last_error = Some(RosError::Aborted {
                    goal_id: msg.goal_id,
                    reason,
                });
            }
        }
        drop(g);
        self.wake();
    }
}

/// One goal for the sending task.
#[derive(Debug)]
struct Outgoing {
    goal: GoalMessage,
    pose: Option<Pose>,
}

/// Counters for tests and the session's log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkStats {
    /// Goals started (each published at least once unless it was given up or interrupted
    /// before the first send).
    pub goals_sent: u64,
    /// Status messages received for any goal.
    pub statuses_received: u64,
    /// Of those, the ones about another goal.
    pub statuses_ignored: u64,
    /// Heartbeats published since connecting.
    pub heartbeats_sent: u64,
}

/// A robot behind ROS (see the crate docs and docs/robot-bridge.md for the wire).
#[derive(Debug)]
pub struct RosBackend {
    config: RosConfig,
    topics: ResolvedTopics,
    workspace: Workspace,
    link: Arc<Link>,
    shared: Arc<Shared>,
    goals: mpsc::UnboundedSender<Outgoing>,
    stops: mpsc::UnboundedSender<Option<String>>,
    tasks: Vec<JoinHandle<()>>,
    /// The runtime it was connected on: a drop mid-skill repeats its stop there.
    runtime: tokio::runtime::Handle,
    run_id: u128,
    goals_sent: u64,
    started: Instant,
}

/// How long a drop mid-skill blocks for the controller to confirm its stop (at most
/// `wait_for_controller_s`); the stop goes on being repeated on the runtime after that.
const DROP_CONFIRM_WAIT: Duration = Duration::from_millis(500);

/// Dropped while NOIR's goal may be moving the robot (running, or a stop not yet confirmed):
/// a stop goes out before the tasks end. On ROS 1 it is queued for the controller's connection
/// here and now (the publish is ready at once), so it leaves even if no task runs again (a
/// runtime shutting down); then it is repeated on the runtime until the controller confirms or
/// `wait_for_controller_s` passes. If the controller acknowledged the goal, the drop waits up
/// to 0.5 s for it to confirm, where blocking is allowed (not on a current-thread runtime,
/// where it would starve the very tasks that read the answer). The heartbeat ends with the
/// drop, so the controller's deadman halts the robot anyway should every stop be lost.
impl Drop for RosBackend {
    fn drop(&mut self) {
        let (goal_id, acked) = {
            let mut g = self.shared.lock();
            let moving = !g.ended_there && (g.status.is_running() || g.interrupted_here);
            let goal_id = match g.goal.clone() {
                Some((id, _)) if moving => Shared::ask_stop(&mut g, &id).then_some(id),
                _ => None,
            };
            (goal_id, g.acked)
        };
        for t in &self.tasks {
            t.abort();
        }
        let Some(goal_id) = goal_id else { return };
        self.shared.wake();
        tracing::info!(goal_id, "ROS backend dropped mid-skill: stopping the robot");
        let sent = match self.link.publish_stop(&self.topics.stop).now_or_never() {
            Some(Ok(())) => true,
            Some(Err(e)) => {
                tracing::warn!(error = %e, "the stop on drop could not be published");
                false
            }
            None => false,
        };
        let wait = Duration::from_secs_f64(self.config.wait_for_controller_s);
        let period = Duration::from_secs_f64(self.config.goal_resend_s);
        self.runtime.spawn(repeat_stop(
            self.link.clone(),
            self.shared.clone(),
            Some(goal_id.clone()),
            self.topics.clone(),
            (wait, period),
            sent,
        ));
        let id = goal_id.as_str();
        let ended = |g: &Inner| !Shared::is_goal(g, id) || g.ended_there;
        // A controller that never answered the goal is not waited for.
        let wait = if acked {
            wait.min(DROP_CONFIRM_WAIT)
        } else {
            Duration::ZERO
        };
        let confirmed = match tokio::runtime::Handle::try_current().map(|h| h.runtime_flavor()) {
            Ok(tokio::runtime::RuntimeFlavor::MultiThread) => {
                tokio::task::block_in_place(|| self.shared.block_until(wait, ended))
            }
            Ok(_) => false,
            Err(_) => self.shared.block_until(wait, ended),
        };
        if confirmed {
            tracing::info!(goal_id, "the controller confirmed the stop on drop");
        } else {
            tracing::warn!(
                goal_id,
                "the stop on drop is not confirmed yet (still repeated; the deadman is the backstop)"
            );
        }
    }
}

impl RosBackend {
    /// Checks the config, connects (master or rosbridge server) and starts the sending tasks
    /// on the current tokio runtime.
    pub async fn connect(config: RosConfig) -> Result<RosBackend, RosError> {
        let topics = config.check()?;
        let shared = Arc::new(Shared::default());
        let link = Arc::new(Link::connect(&config, &topics, shared.clone()).await?);
        let (goals, goal_rx) = mpsc::unbounded_channel();
        let (stops, stop_rx) = mpsc::unbounded_channel();
        let run_id = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_millis())
            .unwrap_or(0);
        let tasks = vec![
            tokio::spawn(send_heartbeats(
                link.clone(),
                shared.clone(),
                topics.heartbeat.clone(),
                Duration::from_secs_f64(config.heartbeat_period_s),
                format!("noir-{run_id}"),
            )),
            tokio::spawn(send_goals(
                link.clone(),
                shared.clone(),
                goal_rx,
                stops.clone(),
                topics.clone(),
                config.clone(),
            )),
            tokio::spawn(send_stops(
                link.clone(),
                shared.clone(),
                stop_rx,
                topics.clone(),
                config.clone(),
            )),
        ];
        Ok(RosBackend {
            runtime: tokio::runtime::Handle::current(),
            workspace: config.workspace(),
            config,
            topics,
            link,
            shared,
            goals,
            stops,
            tasks,
            run_id,
            goals_sent: 0,
            started: Instant::now(),
        })
    }

    /// The resolved topic names.
    pub fn topics(&self) -> &ResolvedTopics {
        &self.topics
    }

    /// The settings it runs with.
    pub fn config(&self) -> &RosConfig {
        &self.config
    }

    /// Whether the controller has acknowledged the current goal (sent any status for it).
    pub fn goal_acknowledged(&self) -> bool {
        self.shared.lock().acked
    }

    /// Whether the controller has confirmed the stop NOIR asked for the current goal: false
    /// from the stop ([`RobotBackend::interrupt`], a goal given up unacknowledged, the drop)
    /// until the controller reports the goal ended (`interrupted`, `done` or `aborted`); true
    /// when no stop was asked for. After `interrupt` the status stays `Running` while this is
    /// false (an unconfirmed stop is not a stopped robot), so a new goal is refused as `Busy`.
    /// A goal given up unacknowledged is `Interrupted` at waypoint 0 with this still false: no
    /// controller said it had the goal, nor that it stopped.
    pub fn stop_confirmed(&self) -> bool {
        let g = self.shared.lock();
        !g.interrupted_here || g.ended_there
    }

    /// The last problem on the link (undeliverable goal, unreadable status, abort), if any.
    pub fn last_error(&self) -> Option<RosError> {
        self.shared.lock().last_error.clone()
    }

    /// The current or last skill's status.
    pub fn status(&self) -> SkillStatus {
        self.shared.lock().status.clone()
    }

    /// The goal id of the current or last goal.
    pub fn goal_id(&self) -> Option<String> {
        self.shared.lock().goal.as_ref().map(|(id, _)| id.clone())
    }

    /// Counters.
    pub fn stats(&self) -> LinkStats {
        let g = self.shared.lock();
        LinkStats {
            goals_sent: self.goals_sent,
            statuses_received: g.statuses_received,
            statuses_ignored: g.statuses_ignored,
            heartbeats_sent: self.shared.heartbeats_sent.load(Ordering::Relaxed),
        }
    }

    /// Every check that needs no robot: the right robot, nothing running, parameters within
    /// the schema (Franka's workspace), known named poses and object ids (Tiago).
    pub fn validate(&self, command: &SkillCommand) -> Result<(), SkillError> {
        let skill = command.skill();
        if skill.robot() != self.config.robot {
            return Err(SkillError::WrongRobot {
                skill,
                robot: self.config.robot,
            });
        }
        if let SkillStatus::Running { skill: running, .. } = self.status() {
            return Err(SkillError::Busy { skill, running });
        }
        match command {
            SkillCommand::Navigating { pose_id } => {
                if !self.config.named_poses.contains_key(pose_id) {
                    return Err(SkillError::UnknownPose {
                        skill,
                        parameter: "pose_id".into(),
                        pose_id: pose_id.clone(),
                    });
                }
            }
            SkillCommand::PickingById { object_id }
            | SkillCommand::PlacingById { object_id }
            | SkillCommand::PouringById { object_id }
            | SkillCommand::Dropping { object_id } => {
                let known = if self.config.object_ids.is_empty() {
                    !object_id.is_empty()
                } else {
                    self.config.object_ids.contains(object_id)
                };
                if !known {
                    return Err(SkillError::UnknownObject {
                        skill,
                        parameter: "object_id".into(),
                        object_id: object_id.clone(),
                    });
                }
            }
            _ => command.check_params(&self.workspace)?,
        }
        Ok(())
    }

    /// Waits (async) until the skill is no longer running or `timeout` has passed; returns the
    /// status then.
    pub async fn wait_settled(&self, timeout: Duration) -> SkillStatus {
        self.shared
            .wait_until(timeout, |g| !g.status.is_running())
            .await;
        self.status()
    }

    /// Waits (async) until `pred` holds for the status or `timeout` passes; whether it holds.
    pub async fn wait_for(&self, timeout: Duration, pred: impl Fn(&SkillStatus) -> bool) -> bool {
        self.shared.wait_until(timeout, |g| pred(&g.status)).await
    }
}

/// Publishes the heartbeat every `period` until aborted (the backend's drop). A failed publish
/// is kept in `last_error` once per run of failures, not ten times a second.
async fn send_heartbeats(
    link: Arc<Link>,
    shared: Arc<Shared>,
    topic: String,
    period: Duration,
    frame_id: String,
) {
    let mut ticks = tokio::time::interval(period);
    // Late (a busy runtime): send at once and keep the period from then, no burst.
    ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut seq: u32 = 0;
    let mut failing = false;
    loop {
        ticks.tick().await;
        seq = seq.wrapping_add(1);
        let msg = Header {
            seq,
            stamp: now_stamp(),
            frame_id: frame_id.clone(),
        };
        match link.publish_heartbeat(&topic, &msg).await {
            Ok(()) => {
                failing = false;
                shared.heartbeats_sent.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => {
                if !failing {
                    tracing::warn!(error = %e, "the heartbeat cannot be published");
                    shared.record_error(e);
                }
                failing = true;
            }
        }
    }
}

/// Sends each goal and re-sends it every `goal_resend_s` until the controller acknowledges it
/// (any status with its goal id) or `wait_for_controller_s` passes. Why: ROS 1 drops a message
/// published before a subscriber's connection is up (and roslibrust cannot tell whether one
/// is), rosbridge cannot tell either; an unacknowledged goal is given up visibly instead, and
/// a stop is sent for it (a controller may have it with only its acknowledgement lost).
/// The controller ignores a goal id it already has, so the repeats are harmless.
async fn send_goals(
    link: Arc<Link>,
    shared: Arc<Shared>,
    mut rx: mpsc::UnboundedReceiver<Outgoing>,
    stops: mpsc::UnboundedSender<Option<String>>,
    topics: ResolvedTopics,
    config: RosConfig,
) {
    let wait = Duration::from_secs_f64(config.wait_for_controller_s);
    let period = Duration::from_secs_f64(config.goal_resend_s);
    let mut seq: u32 = 0;
    while let Some(goal) = rx.recv().await {
        let t0 = Instant::now();
        let Outgoing { goal, pose } = goal;
        loop {
            if !shared.is_current(&goal.goal_id) {
                break; // interrupted (or replaced): never send it again
            }
            if let Err(e) = link.publish_command(&topics.command, &goal).await {
                shared.fail(&goal.goal_id, e);
                let _ = stops.send(Some(goal.goal_id.clone()));
                break;
            }
            if let (Some(pose), Some(topic)) = (pose, &topics.pose_goal) {
                seq = seq.wrapping_add(1);
                if let Err(e) = link.publish_pose(topic, &pose, &config.frame_id, seq).await {
                    shared.record_error(e);
                }
            }
            let id = goal.goal_id.as_str();
            let acked = shared
                .wait_until(period, |g| {
                    !Shared::is_goal(g, id) || g.interrupted_here || g.acked
                })
                .await;
            if acked {
                break;
            }
            if t0.elapsed() >= wait {
                shared.fail(
                    &goal.goal_id,
                    RosError::NoController {
                        topic: topics.command.clone(),
                        waited_s: t0.elapsed().as_secs_f64(),
                    },
                );
                // The stop task ends with the backend, and so would the goal: nothing to
                // tell if the send fails.
                let _ = stops.send(Some(goal.goal_id.clone()));
                break;
            }
        }
    }
}

/// Publishes each stop asked for, one after the other ([`repeat_stop`]).
async fn send_stops(
    link: Arc<Link>,
    shared: Arc<Shared>,
    mut rx: mpsc::UnboundedReceiver<Option<String>>,
    topics: ResolvedTopics,
    config: RosConfig,
) {
    let wait = Duration::from_secs_f64(config.wait_for_controller_s);
    let period = Duration::from_secs_f64(config.goal_resend_s);
    while let Some(goal_id) = rx.recv().await {
        let timing = (wait, period);
        repeat_stop(
            link.clone(),
            shared.clone(),
            goal_id,
            topics.clone(),
            timing,
            false,
        )
        .await;
    }
}

/// Publishes a stop at once (unless `already_sent`), and again every `period` until the
/// controller reports the goal ended (or another goal started, or `wait` passes:
/// [`Shared::stop_unanswered`]), for the same reason goals are repeated. A stop with no goal
/// running goes out once.
async fn repeat_stop(
    link: Arc<Link>,
    shared: Arc<Shared>,
    goal_id: Option<String>,
    topics: ResolvedTopics,
    (wait, period): (Duration, Duration),
    already_sent: bool,
) {
    let t0 = Instant::now();
    let mut send = !already_sent;
    loop {
        if send && let Err(e) = link.publish_stop(&topics.stop).await {
            tracing::warn!(error = %e, "the stop cannot be published");
            shared.record_error(e);
            return;
        }
        send = true;
        let Some(id) = goal_id.as_deref() else { return };
        let ended = shared
            .wait_until(period, |g| !Shared::is_goal(g, id) || g.ended_there)
            .await;
        if ended {
            return;
        }
        if t0.elapsed() >= wait {
            shared.stop_unanswered(id, &topics, t0.elapsed().as_secs_f64());
            return;
        }
    }
}

impl RobotBackend for RosBackend {
    fn robot(&self) -> RobotKind {
        self.config.robot
    }

    fn skill_schemas(&self) -> Vec<SkillSchema> {
        let pose_ids: Vec<String> = self.config.named_poses.keys().cloned().collect();
        skills::schemas(self.config.robot, &self.workspace, &pose_ids)
    }

    fn start_skill(&mut self, command: &SkillCommand) -> Result<(), SkillError> {
        self.validate(command)?;
        self.goals_sent += 1;
        let goal_id = format!("noir-{}-{}", self.run_id, self.goals_sent);
        let msg = GoalMessage {
            goal_id: goal_id.clone(),
            robot: self.config.robot,
            command: command.clone(),
        };
        let skill = command.skill();
        {
            let mut g = self.shared.lock();
            g.goal = Some((goal_id.clone(), skill));
            g.interrupted_here = false;
            g.stop_asked_at = None;
            g.acked = false;
            g.ended_there = false;
            g.status = SkillStatus::Running {
                skill,
                waypoint: 0,
                n_waypoints: 0,
            };
        }
        let out = Outgoing {
            goal: msg,
            pose: pose_goal(command, &self.config),
        };
        if self.goals.send(out).is_err() {
            self.shared.fail(
                &goal_id,
                RosError::Closed {
                    uri: self.link.uri().into(),
                },
            );
        }
        Ok(())
    }

    /// Blocks for up to `duration_s` of real time while the skill runs. Call it from a
    /// blocking thread (`spawn_blocking`), not from an async task. After [`interrupt`] it goes
    /// on returning `Running` until the controller confirms the stop: a caller that bounds
    /// its wait sees an unconfirmed stop as a skill still running.
    ///
    /// [`interrupt`]: RobotBackend::interrupt
    fn advance(&mut self, duration_s: f64) -> SkillStatus {
        let timeout = if duration_s.is_finite() && duration_s > 0.0 {
            Duration::from_secs_f64(duration_s.min(3600.0))
        } else {
            Duration::ZERO
        };
        let deadline = Instant::now() + timeout;
        let mut g = self.shared.lock();
        while g.status.is_running() {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            g = match self.shared.changed.wait_timeout(g, deadline - now) {
                Ok((g, _)) => g,
                Err(p) => p.into_inner().0,
            };
        }
        g.status.clone()
    }

    /// Asks the controller to stop: the stop goes out at once and is repeated until the
    /// controller reports the goal ended, for up to `wait_for_controller_s`. The status does
    /// not change here: it becomes `Interrupted` when the controller reports the goal
    /// interrupted, done or aborted (the robot has stopped either way), and stays `Running`
    /// while it has not ([`RosBackend::stop_confirmed`]), also after the repeats gave up
    /// (`last_error` then names the stop topic). Calling it again sends the stop again.
    fn interrupt(&mut self) {
        let mut g = self.shared.lock();
        let running = match (&g.status, g.goal.clone()) {
            (SkillStatus::Running { .. }, Some((id, _))) => {
                Shared::ask_stop(&mut g, &id);
                Some(id)
            }
            _ => None,
        };
        drop(g);
        // Wakes the goal sender, which then stops repeating the goal.
        self.shared.wake();
        // Always sent, running or not: a stop is harmless, a missed one is not.
        if self.stops.send(running).is_err() {
            self.shared.record_error(RosError::Closed {
                uri: self.link.uri().into(),
            });
        }
    }

    /// The skill, what the controller said is held, the time since connecting and the last
    /// joint state (`topics.joint_states`); the gripper opening is the sum of the joints named
    /// `*finger_joint*` (Panda: `panda_finger_joint1/2`, Tiago: `gripper_*_finger_joint`), each
    /// a finger's distance from the centre. Tool and base poses and the scene's objects are not
    /// read from ROS yet (identity / empty).
    fn state(&self) -> RobotState {
        let g = self.shared.lock();
        RobotState {
            robot: self.config.robot,
            time_s: self.started.elapsed().as_secs_f64(),
            joints: g.joints.clone(),
            gripper_opening_m: g
                .joints
                .iter()
                .filter(|j| j.name.contains("finger_joint"))
                .map(|j| j.position)
                .sum(),
            tcp: Pose::IDENTITY,
            base: Pose::IDENTITY,
            held_object: g.held_object.clone(),
            objects: Vec::new(),
            skill: g.status.clone(),
        }
    }
}
