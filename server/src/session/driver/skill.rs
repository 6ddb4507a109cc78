//! The skill worker: a skill running on the robot in real time on a thread of its own, and the
//! guard that halts the robot on every way out of a run (the run's end, a stop, a timeout, the
//! session task cancelled or unwinding). The guard is the only way a skill is started, so no
//! call site can forget the halt.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use noir_robot::backend::{RobotBackend, SkillStatus};
use noir_robot::error::SkillError;
use noir_robot::skills::SkillCommand;

use crate::hub::ServerClock;

/// Why a skill did not start.
#[derive(Debug, thiserror::Error)]
pub(super) enum StartError {
    /// The robot refused the command (and did not move).
    #[error(transparent)]
    Refused(#[from] SkillError),
    /// The skill started but no worker could watch it; it was halted at once.
    #[error("cannot start the skill worker thread (the robot was halted): {0}")]
    Worker(#[source] std::io::Error),
}

/// The robot's simulated time per real-time tick, s (a stop request waits at most this long).
pub(super) const TICK_S: f64 = 0.02;
/// After a stop request, how many ticks the robot has to report that it stands still before
/// the stop counts as unconfirmed (1 s of a real robot's time; a simulator halts at once).
const CONFIRM_TICKS: usize = 50;

/// Why the worker halted the robot before the skill ended by itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum HaltCause {
    /// The session asked (a clench, the experimenter's stop, a loss, a shutdown).
    Requested,
    /// The skill ran longer than its limit.
    TimedOut,
    /// The guard was dropped while the skill ran (the session task ended or unwound).
    Abandoned,
}

/// How a run ended, as the worker saw it.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct SkillEnd {
    /// The robot's last word on the skill.
    pub status: SkillStatus,
    /// Why the worker halted it, if it did.
    pub halt: Option<HaltCause>,
    /// When the robot was seen standing still after the halt, server clock, µs (`None`: not
    /// halted, or the halt was not confirmed).
    pub stopped_us: Option<i64>,
    /// A halt was asked for and the robot still reported the skill running after
    /// [`CONFIRM_TICKS`] ticks: nobody knows that it stopped.
    pub unconfirmed: bool,
}

type Robot = Arc<Mutex<dyn RobotBackend + Send>>;

fn lock(robot: &Robot) -> std::sync::MutexGuard<'_, dyn RobotBackend + Send + 'static> {
    // The robot must stay reachable for a halt, whatever panicked while holding it.
    robot
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Interrupt the robot and advance it until it reports the skill no longer running, for at most
/// [`CONFIRM_TICKS`] ticks: its status and whether it confirmed the stop.
fn halt(robot: &Robot) -> (SkillStatus, bool) {
    let mut r = lock(robot);
    r.interrupt();
    // The simulator acts on the request at its next step; a ROS robot when its controller
    // reports back.
    let mut status = r.advance(TICK_S);
    for _ in 0..CONFIRM_TICKS {
        if !status.is_running() {
            break;
        }
        status = r.advance(TICK_S);
    }
    let confirmed = !status.is_running();
    (status, confirmed)
}

/// A skill running on the robot. Dropping it while the skill runs halts the robot (the worker
/// thread does, within one tick, and confirms the stop); [`RunningSkill::finish`] waits for the
/// end of a run.
pub(super) struct RunningSkill {
    robot: Robot,
    stop: Arc<AtomicBool>,
    /// Set before `stop` when the guard is dropped mid-run.
    abandoned: Arc<AtomicBool>,
    /// Set by the worker once it has returned (ended by itself or halted).
    settled: Arc<AtomicBool>,
    done: Option<tokio::sync::oneshot::Receiver<SkillEnd>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl std::fmt::Debug for RunningSkill {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunningSkill")
            .field("stop", &self.stop)
            .field("settled", &self.settled)
            .finish_non_exhaustive()
    }
}

impl RunningSkill {
    /// Start `command` on `robot` and run it in real time on a named thread, for at most
    /// `timeout_s` of robot time; `alert` is told when a halt the session no longer waits for
    /// was not confirmed (the dashboard's log, where a person sees it).
    pub(super) fn start(
        robot: Robot,
        command: &SkillCommand,
        clock: ServerClock,
        timeout_s: f64,
        alert: impl Fn(String) + Send + 'static,
    ) -> Result<RunningSkill, StartError> {
        lock(&robot).start_skill(command)?;
        let stop = Arc::new(AtomicBool::new(false));
        let settled = Arc::new(AtomicBool::new(false));
        let abandoned = Arc::new(AtomicBool::new(false));
        let (tx, rx) = tokio::sync::oneshot::channel();
        let worker = Worker {
            robot: Arc::clone(&robot),
            stop: Arc::clone(&stop),
            abandoned: Arc::clone(&abandoned),
            settled: Arc::clone(&settled),
            clock,
            timeout_s,
        };
        let spawned = std::thread::Builder::new()
            .name("noir-skill".into())
            .spawn(move || {
                let end = worker.run();
                if end.unconfirmed && tx.is_closed() {
                    // Nobody waits for this run any more: say it where a person looks.
                    alert(format!(
                        "the robot did not confirm the stop of its skill (last status {:?}): \
                         check it by hand",
                        end.status
                    ));
                }
                let _ = tx.send(end);
            });
        let thread = match spawned {
            Ok(t) => t,
            Err(e) => {
                // No worker, no monitoring: the skill must not go on.
                let (status, confirmed) = halt(&robot);
                tracing::error!(?status, confirmed, "cannot start the skill worker: {e}");
                return Err(StartError::Worker(e));
            }
        };
        Ok(RunningSkill {
            robot,
            stop,
            abandoned,
            settled,
            done: Some(rx),
            thread: Some(thread),
        })
    }

    /// Ask the worker to halt the robot (idempotent; [`RunningSkill::finish`] gives the outcome).
    pub(super) fn request_stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }

    /// Wait until the run has ended (by itself, by a halt, or by a timeout). Cancel-safe: an
    /// abandoned wait leaves the run to the guard's drop.
    pub(super) async fn finish(&mut self) -> SkillEnd {
        let ended = match self.done.as_mut() {
            Some(rx) => rx.await.ok(),
            None => None,
        };
        self.done = None;
        match ended {
            Some(end) => end,
            None => {
                // The worker died without a word (it panicked): halt here.
                let (status, confirmed) = halt(&self.robot);
                SkillEnd {
                    status,
                    halt: Some(HaltCause::Abandoned),
                    stopped_us: None,
                    unconfirmed: !confirmed,
                }
            }
        }
    }
}

impl Drop for RunningSkill {
    fn drop(&mut self) {
        if self.settled.load(Ordering::SeqCst) {
            return;
        }
        // Abandoned mid-run: the worker halts the robot at its next tick and confirms (or
        // alerts). It is not joined, so a drop on an async task never blocks on the robot.
        self.abandoned.store(true, Ordering::SeqCst);
        self.stop.store(true, Ordering::SeqCst);
        if self.thread.as_ref().is_some_and(|t| t.is_finished())
            && !self.settled.load(Ordering::SeqCst)
        {
            // It is gone without settling (it panicked): nobody else will halt the robot.
            let (status, confirmed) = halt(&self.robot);
            if !confirmed {
                tracing::error!(
                    ?status,
                    "the robot did not confirm the stop of an abandoned skill"
                );
            }
        }
        tracing::warn!("a running skill was abandoned: its robot was told to halt");
    }
}

/// The thread's side of a run.
struct Worker {
    robot: Robot,
    stop: Arc<AtomicBool>,
    abandoned: Arc<AtomicBool>,
    settled: Arc<AtomicBool>,
    clock: ServerClock,
    timeout_s: f64,
}

impl Worker {
    fn run(self) -> SkillEnd {
        let end = self.advance_until_end();
        self.settled.store(true, Ordering::SeqCst);
        end
    }

    fn advance_until_end(&self) -> SkillEnd {
        let started = Instant::now();
        let mut sim_s = 0.0;
        loop {
            let cause = if self.abandoned.load(Ordering::SeqCst) {
                Some(HaltCause::Abandoned)
            } else if self.stop.load(Ordering::SeqCst) {
                Some(HaltCause::Requested)
            } else if sim_s > self.timeout_s {
                Some(HaltCause::TimedOut)
            } else {
                None
            };
            if let Some(cause) = cause {
                let (status, confirmed) = halt(&self.robot);
                return SkillEnd {
                    status,
                    halt: Some(cause),
                    stopped_us: confirmed.then(|| self.clock.now_us()),
                    unconfirmed: !confirmed,
                };
            }
            let status = lock(&self.robot).advance(TICK_S);
            sim_s += TICK_S;
            if !status.is_running() {
                return SkillEnd {
                    status,
                    halt: None,
                    stopped_us: None,
                    unconfirmed: false,
                };
            }
            // Real time: the participant watches it move and may stop it.
            let ahead = Duration::from_secs_f64(sim_s).saturating_sub(started.elapsed());
            std::thread::sleep(ahead);
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use std::path::Path;

    use noir_robot::FrankaSim;
    use noir_robot::backend::RobotState;
    use noir_robot::skills::{RobotKind, SkillSchema};

    use super::*;
    use crate::tasks::tasks_check::load_task;

    /// WipeSpill's simulated Franka and the first step of its reference solution (a pick that
    /// takes several seconds of robot time).
    fn franka() -> (FrankaSim, SkillCommand) {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/tasks");
        let task = load_task(&dir, "WipeSpill").unwrap();
        (
            FrankaSim::new(&task.scene).unwrap(),
            task.solution[0].clone(),
        )
    }

    fn shared<R: RobotBackend + Send + 'static>(r: R) -> Robot {
        Arc::new(Mutex::new(r))
    }

    /// `command` started on `robot` with a time limit of `timeout_s`, no alert.
    fn start(robot: &Robot, command: &SkillCommand, timeout_s: f64) -> RunningSkill {
        RunningSkill::start(
            Arc::clone(robot),
            command,
            ServerClock::default(),
            timeout_s,
            |_| {},
        )
        .unwrap()
    }

    fn skill_of(robot: &Robot) -> SkillStatus {
        lock(robot).state().skill
    }

    /// A fault: a robot whose controller never acts on a stop.
    struct Deaf(FrankaSim);

    impl RobotBackend for Deaf {
        fn robot(&self) -> RobotKind {
            self.0.robot()
        }
        fn skill_schemas(&self) -> Vec<SkillSchema> {
            self.0.skill_schemas()
        }
        fn start_skill(&mut self, command: &SkillCommand) -> Result<(), SkillError> {
            self.0.start_skill(command)
        }
        fn advance(&mut self, duration_s: f64) -> SkillStatus {
            self.0.advance(duration_s)
        }
        fn interrupt(&mut self) {}
        fn state(&self) -> RobotState {
            self.0.state()
        }
    }

    #[tokio::test]
    async fn a_skill_over_its_time_limit_is_halted_and_stays_still() {
        let (sim, pick) = franka();
        let robot = shared(sim);
        let mut run = start(&robot, &pick, 0.2);
        let end = run.finish().await;
        assert_eq!(end.halt, Some(HaltCause::TimedOut));
        assert!(!end.unconfirmed);
        assert!(end.stopped_us.is_some());
        assert!(
            matches!(end.status, SkillStatus::Interrupted { .. }),
            "{end:?}"
        );
        // Held: more time moves nothing.
        let before = lock(&robot).state().joints;
        lock(&robot).advance(0.5);
        let after = lock(&robot).state().joints;
        for (b, a) in before.iter().zip(&after) {
            assert!((b.position - a.position).abs() < 1e-6, "{} moved", b.name);
        }
    }

    #[tokio::test]
    async fn a_requested_stop_is_confirmed_by_the_robot() {
        let (sim, pick) = franka();
        let robot = shared(sim);
        let mut run = start(&robot, &pick, 30.0);
        tokio::time::sleep(Duration::from_millis(100)).await;
        assert!(skill_of(&robot).is_running());
        run.request_stop();
        let end = run.finish().await;
        assert_eq!(end.halt, Some(HaltCause::Requested));
        assert!(!end.unconfirmed && end.stopped_us.is_some(), "{end:?}");
        assert!(!skill_of(&robot).is_running());
    }

    /// Counts the robot time a skill moves after `asked` is set and before the robot is told to
    /// halt: the stop latency on the robot's own clock, whatever the machine's load.
    struct Watched {
        sim: FrankaSim,
        asked: Arc<AtomicBool>,
        interrupted: bool,
        moved_after_ask_s: Arc<Mutex<f64>>,
    }

    impl RobotBackend for Watched {
        fn robot(&self) -> RobotKind {
            self.sim.robot()
        }
        fn skill_schemas(&self) -> Vec<SkillSchema> {
            self.sim.skill_schemas()
        }
        fn start_skill(&mut self, command: &SkillCommand) -> Result<(), SkillError> {
            self.sim.start_skill(command)
        }
        fn advance(&mut self, duration_s: f64) -> SkillStatus {
            if self.asked.load(Ordering::SeqCst) && !self.interrupted {
                *self.moved_after_ask_s.lock().unwrap() += duration_s;
            }
            self.sim.advance(duration_s)
        }
        fn interrupt(&mut self) {
            self.interrupted = true;
            self.sim.interrupt();
        }
        fn state(&self) -> RobotState {
            self.sim.state()
        }
    }

    #[tokio::test]
    async fn a_stop_request_lets_the_robot_move_at_most_one_tick_of_robot_time() {
        // The safety bound on a virtual clock (issue 17): the session's wall-clock stop latency
        // depends on the machine's load and is only printed by the e2e tests.
        for _ in 0..20 {
            let (sim, pick) = franka();
            let asked = Arc::new(AtomicBool::new(false));
            let moved = Arc::new(Mutex::new(0.0));
            let robot = shared(Watched {
                sim,
                asked: Arc::clone(&asked),
                interrupted: false,
                moved_after_ask_s: Arc::clone(&moved),
            });
            let mut run = start(&robot, &pick, 30.0);
            tokio::time::sleep(Duration::from_millis(30)).await;
            assert!(skill_of(&robot).is_running());
            asked.store(true, Ordering::SeqCst);
            run.request_stop();
            let end = run.finish().await;
            assert_eq!(end.halt, Some(HaltCause::Requested));
            assert!(!end.unconfirmed, "{end:?}");
            let moved_s = *moved.lock().unwrap();
            assert!(
                moved_s <= TICK_S + 1e-12,
                "moved {moved_s} s of robot time after the stop request"
            );
        }
    }

    #[tokio::test]
    async fn dropping_a_running_skill_halts_the_robot() {
        let (sim, pick) = franka();
        let robot = shared(sim);
        let run = start(&robot, &pick, 30.0);
        tokio::time::sleep(Duration::from_millis(100)).await;
        assert!(skill_of(&robot).is_running());
        let dropped = Instant::now();
        drop(run);
        // The worker acts at its next tick (20 ms of robot time); allow a loaded machine.
        while skill_of(&robot).is_running() {
            assert!(
                dropped.elapsed() < Duration::from_secs(5),
                "still running after a drop"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        tracing::info!("halted {:?} after the drop", dropped.elapsed());
        assert!(matches!(skill_of(&robot), SkillStatus::Interrupted { .. }));
    }

    #[tokio::test]
    async fn a_cancelled_session_task_halts_the_robot() {
        let (sim, pick) = franka();
        let robot = shared(sim);
        let task_robot = Arc::clone(&robot);
        let session = tokio::spawn(async move {
            let mut run =
                RunningSkill::start(task_robot, &pick, ServerClock::default(), 30.0, |_| {})
                    .unwrap();
            run.finish().await
        });
        tokio::time::sleep(Duration::from_millis(100)).await;
        assert!(skill_of(&robot).is_running());
        session.abort();
        assert!(session.await.unwrap_err().is_cancelled());
        let aborted = Instant::now();
        while skill_of(&robot).is_running() {
            assert!(
                aborted.elapsed() < Duration::from_secs(5),
                "still running after an abort"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    #[tokio::test]
    async fn a_stop_the_robot_ignores_is_reported_unconfirmed() {
        let (sim, pick) = franka();
        let robot = shared(Deaf(sim));
        let mut run = start(&robot, &pick, 30.0);
        run.request_stop();
        let end = run.finish().await;
        assert_eq!(end.halt, Some(HaltCause::Requested));
        assert!(end.unconfirmed, "{end:?}");
        assert_eq!(end.stopped_us, None);
        assert!(end.status.is_running());
    }

    #[tokio::test]
    async fn an_abandoned_unconfirmed_stop_alerts() {
        let (sim, pick) = franka();
        let robot = shared(Deaf(sim));
        let (tx, rx) = std::sync::mpsc::channel();
        let run = RunningSkill::start(robot, &pick, ServerClock::default(), 30.0, move |text| {
            let _ = tx.send(text);
        })
        .unwrap();
        drop(run);
        let text = rx.recv_timeout(Duration::from_secs(10)).unwrap();
        assert!(text.contains("did not confirm the stop"), "{text}");
    }
}
