//! The lab's side of the contract, as a reference: a ROS 1 node that takes NOIR's goals, runs
//! them on any [`RobotBackend`] and reports like docs/robot-bridge.md asks (acknowledge at once,
//! ignore repeats, progress per waypoint, stop on `skill/stop`, `aborted` with the refusal, and
//! the deadman: halt when NOIR's heartbeat stops). With NOIR's simulator as the backend it is a
//! stand-in robot for tests and demos; a lab can copy it and put its own robot behind the same
//! trait.

use std::collections::HashSet;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use noir_robot::backend::{RobotBackend, SkillStatus};
use roslibrust::ros1::NodeHandle;
use tokio::sync::mpsc as async_mpsc;
use tokio::task::JoinHandle;

use crate::config::RosConfig;
use crate::error::RosError;
use crate::msgs::{Header, JointStateMsg, StdEmpty, StdString, now_stamp};
use crate::wire::{ControllerState, GoalMessage, StatusMessage};

/// A running controller node; dropping it stops the node and its robot thread.
#[derive(Debug)]
pub struct ControllerHandle {
    tasks: Vec<JoinHandle<()>>,
    robot: Option<std::thread::JoinHandle<()>>,
    _node: NodeHandleDebug,
}

/// NodeHandle has no Debug; this keeps the node alive inside a Debug struct.
struct NodeHandleDebug(#[allow(dead_code)] NodeHandle);

impl std::fmt::Debug for NodeHandleDebug {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("NodeHandle")
    }
}

impl Drop for ControllerHandle {
    fn drop(&mut self) {
        // Aborting the reader tasks drops the event sender, which ends the robot thread.
        for t in &self.tasks {
            t.abort();
        }
        if let Some(r) = self.robot.take() {
            let _ = r.join();
        }
    }
}

/// What reaches the robot thread from a wire (ROS 1 topics here, the ROS 2 action in
/// `crate::ros2::controller`).
pub(crate) enum Event {
    /// A goal, parsed (a goal without a readable id has nobody to answer and is dropped by
    /// the wire).
    Goal(GoalMessage),
    Stop,
    /// A heartbeat, stamped when the reader got it (not when the robot thread looks).
    Heartbeat(Instant),
}

/// How the robot thread runs a skill.
#[derive(Debug, Clone, Copy)]
pub struct Pacing {
    /// Robot time per `advance` call, s.
    pub step_s: f64,
    /// Real time slept after each call (zero: as fast as the backend goes).
    pub sleep: Duration,
}

/// Starts the controller node `node_name` on the master in `config`, serving the topics of
/// `config` with `robot` run on its own thread. Boxed: a simulator is large, and a future
/// holding it by value would be too.
///
/// The deadman (`config.deadman_timeout_s`, 0.3 s by default): a running skill is interrupted
/// when no heartbeat arrived on `topics.heartbeat` for that long, and reported `interrupted`
/// with the reason. A goal is started only while heartbeats arrive: one that comes with none
/// in the last `deadman_timeout_s` waits (unacknowledged) up to [`FIRST_HEARTBEAT_WAIT`] for
/// one, then is `aborted` (refused before moving, rather than moved and halted a moment
/// later). Any heartbeat on the topic counts, whoever sent it.
pub async fn spawn_controller(
    robot: Box<dyn RobotBackend + Send>,
    config: &RosConfig,
    node_name: &str,
    pacing: Pacing,
) -> Result<ControllerHandle, RosError> {
    let topics = config.check()?;
    let uri = config.master_uri.clone();
    let node = NodeHandle::new(&uri, node_name)
        .await
        .map_err(|e| RosError::Connect {
            uri: uri.clone(),
            message: e.to_string(),
        })?;
    let topic_err = |topic: &str, e: roslibrust::ros1::NodeError| RosError::Topic {
        topic: topic.to_owned(),
        message: e.to_string(),
    };
    let mut goals = node
        .subscribe::<StdString>(&topics.command, 8)
        .await
        .map_err(|e| topic_err(&topics.command, e))?;
    let mut stops = node
        .subscribe::<StdEmpty>(&topics.stop, 8)
        .await
        .map_err(|e| topic_err(&topics.stop, e))?;
    let mut heartbeats = node
        .subscribe::<Header>(&topics.heartbeat, 8)
        .await
        .map_err(|e| topic_err(&topics.heartbeat, e))?;
    let status = node
        .advertise::<StdString>(&topics.status, 64, false)
        .await
        .map_err(|e| topic_err(&topics.status, e))?;
    let joints = match &topics.joint_states {
        Some(t) => Some(
            node.advertise::<JointStateMsg>(t, 8, false)
                .await
                .map_err(|e| topic_err(t, e))?,
        ),
        None => None,
    };
    // A std channel: the robot thread waits on it with a timeout (the next step, the deadman).
    // Unbounded: the robot thread drains it every step; goals and stops are few, heartbeats
    // 10 a second.
    let (ev_tx, ev_rx) = mpsc::channel::<Event>();
    let (out_tx, mut out_rx) = async_mpsc::unbounded_channel::<Outgoing>();
    let goal_tx = ev_tx.clone();
    let stop_tx = ev_tx.clone();
    // The readers go on after an unreadable or lagged message (`Some(Err)`): a stop reader
    // that ended there would leave the robot unstoppable. `None`: the node is gone.
    let tasks = vec![
        tokio::spawn(async move {
            while let Some(m) = goals.next().await {
                let Ok(m) = m else { continue };
                // Without a goal id there is nobody to answer.
                let Ok(goal) = serde_json::from_str::<GoalMessage>(&m.data) else {
                    continue;
                };
                if goal_tx.send(Event::Goal(goal)).is_err() {
                    break;
                }
            }
        }),
        tokio::spawn(async move {
            while let Some(m) = stops.next().await {
                if m.is_err() {
                    // Lagged: stops were lost behind others; one more is what they meant.
                    tracing::warn!("stop messages lagged; stopping");
                }
                if stop_tx.send(Event::Stop).is_err() {
                    break;
                }
            }
        }),
        tokio::spawn(async move {
            while let Some(m) = heartbeats.next().await {
                // An unreadable heartbeat is not a sign of a live NOIR; a lagged one is (many
                // arrived), and the next one read counts anyway.
                if m.is_err() {
                    continue;
                }
                if ev_tx.send(Event::Heartbeat(Instant::now())).is_err() {
                    break;
                }
            }
        }),
        tokio::spawn(async move {
            let mut seq = 0u32;
            while let Some(out) = out_rx.recv().await {
                // Publishing only fails once the node is gone; nothing left to tell then.
                match out {
                    Outgoing::Status(s) => {
                        if let Ok(data) = serde_json::to_string(&s) {
                            let _ = status.publish(&StdString { data }).await;
                        }
                    }
                    Outgoing::Joints(mut js) => {
                        if let Some(p) = &joints {
                            seq = seq.wrapping_add(1);
                            js.header.seq = seq;
                            let _ = p.publish(&js).await;
                        }
                    }
                }
            }
        }),
    ];
    let deadman = Deadman {
        timeout: Duration::from_secs_f64(config.deadman_timeout_s),
        first_wait: FIRST_HEARTBEAT_WAIT.max(Duration::from_secs_f64(config.deadman_timeout_s)),
        topic: topics.heartbeat.clone(),
    };
    let stop_topic = topics.stop.clone();
    let robot = std::thread::Builder::new()
        .name("noir-ros-controller".into())
        .spawn(move || run_robot(robot, &ev_rx, &out_tx, pacing, &deadman, &stop_topic))
        .map_err(|e| RosError::Topic {
            topic: topics.command.clone(),
            message: format!("cannot start the robot thread: {e}"),
        })?;
    Ok(ControllerHandle {
        tasks,
        robot: Some(robot),
        _node: NodeHandleDebug(node),
    })
}

/// What the robot thread tells the wire.
pub(crate) enum Outgoing {
    Status(StatusMessage),
    Joints(JointStateMsg),
}

fn joints_of(robot: &dyn RobotBackend) -> JointStateMsg {
    let st = robot.state();
    JointStateMsg {
        header: Header {
            stamp: now_stamp(),
            ..Default::default()
        },
        name: st.joints.iter().map(|j| j.name.clone()).collect(),
        position: st.joints.iter().map(|j| j.position).collect(),
        velocity: st.joints.iter().map(|j| j.velocity).collect(),
        effort: Vec::new(),
    }
}

/// How long a goal that came without a fresh heartbeat waits for one before it is refused (or
/// the deadman's timeout, if longer). Longer than the deadman: a NOIR that has just connected
/// sends its first goal and heartbeats at once, and ROS 1 connects the two topics one by one.
pub const FIRST_HEARTBEAT_WAIT: Duration = Duration::from_secs(1);

/// How many of the backend's smallest steps a halt takes at most to be acted on.
const HALT_STEPS: usize = 10;

/// The deadman's settings.
pub(crate) struct Deadman {
    pub(crate) timeout: Duration,
    /// How long a goal waits for a first heartbeat.
    pub(crate) first_wait: Duration,
    /// For the reasons reported.
    pub(crate) topic: String,
}

impl Deadman {
    /// Whether a heartbeat arrived within the timeout before `now`.
    fn alive(&self, last: Option<Instant>, now: Instant) -> bool {
        last.is_some_and(|t| now.saturating_duration_since(t) <= self.timeout)
    }
}

/// What the robot thread is doing.
struct Robot<'a> {
    robot: Box<dyn RobotBackend + Send>,
    out: &'a async_mpsc::UnboundedSender<Outgoing>,
    seen: HashSet<String>,
    /// The goal being run and the last waypoint reported.
    current: Option<(String, usize)>,
    /// A goal that came while no heartbeat was fresh, and when: started once one arrives,
    /// refused after the deadman's timeout.
    waiting: Option<(GoalMessage, Instant)>,
    last_heartbeat: Option<Instant>,
    /// When the next step of the current goal is due.
    next_step_at: Instant,
}

impl Robot<'_> {
    fn report(&self, goal_id: &str, state: ControllerState) {
        let _ = self.out.send(Outgoing::Status(StatusMessage {
            goal_id: goal_id.to_owned(),
            state,
        }));
    }

    fn joints(&self) {
        let _ = self
            .out
            .send(Outgoing::Joints(joints_of(self.robot.as_ref())));
    }

    fn on_goal(&mut self, goal: GoalMessage, deadman: &Deadman) {
        if !self.seen.insert(goal.goal_id.clone()) {
            return; // a repeat of a goal we have
        }
        let busy = match (&self.current, &self.waiting) {
            (Some((running, _)), _) => Some(running.clone()),
            (None, Some((w, _))) => Some(w.goal_id.clone()),
            (None, None) => None,
        };
        if let Some(running) = busy {
            self.report(
                &goal.goal_id,
                ControllerState::Aborted {
                    reason: format!("busy with {running}"),
                },
            );
            return;
        }
        if deadman.alive(self.last_heartbeat, Instant::now()) {
            self.start(goal);
        } else {
            self.waiting = Some((goal, Instant::now()));
        }
    }

    fn start(&mut self, goal: GoalMessage) {
        match self.robot.start_skill(&goal.command) {
            Ok(()) => {
                let (waypoint, n_waypoints) = match self.robot.advance(0.0) {
                    SkillStatus::Running {
                        waypoint,
                        n_waypoints,
                        ..
                    } => (waypoint, n_waypoints),
                    _ => (0, 0),
                };
                self.report(
                    &goal.goal_id,
                    ControllerState::Running {
                        waypoint,
                        n_waypoints,
                    },
                );
                self.current = Some((goal.goal_id, waypoint));
                self.next_step_at = Instant::now();
            }
            Err(e) => self.report(
                &goal.goal_id,
                ControllerState::Aborted {
                    reason: e.to_string(),
                },
            ),
        }
    }

    /// Stops the current goal (if any) where it is and reports it interrupted with `reason`.
    fn halt(&mut self, reason: String) {
        if let Some((id, last)) = self.current.take() {
            self.robot.interrupt();
            // A backend acts on `interrupt` at its next step (the simulator brakes from there):
            // take the smallest steps it has (one physics step for the simulator) until it
            // says stopped, or it would stay busy with the halted skill and refuse the next.
            let mut status = self.robot.advance(0.0);
            for _ in 0..HALT_STEPS {
                if !status.is_running() {
                    break;
                }
                status = self.robot.advance(f64::MIN_POSITIVE);
            }
            let waypoint = match status {
                SkillStatus::Interrupted { waypoint, .. } => waypoint,
                _ => last,
            };
            self.report(
                &id,
                ControllerState::Interrupted {
                    waypoint,
                    reason: Some(reason),
                },
            );
            self.joints();
        }
    }

    fn on_event(&mut self, event: Event, deadman: &Deadman, stop_topic: &str) {
        match event {
            Event::Goal(goal) => self.on_goal(goal, deadman),
            Event::Stop => {
                self.halt(format!("stop requested on {stop_topic}"));
                // A stop also ends a goal that has not started yet.
                if let Some((goal, _)) = self.waiting.take() {
                    self.report(
                        &goal.goal_id,
                        ControllerState::Interrupted {
                            waypoint: 0,
                            reason: Some(format!(
                                "stop requested on {stop_topic} before it started"
                            )),
                        },
                    );
                }
            }
            Event::Heartbeat(t) => self.last_heartbeat = Some(t),
        }
    }

    /// One step of the current goal, with its progress or end reported.
    fn step(&mut self, pacing: Pacing) {
        let Some((id, last)) = &mut self.current else {
            return;
        };
        let status = self.robot.advance(pacing.step_s);
        let _ = self
            .out
            .send(Outgoing::Joints(joints_of(self.robot.as_ref())));
        let ended = match status {
            SkillStatus::Running {
                waypoint,
                n_waypoints,
                ..
            } => {
                if waypoint != *last {
                    *last = waypoint;
                    let _ = self.out.send(Outgoing::Status(StatusMessage {
                        goal_id: id.clone(),
                        state: ControllerState::Running {
                            waypoint,
                            n_waypoints,
                        },
                    }));
                }
                None
            }
            SkillStatus::Done { held_object, .. } => Some(ControllerState::Done { held_object }),
            SkillStatus::Interrupted { waypoint, .. } => Some(ControllerState::Interrupted {
                waypoint,
                reason: None,
            }),
            SkillStatus::Idle => Some(ControllerState::Aborted {
                reason: "the robot went idle".into(),
            }),
        };
        if let Some(state) = ended
            && let Some((id, _)) = self.current.take()
        {
            self.report(&id, state);
        }
        self.next_step_at = Instant::now() + pacing.sleep;
    }
}

/// The robot thread: one goal at a time, advanced step by step, with a stop and the deadman
/// seen between steps (the backend's `interrupt` holds the joints where they are). Between
/// steps it waits on the events with a timeout: the next step, or the moment the deadman runs
/// out, whichever is first, so a halt is late by at most the step in progress.
pub(crate) fn run_robot(
    robot: Box<dyn RobotBackend + Send>,
    events: &mpsc::Receiver<Event>,
    out: &async_mpsc::UnboundedSender<Outgoing>,
    pacing: Pacing,
    deadman: &Deadman,
    stop_topic: &str,
) {
    let mut r = Robot {
        robot,
        out,
        seen: HashSet::new(),
        current: None,
        waiting: None,
        last_heartbeat: None,
        next_step_at: Instant::now(),
    };
    r.joints();
    loop {
        let beat_deadline = r.last_heartbeat.map(|t| t + deadman.timeout);
        let deadline = match (&r.current, &r.waiting) {
            (Some(_), _) => Some(match beat_deadline {
                Some(d) => d.min(r.next_step_at),
                None => Instant::now(),
            }),
            (None, Some((_, since))) => Some(*since + deadman.first_wait),
            (None, None) => None,
        };
        let first = match deadline {
            None => match events.recv() {
                Ok(e) => Some(e),
                Err(_) => return,
            },
            Some(d) => match events.recv_timeout(d.saturating_duration_since(Instant::now())) {
                Ok(e) => Some(e),
                Err(mpsc::RecvTimeoutError::Timeout) => None,
                Err(mpsc::RecvTimeoutError::Disconnected) => return,
            },
        };
        if let Some(e) = first {
            r.on_event(e, deadman, stop_topic);
        }
        // Everything else that is already there, so a burst of heartbeats costs no steps.
        loop {
            match events.try_recv() {
                Ok(e) => r.on_event(e, deadman, stop_topic),
                Err(mpsc::TryRecvError::Empty) => break,
                Err(mpsc::TryRecvError::Disconnected) => return,
            }
        }
        let now = Instant::now();
        let alive = deadman.alive(r.last_heartbeat, now);
        if let Some((goal, since)) = r.waiting.take() {
            if alive {
                r.start(goal);
            } else if now.saturating_duration_since(since) >= deadman.first_wait {
                tracing::warn!(goal_id = goal.goal_id, "goal refused: no heartbeat");
                r.report(
                    &goal.goal_id,
                    ControllerState::Aborted {
                        reason: format!(
                            "deadman: no heartbeat on {} within {:.0} ms, goal refused",
                            deadman.topic,
                            deadman.first_wait.as_secs_f64() * 1e3
                        ),
                    },
                );
            } else {
                r.waiting = Some((goal, since));
            }
        }
        if r.current.is_some() && !alive {
            let silent_ms = r.last_heartbeat.map_or(f64::INFINITY, |t| {
                now.saturating_duration_since(t).as_secs_f64() * 1e3
            });
            tracing::warn!(silent_ms, "deadman: halting the robot");
            r.halt(format!(
                "deadman: no heartbeat on {} for {silent_ms:.0} ms (timeout {:.0} ms)",
                deadman.topic,
                deadman.timeout.as_secs_f64() * 1e3
            ));
        }
        if r.current.is_some() && Instant::now() >= r.next_step_at {
            r.step(pacing);
        }
    }
}
