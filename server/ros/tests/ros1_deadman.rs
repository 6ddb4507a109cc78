//! The deadman and the stop semantics over a real roscore, with NOIR's Franka simulator behind
//! the reference controller node, paced to real time like `noir robot-sim`:
//!
//! - a goal with no heartbeat is refused; heartbeats that stop mid-skill halt the robot within
//!   the deadman's timeout plus one pacing step, and it stays still;
//! - a NOIR process killed with SIGKILL mid-skill (this test binary run again as a child)
//!   halts the robot the same way;
//! - dropping a `RosBackend` mid-skill sends a stop, well before the deadman would act;
//! - with a controller that never confirms, `interrupt()` leaves the skill `Running`
//!   (unconfirmed), and a goal given up unacknowledged is sent a stop.
//!
//! The robot is wrapped in a probe that stamps every `interrupt` and `advance` on the robot's
//! side, in this process's clock, so the halt times are measured where the robot is.

#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::print_stderr,
    clippy::print_stdout
)] // test code

use std::process::Stdio;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use noir_robot::backend::{RobotBackend, RobotState, SkillStatus};
use noir_robot::scene::{SceneSpec, Shape};
use noir_robot::skills::{PickOrientation, RobotKind, SkillCommand, SkillName, SkillSchema};
use noir_robot::{FrankaSim, ObjectSpec, Pose, SkillError};
use noir_ros::controller::{Pacing, spawn_controller};
use noir_ros::msgs::{Header, StdEmpty, StdString, now_stamp};
use noir_ros::wire::{ControllerState, GoalMessage, StatusMessage};
use noir_ros::{RosBackend, RosConfig, Transport};
use roslibrust::ros1::NodeHandle;
use tokio::io::{AsyncBufReadExt, BufReader};

mod common;
use common::{ms, ros_installed, start_roscore};

/// Set for the child process: the master it connects to.
const CHILD_MASTER_ENV: &str = "NOIR_ROS_DEADMAN_CHILD_MASTER";
const CHILD_TEST: &str = "child_noir_killed_mid_skill";

/// `noir robot-sim`'s pacing: 50 ms of robot time, then 50 ms of sleep.
const PACING: Pacing = Pacing {
    step_s: 0.05,
    sleep: Duration::from_millis(50),
};

/// What a halt may take beyond the deadman's timeout and one pacing step on a loaded 2-core
/// machine (debug build): the robot thread's wake-up and one simulator step in progress.
const HALT_SLACK: Duration = Duration::from_millis(250);

const PICK: SkillCommand = SkillCommand::Picking {
    position_m: [0.5, 0.0, 0.02],
    orientation: PickOrientation::TopDown,
};

#[test]
fn deadman_and_stops_over_a_real_roscore() {
    if !ros_installed("deadman_and_stops_over_a_real_roscore") {
        return;
    }
    // SAFETY: the only test this binary runs (the child's is ignored unless asked for), before
    // any other thread exists (the runtime is built below); roslibrust reads ROS_HOSTNAME to
    // choose the address it advertises.
    #[allow(unsafe_code)]
    unsafe {
        std::env::set_var("ROS_HOSTNAME", "127.0.0.1");
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(run());
}

/// The NOIR server that `deadman_and_stops_over_a_real_roscore` kills with SIGKILL: connects
/// a `RosBackend`, starts a pick, says `RUNNING <goal id>` once the robot is on its way, and
/// waits to be killed. Not a test on its own.
#[test]
#[ignore = "the kill -9 child process of deadman_and_stops_over_a_real_roscore"]
fn child_noir_killed_mid_skill() {
    let Some(master_uri) = std::env::var(CHILD_MASTER_ENV).ok() else {
        eprintln!("{CHILD_TEST}: run by deadman_and_stops_over_a_real_roscore, nothing to do");
        return;
    };
    // ROS_HOSTNAME comes from the parent's environment for this process.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let mut backend = RosBackend::connect(RosConfig {
            transport: Transport::Ros1,
            master_uri,
            node_name: "/noir_child".into(),
            connect_timeout_s: 5.0,
            wait_for_controller_s: 10.0,
            ..Default::default()
        })
        .await
        .unwrap();
        backend.start_skill(&PICK).unwrap();
        let on_its_way = backend
            .wait_for(Duration::from_secs(30), |s| {
                matches!(s, SkillStatus::Running { waypoint: 1.., .. })
            })
            .await;
        assert!(
            on_its_way,
            "{:?} {:?}",
            backend.status(),
            backend.last_error()
        );
        println!("RUNNING {}", backend.goal_id().unwrap());
        // Killed here; the heartbeat goes on until then.
        tokio::time::sleep(Duration::from_secs(120)).await;
        panic!("{CHILD_TEST} was not killed");
    });
}

/// What the robot side saw, stamped in this process's clock.
#[derive(Debug, Default)]
struct ProbeLog {
    starts: Vec<Instant>,
    interrupts: Vec<Instant>,
    /// Every `advance`: when it returned, the duration asked, whether still running, and the
    /// arm's joint positions then.
    advances: Vec<(Instant, f64, bool, Vec<f64>)>,
}

/// The simulator with every call logged.
struct Probe {
    sim: FrankaSim,
    log: Arc<Mutex<ProbeLog>>,
}

impl RobotBackend for Probe {
    fn robot(&self) -> RobotKind {
        self.sim.robot()
    }

    fn skill_schemas(&self) -> Vec<SkillSchema> {
        self.sim.skill_schemas()
    }

    fn start_skill(&mut self, command: &SkillCommand) -> Result<(), SkillError> {
        self.sim.start_skill(command)?;
        self.log.lock().unwrap().starts.push(Instant::now());
        Ok(())
    }

    fn advance(&mut self, duration_s: f64) -> SkillStatus {
        let s = self.sim.advance(duration_s);
        let q = self.sim.state().joints.iter().map(|j| j.position).collect();
        self.log
            .lock()
            .unwrap()
            .advances
            .push((Instant::now(), duration_s, s.is_running(), q));
        s
    }

    fn interrupt(&mut self) {
        self.log.lock().unwrap().interrupts.push(Instant::now());
        self.sim.interrupt();
    }

    fn state(&self) -> RobotState {
        self.sim.state()
    }
}

type Statuses = Arc<Mutex<Vec<(Instant, StatusMessage)>>>;

/// Waits for a status of `goal_id` that `pred` accepts; its arrival time and the message.
async fn status_of(
    statuses: &Statuses,
    goal_id: &str,
    timeout: Duration,
    pred: impl Fn(&ControllerState) -> bool,
) -> (Instant, StatusMessage) {
    let t0 = Instant::now();
    loop {
        if let Some(found) = statuses
            .lock()
            .unwrap()
            .iter()
            .find(|(_, m)| m.goal_id == goal_id && pred(&m.state))
        {
            return found.clone();
        }
        assert!(
            t0.elapsed() < timeout,
            "no such status of {goal_id} within {timeout:?}: {:?}",
            statuses
                .lock()
                .unwrap()
                .iter()
                .filter(|(_, m)| m.goal_id == goal_id)
                .collect::<Vec<_>>()
        );
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

/// The first status of `goal_id` within `timeout`, if any.
async fn find_status(
    statuses: &Statuses,
    goal_id: &str,
    timeout: Duration,
) -> Option<(Instant, StatusMessage)> {
    let t0 = Instant::now();
    while t0.elapsed() < timeout {
        if let Some(found) = statuses
            .lock()
            .unwrap()
            .iter()
            .find(|(_, m)| m.goal_id == goal_id)
        {
            return Some(found.clone());
        }
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    None
}

fn reason_of(m: &StatusMessage) -> String {
    match &m.state {
        ControllerState::Interrupted { reason, .. } => reason.clone().unwrap_or_default(),
        ControllerState::Aborted { reason } => reason.clone(),
        other => format!("{other:?}"),
    }
}

/// The halt of the skill started at or after `since`: when the robot was interrupted.
fn halt_after(log: &Arc<Mutex<ProbeLog>>, since: Instant) -> Instant {
    *log.lock()
        .unwrap()
        .interrupts
        .iter()
        .find(|t| **t >= since)
        .expect("the robot was interrupted")
}

/// After the halt at `halt`: the simulator was never advanced by a pacing step again (only
/// the halt's own smallest steps), and its joints have not changed since the halt took effect.
fn assert_still_since(log: &Arc<Mutex<ProbeLog>>, halt: Instant, what: &str) {
    let log = log.lock().unwrap();
    let after: Vec<_> = log.advances.iter().filter(|a| a.0 >= halt).collect();
    assert!(
        after.iter().all(|a| a.1 < PACING.step_s),
        "{what}: the robot was stepped after its halt"
    );
    let stopped = after
        .iter()
        .find(|a| !a.2)
        .expect("the halt took effect on the robot");
    let last = after.last().unwrap();
    assert_eq!(stopped.3, last.3, "{what}: the joints moved after the halt");
    assert!(
        log.starts.iter().all(|s| *s < halt),
        "{what}: a skill started after the halt"
    );
}

fn silence_ms(reason: &str) -> f64 {
    let tail = reason
        .split(" for ")
        .nth(1)
        .expect("a silence in the reason");
    tail.split(" ms").next().unwrap().parse().unwrap()
}

async fn run() {
    let core = start_roscore();
    let master_uri = core.master_uri().to_owned();
    let config = RosConfig {
        transport: Transport::Ros1,
        master_uri: master_uri.clone(),
        connect_timeout_s: 2.0,
        wait_for_controller_s: 10.0,
        ..Default::default()
    };
    let deadman = Duration::from_secs_f64(config.deadman_timeout_s);
    let halt_bound = deadman + PACING.sleep + HALT_SLACK;

    // The master takes a moment: the first node retries until it answers.
    let t0 = Instant::now();
    let test_node = loop {
        match NodeHandle::new(&master_uri, "/deadman_test").await {
            Ok(n) => break n,
            Err(e) => {
                assert!(
                    t0.elapsed() < Duration::from_secs(20),
                    "roscore never came up: {e}"
                );
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    };

    mute_controller(&master_uri).await;

    let scene = SceneSpec {
        objects: vec![ObjectSpec::new(
            "cube",
            "cube.n.05",
            Shape::Box { size_m: [0.04; 3] },
            Pose::at([0.5, 0.0, 0.02]),
            0.05,
        )],
        ..Default::default()
    };
    let log: Arc<Mutex<ProbeLog>> = Arc::default();
    let _controller = spawn_controller(
        Box::new(Probe {
            sim: FrankaSim::new(&scene).unwrap(),
            log: log.clone(),
        }),
        &config,
        "/franka_sim_controller",
        PACING,
    )
    .await
    .unwrap();

    // Every status of the controller, stamped on arrival.
    let statuses: Statuses = Arc::default();
    let mut status_sub = test_node
        .subscribe::<StdString>("/noir/skill/status", 64)
        .await
        .unwrap();
    let sink = statuses.clone();
    tokio::spawn(async move {
        while let Some(m) = status_sub.next().await {
            let Ok(m) = m else { continue };
            if let Ok(s) = serde_json::from_str::<StatusMessage>(&m.data) {
                sink.lock().unwrap().push((Instant::now(), s));
            }
        }
    });

    // (a) A NOIR of our own making, to stop its heartbeat at will: goals and heartbeats by hand.
    let commands = test_node
        .advertise::<StdString>("/noir/skill/command", 8, false)
        .await
        .unwrap();
    let beats = Arc::new(
        test_node
            .advertise::<Header>("/noir/heartbeat", 8, false)
            .await
            .unwrap(),
    );
    let send_goal = |goal_id: String| {
        let json = serde_json::to_string(&GoalMessage {
            goal_id,
            robot: RobotKind::Franka,
            command: PICK,
        })
        .unwrap();
        let commands = &commands;
        async move {
            commands.publish(&StdString { data: json }).await.unwrap();
        }
    };

    // (a1) No heartbeat yet: the goal waits for one, then is refused; the robot never moves.
    // A fresh goal id every round, until our status subscription is connected to hear it.
    let mut refused = None;
    for round in 0..10 {
        let id = format!("by-hand-{round}");
        let t_goal = Instant::now();
        for _ in 0..5 {
            send_goal(id.clone()).await;
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        if let Some((t, m)) = find_status(&statuses, &id, Duration::from_secs(3)).await {
            refused = Some((t.duration_since(t_goal), m));
            break;
        }
    }
    let (refused_after, refused) = refused.expect("the goal without heartbeat is answered");
    assert!(
        matches!(&refused.state, ControllerState::Aborted { reason } if reason.contains("no heartbeat")),
        "{refused:?}"
    );
    assert!(
        log.lock().unwrap().starts.is_empty(),
        "a goal without heartbeat started the robot"
    );

    // (a2) Heartbeats at 10 Hz: the goal runs.
    let beating = Arc::new(AtomicBool::new(true));
    let last_beat: Arc<Mutex<Option<Instant>>> = Arc::default();
    let heart = {
        let (beating, last_beat, beats) = (beating.clone(), last_beat.clone(), beats.clone());
        tokio::spawn(async move {
            let mut seq = 0;
            while beating.load(Ordering::SeqCst) {
                seq += 1;
                let h = Header {
                    seq,
                    stamp: now_stamp(),
                    frame_id: "by-hand".into(),
                };
                // Stamped before it leaves: the controller cannot have it earlier.
                let t = Instant::now();
                beats.publish(&h).await.unwrap();
                *last_beat.lock().unwrap() = Some(t);
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        })
    };
    let mut running = None;
    for round in 0..20 {
        let id = format!("by-hand-beating-{round}");
        for _ in 0..5 {
            send_goal(id.clone()).await;
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let (_, m) = find_status(&statuses, &id, Duration::from_secs(3))
            .await
            .expect("the goal is answered");
        if matches!(m.state, ControllerState::Running { .. }) {
            running = Some(id);
            break;
        }
        // Refused: the heartbeat's connection was not up yet.
    }
    let id = running.expect("a goal with heartbeats runs");
    status_of(&statuses, &id, Duration::from_secs(30), |s| {
        matches!(s, ControllerState::Running { waypoint: 1.., .. })
    })
    .await;
    // It keeps running while the heartbeat goes on (longer than the deadman's timeout).
    tokio::time::sleep(deadman * 2).await;
    assert!(
        log.lock().unwrap().interrupts.is_empty(),
        "halted with heartbeats arriving"
    );
    // (a3) The heartbeat stops: the robot halts.
    beating.store(false, Ordering::SeqCst);
    heart.await.unwrap();
    let t_last = last_beat.lock().unwrap().unwrap();
    let (t_status, m) = status_of(&statuses, &id, Duration::from_secs(5), |s| {
        matches!(s, ControllerState::Interrupted { .. })
    })
    .await;
    let reason = reason_of(&m);
    assert!(reason.contains("deadman"), "{reason}");
    let halt = halt_after(&log, t_last);
    let halt_lat = halt.duration_since(t_last);
    eprintln!(
        "(a) heartbeat stopped mid-skill: robot interrupted {:.0} ms after the last heartbeat \
         was sent (controller: {reason:?}), status back {:.1} ms later; a goal without heartbeat \
         refused {:.0} ms after it was first sent",
        ms(halt_lat),
        ms(t_status.duration_since(halt)),
        ms(refused_after)
    );
    assert!(
        halt_lat >= deadman,
        "halted {halt_lat:?} after the last heartbeat: before the deadman's {deadman:?}"
    );
    assert!(
        halt_lat <= halt_bound,
        "halted {halt_lat:?} after the last heartbeat (bound {halt_bound:?})"
    );
    assert!(silence_ms(&reason) >= ms(deadman), "{reason}");
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert_still_since(&log, halt, "(a)");
    assert!(
        !statuses.lock().unwrap().iter().any(|(t, s)| *t > t_status
            && s.goal_id == id
            && matches!(s.state, ControllerState::Running { .. })),
        "(a): running again after the halt"
    );
    drop(beats);
    drop(commands);

    // (b) The real thing: a NOIR process killed with SIGKILL mid-skill.
    let mut child = tokio::process::Command::new(std::env::current_exe().unwrap())
        .args([
            CHILD_TEST,
            "--exact",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_MASTER_ENV, &master_uri)
        .env("ROS_HOSTNAME", "127.0.0.1")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let child_goal = loop {
        let line = tokio::time::timeout(Duration::from_secs(60), lines.next_line())
            .await
            .expect("the child starts its skill within 60 s")
            .unwrap()
            .expect("the child is still running");
        // libtest's `test NAME ... ` comes first on the same line.
        if let Some((_, id)) = line.split_once("RUNNING ") {
            break id.trim().to_owned();
        }
    };
    // Moving under its heartbeat for a moment, then killed.
    tokio::time::sleep(deadman * 2).await;
    let n_interrupts = log.lock().unwrap().interrupts.len();
    assert_eq!(n_interrupts, 1, "the child's skill halted before the kill");
    let t_kill = Instant::now();
    child.start_kill().unwrap();
    let exit = child.wait().await.unwrap();
    use std::os::unix::process::ExitStatusExt;
    assert_eq!(exit.signal(), Some(9), "{exit:?}");
    let (_, m) = status_of(&statuses, &child_goal, Duration::from_secs(5), |s| {
        matches!(s, ControllerState::Interrupted { .. })
    })
    .await;
    let reason = reason_of(&m);
    assert!(reason.contains("deadman"), "{reason}");
    let halt = halt_after(&log, t_kill);
    let kill_lat = halt.duration_since(t_kill);
    eprintln!(
        "(b) NOIR killed with SIGKILL mid-skill: robot interrupted {:.0} ms after the kill \
         (controller: {reason:?})",
        ms(kill_lat)
    );
    // The last heartbeat left up to one period before the kill.
    assert!(
        kill_lat <= halt_bound,
        "halted {kill_lat:?} after the kill (bound {halt_bound:?})"
    );
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert_still_since(&log, halt, "(b)");

    // (c) A RosBackend dropped mid-skill sends a stop: the controller says it was asked to.
    let mut backend = RosBackend::connect(RosConfig {
        node_name: "/noir_dropped".into(),
        ..config.clone()
    })
    .await
    .unwrap();
    backend.start_skill(&PICK).unwrap();
    assert!(
        backend
            .wait_for(Duration::from_secs(30), |s| matches!(
                s,
                SkillStatus::Running { waypoint: 1.., .. }
            ))
            .await,
        "{:?} {:?}",
        backend.status(),
        backend.last_error()
    );
    assert!(backend.stats().heartbeats_sent > 0);
    let goal_id = backend.goal_id().unwrap();
    let t_drop = Instant::now();
    drop(backend);
    let drop_took = t_drop.elapsed();
    let (_, m) = status_of(&statuses, &goal_id, Duration::from_secs(5), |s| {
        matches!(s, ControllerState::Interrupted { .. })
    })
    .await;
    let reason = reason_of(&m);
    assert!(reason.contains("stop requested"), "{reason}");
    let halt = halt_after(&log, t_drop);
    let drop_lat = halt.duration_since(t_drop);
    eprintln!(
        "(c) RosBackend dropped mid-skill: robot interrupted {:.1} ms after the drop by its stop \
         (controller: {reason:?}); the drop returned after {:.1} ms, confirmed",
        ms(drop_lat),
        ms(drop_took)
    );
    assert!(
        drop_lat < deadman,
        "the stop on drop took {drop_lat:?}: as late as the deadman"
    );
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_still_since(&log, halt, "(c)");

    drop(core);
}

/// (d) A controller that takes goals and never confirms a stop (a hung or broken adapter), on
/// its own namespace: `interrupt()` leaves the skill `Running`, unconfirmed, and a goal given
/// up unacknowledged is sent a stop. And the heartbeat's rate as a subscriber sees it.
async fn mute_controller(master_uri: &str) {
    let mute = NodeHandle::new(master_uri, "/mute_controller")
        .await
        .unwrap();
    let mut goals = mute
        .subscribe::<StdString>("/mute/skill/command", 8)
        .await
        .unwrap();
    let mut stops = mute
        .subscribe::<StdEmpty>("/mute/skill/stop", 8)
        .await
        .unwrap();
    let mut beats = mute
        .subscribe::<Header>("/mute/heartbeat", 8)
        .await
        .unwrap();
    let status = mute
        .advertise::<StdString>("/mute/skill/status", 8, false)
        .await
        .unwrap();
    let mut backend = RosBackend::connect(RosConfig {
        transport: Transport::Ros1,
        master_uri: master_uri.to_owned(),
        node_name: "/noir_mute".into(),
        namespace: "/mute".into(),
        connect_timeout_s: 2.0,
        wait_for_controller_s: 0.5,
        ..Default::default()
    })
    .await
    .unwrap();

    // The heartbeat as the controller receives it: 10 Hz, seq counting up.
    let first = tokio::time::timeout(Duration::from_secs(10), beats.next())
        .await
        .expect("a heartbeat arrives")
        .unwrap()
        .unwrap();
    let t0 = Instant::now();
    let (mut n, mut last_seq, mut last_t, mut max_gap) = (0, first.seq, t0, Duration::ZERO);
    while t0.elapsed() < Duration::from_secs(2) {
        let h = beats.next().await.unwrap().unwrap();
        assert_eq!(h.seq, last_seq + 1, "a heartbeat lost on loopback");
        assert!(h.frame_id.starts_with("noir-"), "{h:?}");
        last_seq = h.seq;
        max_gap = max_gap.max(last_t.elapsed());
        last_t = Instant::now();
        n += 1;
    }
    let period = last_t.duration_since(t0) / n;
    eprintln!(
        "(d) heartbeat at the controller: {n} in 2 s, mean period {:.1} ms, largest gap {:.1} ms",
        ms(period),
        ms(max_gap)
    );
    assert!((80..=120).contains(&period.as_millis()), "{period:?}");

    // A goal never acknowledged is given up, and a stop goes out for it.
    let reach = SkillCommand::Reaching {
        position_m: [0.5, 0.1, 0.3],
        rpy_rad: [std::f64::consts::PI, 0.0, 0.0],
    };
    backend.start_skill(&reach).unwrap();
    let t_goal = Instant::now();
    goals.next().await.unwrap().unwrap();
    let s = backend.wait_settled(Duration::from_secs(3)).await;
    assert!(
        matches!(s, SkillStatus::Interrupted { waypoint: 0, .. }),
        "{s:?}"
    );
    tokio::time::timeout(Duration::from_secs(2), stops.next())
        .await
        .expect("a stop for the goal given up")
        .unwrap()
        .unwrap();
    eprintln!(
        "(d) goal given up unacknowledged, its stop received {:.0} ms after the goal",
        ms(t_goal.elapsed())
    );
    assert!(!backend.stop_confirmed());
    // Let that stop's repeats run out, and drain them.
    tokio::time::sleep(Duration::from_millis(700)).await;
    while tokio::time::timeout(Duration::from_millis(150), stops.next())
        .await
        .is_ok()
    {}

    // A goal acknowledged, then interrupted: the controller never confirms.
    backend.start_skill(&reach).unwrap();
    let id = backend.goal_id().unwrap();
    let running = format!(r#"{{"goal_id":"{id}","state":"running","waypoint":1,"n_waypoints":4}}"#);
    while !backend.goal_acknowledged() {
        status
            .publish(&StdString {
                data: running.clone(),
            })
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let t_stop = Instant::now();
    backend.interrupt();
    let unconfirmed = SkillStatus::Running {
        skill: SkillName::Reaching,
        waypoint: 1,
        n_waypoints: 4,
    };
    assert_eq!(backend.status(), unconfirmed);
    assert!(!backend.stop_confirmed());
    // The session's guard: interrupt, then advance for a bounded time. Still running.
    let s = tokio::task::block_in_place(|| backend.advance(0.3));
    assert_eq!(s, unconfirmed);
    // Repeated meanwhile, then given up: still running, the error names the stop topic.
    let mut n_stops = 0;
    while tokio::time::timeout(Duration::from_millis(300), stops.next())
        .await
        .is_ok()
    {
        n_stops += 1;
    }
    assert!(
        n_stops >= 3,
        "the unconfirmed stop went out {n_stops} times"
    );
    assert_eq!(backend.status(), unconfirmed);
    assert!(!backend.stop_confirmed());
    let e = backend.last_error().unwrap().to_string();
    assert!(
        e.contains("no controller answered on /mute/skill/stop"),
        "{e}"
    );
    assert!(matches!(
        backend.start_skill(&reach),
        Err(SkillError::Busy { .. })
    ));
    eprintln!(
        "(d) interrupt() unconfirmed: still Running {:.0} ms later, the stop sent {n_stops} times",
        ms(t_stop.elapsed())
    );
    // A late confirmation ends it.
    status
        .publish(&StdString {
            data: format!(r#"{{"goal_id":"{id}","state":"interrupted","waypoint":2}}"#),
        })
        .await
        .unwrap();
    let s = backend.wait_settled(Duration::from_secs(5)).await;
    assert_eq!(
        s,
        SkillStatus::Interrupted {
            skill: SkillName::Reaching,
            waypoint: 2
        }
    );
    assert!(backend.stop_confirmed());
    // Nothing running: a drop sends no stop.
    drop(backend);
    assert!(
        tokio::time::timeout(Duration::from_millis(300), stops.next())
            .await
            .is_err(),
        "a stop on a drop with nothing running"
    );
}
