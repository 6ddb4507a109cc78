//! The session report: the paper's measures (task horizon, attempts, task time, human time
//! share; per stage decoding accuracy and Wolpaw ITR), the calibrations, the skills, and a
//! timeline, as Markdown and as HTML with an SVG timeline and confusion matrices.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use noir_session::{RecordKind, Stage};
use serde::{Deserialize, Serialize};

use super::driver::{DecisionRecord, SessionLog};

/// Wolpaw's bits per selection (the decoders' own, so the report and `noir eval` agree).
pub use noir_decode::stopping::wolpaw_bits;

/// One stage's decoding.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageMetrics {
    pub stage: String,
    pub n_decisions: usize,
    /// Decisions whose intent is known, and how many of those the decoder got right.
    pub n_known: usize,
    pub n_correct: usize,
    pub accuracy: Option<f64>,
    pub mean_time_s: f64,
    pub itr_bits_per_min: Option<f64>,
    /// `confusion[intended][decoded]`.
    pub confusion: Vec<Vec<usize>>,
}

/// The whole report's numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    pub task: String,
    pub solved: bool,
    /// Skills executed to completion (the paper's task horizon).
    pub horizon: usize,
    pub skills_run: usize,
    pub attempts_until_success: Option<usize>,
    pub task_time_s: f64,
    /// Decision and decoding time over the task time.
    pub human_time_share: f64,
    pub stages: Vec<StageMetrics>,
    /// The robot's learning (the paper's Fig. 6 measures); absent in older reports.
    #[serde(default)]
    pub learning: LearningMetrics,
}

/// How the robot's learning changed the decisions.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LearningMetrics {
    /// Rounds that reached a skill, and in how many the learner proposed one / it was accepted.
    pub n_rounds: usize,
    pub n_suggested: usize,
    pub n_accepted: usize,
    pub acceptance_rate: Option<f64>,
    /// Mean object-and-skill selection time, s: rounds settled by an accepted suggestion, and
    /// rounds decoded (SSVEP then MI, with their confirmations).
    pub selection_time_learned_s: Option<f64>,
    pub selection_time_decoded_s: Option<f64>,
    /// Mean cursor travel (image fractions plus height fraction) and steps, from a learned
    /// start and from the skill's default start.
    pub cursor_distance_learned: Option<f64>,
    pub cursor_distance_default: Option<f64>,
    pub cursor_steps_learned: Option<f64>,
    pub cursor_steps_default: Option<f64>,
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (n, sum) = values.fold((0usize, 0.0), |(n, s), v| (n + 1, s + v));
    (n > 0).then(|| sum / n as f64)
}

/// The learning measures of `log`.
pub fn learning_metrics(log: &SessionLog) -> LearningMetrics {
    let l = &log.learning;
    let selected: Vec<_> = l
        .rounds
        .iter()
        .filter(|r| r.selected_us.is_some())
        .collect();
    let time = |accepted: bool| {
        mean(
            selected
                .iter()
                .filter(|r| r.accepted == accepted)
                .filter_map(|r| r.selected_us.map(|t| (t - r.start_us) as f64 * 1e-6)),
        )
    };
    let n_suggested = l.rounds.iter().filter(|r| r.suggested.is_some()).count();
    let n_accepted = l.rounds.iter().filter(|r| r.accepted).count();
    let cursor = |learned: bool, f: fn(&super::driver::CursorRecord) -> f64| {
        mean(
            l.cursors
                .iter()
                .filter(|c| c.learned_start == learned)
                .map(f),
        )
    };
    LearningMetrics {
        n_rounds: l.rounds.len(),
        n_suggested,
        n_accepted,
        acceptance_rate: (n_suggested > 0).then(|| n_accepted as f64 / n_suggested as f64),
        selection_time_learned_s: time(true),
        selection_time_decoded_s: time(false),
        cursor_distance_learned: cursor(true, |c| c.distance()),
        cursor_distance_default: cursor(false, |c| c.distance()),
        cursor_steps_learned: cursor(true, |c| c.n_steps as f64),
        cursor_steps_default: cursor(false, |c| c.n_steps as f64),
    }
}

fn stage_metrics(stage: &str, decisions: &[&DecisionRecord]) -> StageMetrics {
    let n_options = decisions.iter().map(|d| d.n_options).max().unwrap_or(0);
    let mut confusion = vec![vec![0; n_options]; n_options];
    let (mut n_known, mut n_correct) = (0, 0);
    let mut time_s = 0.0;
    for d in decisions {
        time_s += (d.end_us - d.start_us) as f64 * 1e-6;
        if let Some(i) = d.intended {
            n_known += 1;
            n_correct += usize::from(i == d.decoded);
            if i < n_options && d.decoded < n_options {
                confusion[i][d.decoded] += 1;
            }
        }
    }
    let mean_time_s = if decisions.is_empty() {
        0.0
    } else {
        time_s / decisions.len() as f64
    };
    let accuracy = (n_known > 0).then(|| n_correct as f64 / n_known as f64);
    // Each decision carries the bits of its own number of options (one option carries none).
    let itr = accuracy.filter(|_| time_s > 0.0).map(|p| {
        let bits: f64 = decisions.iter().map(|d| wolpaw_bits(d.n_options, p)).sum();
        bits * 60.0 / time_s
    });
    StageMetrics {
        stage: stage.to_owned(),
        n_decisions: decisions.len(),
        n_known,
        n_correct,
        accuracy,
        mean_time_s,
        itr_bits_per_min: itr,
        confusion,
    }
}

/// The measures of a session.
pub fn metrics(log: &SessionLog) -> Metrics {
    let task_time_s = (log.end_us - log.start_us) as f64 * 1e-6;
    let mut by_stage: BTreeMap<&str, Vec<&DecisionRecord>> = BTreeMap::new();
    for d in &log.decisions {
        by_stage.entry(d.stage).or_default().push(d);
    }
    let order = ["what", "how", "where", "plane", "cursor", "confirm"];
    let stages = order
        .iter()
        .filter_map(|s| by_stage.get(s).map(|d| stage_metrics(s, d)))
        .collect();
    // Human time: from entering a decision stage to leaving it.
    let mut human_us = 0;
    let mut open: Option<i64> = None;
    for r in &log.records {
        if r.what != RecordKind::StageEntered {
            continue;
        }
        let deciding = matches!(
            r.stage,
            Stage::What | Stage::How | Stage::Where | Stage::Confirm
        );
        match (open, deciding) {
            (None, true) => open = Some(r.t_us),
            (Some(t), false) => {
                human_us += r.t_us - t;
                open = None;
            }
            _ => {}
        }
    }
    if let Some(t) = open {
        human_us += log.end_us - t;
    }
    let horizon = log
        .skills
        .iter()
        .filter(|s| s.outcome == "completed")
        .count();
    Metrics {
        task: log.task.clone(),
        solved: log.solved,
        horizon,
        skills_run: log.skills.len(),
        attempts_until_success: log.solved.then_some(1),
        task_time_s,
        human_time_share: if task_time_s > 0.0 {
            human_us as f64 * 1e-6 / task_time_s
        } else {
            0.0
        },
        stages,
        learning: learning_metrics(log),
    }
}

fn pct(v: Option<f64>) -> String {
    v.map_or("–".into(), |v| format!("{:.0}%", v * 100.0))
}

fn num(v: Option<f64>, digits: usize) -> String {
    v.map_or("–".into(), |v| format!("{v:.digits$}"))
}

/// The report as Markdown.
pub fn markdown(log: &SessionLog, m: &Metrics) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# NOIR session report: {}\n", m.task);
    if !log.eeg_source.is_empty() {
        let _ = writeln!(s, "EEG: {}\n", log.eeg_source);
    }
    if !log.robot.is_empty() {
        let _ = writeln!(s, "Robot: {}\n", log.robot);
    }
    let _ = writeln!(
        s,
        "| task | solved | horizon (skills) | skills run | attempts until success | task time (s) | human time share |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    let _ = writeln!(
        s,
        "| {} | {} | {} | {} | {} | {:.1} | {:.0}% |\n",
        m.task,
        if m.solved { "yes" } else { "no" },
        m.horizon,
        m.skills_run,
        m.attempts_until_success
            .map_or("–".into(), |a| a.to_string()),
        m.task_time_s,
        m.human_time_share * 100.0
    );
    if log.resumed_after_steps > 0 {
        let _ = writeln!(
            s,
            "Resumed from the journal after step {} (an earlier run was stopped); the measures \
             below cover this run.\n",
            log.resumed_after_steps
        );
    }
    let _ = writeln!(s, "## Calibration\n");
    let _ = writeln!(s, "| decoder | measure | value |\n|---|---|---|");
    let mo = &log.models;
    for (name, method, trials, accuracy) in [
        ("MI", &mo.mi_method, mo.mi_trials, mo.mi_cv_accuracy),
        (
            "MI 2-class",
            &mo.mi2_method,
            mo.mi2_trials,
            mo.mi2_cv_accuracy,
        ),
    ] {
        let _ = writeln!(
            s,
            "| {name} ({}) | 4-fold CV accuracy over {} trials | {} |",
            method.as_deref().unwrap_or("–"),
            trials.map_or("–".into(), |n| n.to_string()),
            pct(accuracy)
        );
    }
    if let Some(method) = &mo.ssvep_method {
        let _ = writeln!(
            s,
            "| SSVEP ({method}) | 4-fold CV accuracy over {} trials | {} |",
            mo.ssvep_trials.map_or("–".into(), |n| n.to_string()),
            pct(mo.ssvep_cv_accuracy)
        );
    }
    let _ = writeln!(
        s,
        "| EMG | clench / rest margin | {} |\n",
        num(log.models.emg_margin, 2)
    );
    let _ = writeln!(s, "## Decoding per stage (task time)\n");
    let _ = writeln!(
        s,
        "| stage | decisions | accuracy | mean time (s) | ITR (bits/min) |\n|---|---|---|---|---|"
    );
    for st in &m.stages {
        let _ = writeln!(
            s,
            "| {} | {} | {} ({}/{}) | {:.1} | {} |",
            st.stage,
            st.n_decisions,
            pct(st.accuracy),
            st.n_correct,
            st.n_known,
            st.mean_time_s,
            num(st.itr_bits_per_min, 1)
        );
    }
    let lm = &m.learning;
    let _ = writeln!(s, "\n## Learning\n");
    let _ = writeln!(
        s,
        "{}\n",
        if log.learning.status.is_empty() {
            "off"
        } else {
            &log.learning.status
        }
    );
    let _ = writeln!(
        s,
        "Suggestions: {} of {} rounds, {} accepted ({}).\n",
        lm.n_suggested,
        lm.n_rounds,
        lm.n_accepted,
        pct(lm.acceptance_rate)
    );
    let _ = writeln!(
        s,
        "| measure | with learning | without |\n|---|---|---|\n\
         | object + skill selection time (s) | {} | {} |\n\
         | cursor travel (image fractions) | {} | {} |\n\
         | cursor steps | {} | {} |",
        num(lm.selection_time_learned_s, 1),
        num(lm.selection_time_decoded_s, 1),
        num(lm.cursor_distance_learned, 3),
        num(lm.cursor_distance_default, 3),
        num(lm.cursor_steps_learned, 1),
        num(lm.cursor_steps_default, 1),
    );
    let _ = writeln!(s, "\n## Skills\n");
    let _ = writeln!(
        s,
        "| # | skill | object | start (s) | duration (s) | outcome |\n|---|---|---|---|---|---|"
    );
    for (i, k) in log.skills.iter().enumerate() {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.1} | {:.1} | {} |",
            i + 1,
            k.skill,
            k.object_id,
            (k.start_us - log.start_us) as f64 * 1e-6,
            (k.end_us - k.start_us) as f64 * 1e-6,
            k.outcome
        );
    }
    for k in &log.skills {
        if let Some(t) = &k.interrupt {
            let _ = writeln!(
                s,
                "\nA clench stopped {} {:.0} ms after the EEG that showed it (decided after {:.0} ms).",
                k.skill,
                (t.stopped_us - t.window_end_us) as f64 * 1e-3,
                (t.detected_us - t.window_end_us) as f64 * 1e-3
            );
        }
    }
    let _ = writeln!(s, "\n## Goal\n");
    for (atom, holds) in &log.goal_atoms {
        let _ = writeln!(
            s,
            "- `{atom}`: {}",
            if *holds { "holds" } else { "does not hold" }
        );
    }
    let _ = writeln!(s, "\n## Timeline\n");
    for r in &log.records {
        if matches!(r.what, RecordKind::Ignored { .. }) {
            continue;
        }
        let what = serde_json::to_string(&r.what).unwrap_or_default();
        let _ = writeln!(
            s,
            "- {:>7.2} s `{:?}` {what}",
            (r.t_us - log.start_us) as f64 * 1e-6,
            r.stage
        );
    }
    s
}

fn esc(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn stage_colour(stage: Stage) -> &'static str {
    match stage {
        Stage::What => "#4e79a7",
        Stage::How => "#f28e2b",
        Stage::Where => "#59a14f",
        Stage::Confirm => "#e15759",
        Stage::Execute | Stage::Interrupting => "#76b7b2",
        Stage::CheckGoal => "#edc948",
        _ => "#bab0ac",
    }
}

/// The timeline of stages as an SVG strip.
fn timeline_svg(log: &SessionLog) -> String {
    let total_us = (log.end_us - log.start_us).max(1) as f64;
    let width = 900.0;
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"60\" role=\"img\" aria-label=\"stage timeline\">"
    );
    let entered: Vec<_> = log
        .records
        .iter()
        .filter(|r| r.what == RecordKind::StageEntered)
        .collect();
    for (i, r) in entered.iter().enumerate() {
        let end = entered.get(i + 1).map_or(log.end_us, |n| n.t_us);
        let x = (r.t_us - log.start_us) as f64 / total_us * width;
        let w = ((end - r.t_us) as f64 / total_us * width).max(0.5);
        let _ = write!(
            svg,
            "<rect x=\"{x:.1}\" y=\"5\" width=\"{w:.1}\" height=\"30\" fill=\"{}\"><title>{:?} at {:.1} s</title></rect>",
            stage_colour(r.stage),
            r.stage,
            (r.t_us - log.start_us) as f64 * 1e-6
        );
    }
    let _ = write!(
        svg,
        "<text x=\"0\" y=\"55\" font-size=\"12\">0 s</text><text x=\"{:.0}\" y=\"55\" font-size=\"12\" text-anchor=\"end\">{:.0} s</text></svg>",
        width,
        total_us * 1e-6
    );
    svg
}

fn confusion_table(st: &StageMetrics) -> String {
    let mut t = format!(
        "<table><caption>{} (rows: intended, columns: decoded)</caption><tr><th></th>",
        esc(&st.stage)
    );
    for j in 0..st.confusion.len() {
        let _ = write!(t, "<th>{j}</th>");
    }
    t.push_str("</tr>");
    for (i, row) in st.confusion.iter().enumerate() {
        let _ = write!(t, "<tr><th>{i}</th>");
        for c in row {
            let _ = write!(t, "<td>{c}</td>");
        }
        t.push_str("</tr>");
    }
    t.push_str("</table>");
    t
}

/// The report as one self-contained HTML page.
pub fn html(log: &SessionLog, m: &Metrics) -> String {
    let md = markdown(log, m);
    let mut body = String::new();
    // The tables and lists of the Markdown, rendered simply (no Markdown library needed for
    // this fixed shape).
    let mut in_table = false;
    let mut in_list = false;
    for line in md.lines() {
        let close = |body: &mut String, in_table: &mut bool, in_list: &mut bool| {
            if *in_table {
                body.push_str("</table>\n");
                *in_table = false;
            }
            if *in_list {
                body.push_str("</ul>\n");
                *in_list = false;
            }
        };
        if let Some(h) = line.strip_prefix("# ") {
            close(&mut body, &mut in_table, &mut in_list);
            let _ = writeln!(body, "<h1>{}</h1>", esc(h));
        } else if let Some(h) = line.strip_prefix("## ") {
            close(&mut body, &mut in_table, &mut in_list);
            let _ = writeln!(body, "<h2>{}</h2>", esc(h));
            if h == "Timeline" {
                body.push_str(&timeline_svg(log));
            }
            if h.starts_with("Decoding") {
                for st in &m.stages {
                    if st.n_known > 0 && st.stage != "cursor" {
                        body.push_str(&confusion_table(st));
                    }
                }
            }
        } else if line.starts_with('|') {
            if line.starts_with("|---") {
                continue;
            }
            let cells: Vec<&str> = line.trim_matches('|').split('|').map(str::trim).collect();
            let tag = if in_table { "td" } else { "th" };
            if !in_table {
                body.push_str("<table>");
                in_table = true;
            }
            body.push_str("<tr>");
            for c in cells {
                let _ = write!(body, "<{tag}>{}</{tag}>", esc(c));
            }
            body.push_str("</tr>\n");
        } else if let Some(item) = line.strip_prefix("- ") {
            if !in_list {
                body.push_str("<ul>");
                in_list = true;
            }
            let _ = writeln!(body, "<li>{}</li>", esc(&item.replace('`', "")));
        } else if line.trim().is_empty() {
            close(&mut body, &mut in_table, &mut in_list);
        } else {
            close(&mut body, &mut in_table, &mut in_list);
            let _ = writeln!(body, "<p>{}</p>", esc(line));
        }
    }
    if in_table {
        body.push_str("</table>");
    }
    if in_list {
        body.push_str("</ul>");
    }
    format!(
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>NOIR session: {}</title>\
         <style>body{{font-family:sans-serif;margin:2em;max-width:960px}}table{{border-collapse:collapse;margin:1em 0}}\
         td,th{{border:1px solid #ccc;padding:.3em .6em;text-align:left}}caption{{text-align:left;font-weight:bold}}</style>\
         </head><body>\n{body}</body></html>\n",
        esc(&m.task)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn session(task: &str, solved: bool, horizon: usize, time_s: f64) -> Metrics {
        Metrics {
            task: task.into(),
            solved,
            horizon,
            skills_run: horizon,
            attempts_until_success: solved.then_some(1),
            task_time_s: time_s,
            human_time_share: 0.5,
            stages: Vec::new(),
            learning: LearningMetrics::default(),
        }
    }

    #[test]
    fn tasks_are_summarized_over_sessions() {
        let rows = summarize(&[
            session("WipeSpill", false, 1, 50.0),
            session("PourTea", true, 3, 90.0),
            session("WipeSpill", true, 3, 100.0),
            session("WipeSpill", true, 5, 140.0),
        ]);
        assert_eq!(rows.len(), 2);
        let w = &rows[0];
        assert_eq!((w.task.as_str(), w.sessions, w.solved), ("WipeSpill", 3, 2));
        assert_eq!(w.attempts_until_first_success, Some(2));
        assert_eq!(w.mean_horizon, Some(4.0));
        assert_eq!(w.mean_task_time_s, Some(120.0));
        assert_eq!(rows[1].attempts_until_first_success, Some(1));
        let md = summary_markdown(&rows);
        assert!(
            md.contains("| WipeSpill | 3 | 2 | 2 | 4.0 | 120.0 | 50% |"),
            "{md}"
        );
    }

    #[test]
    fn stage_times_and_itr_follow_each_decisions_own_window() {
        // Dynamic stopping: "what" decisions of 2.5 s, 4 s and 11.5 s (ended early twice).
        let what = |start_s: f64, len_s: f64, decoded: usize| DecisionRecord {
            stage: "what",
            start_us: (start_s * 1e6) as i64,
            end_us: ((start_s + len_s) * 1e6) as i64,
            n_options: 4,
            decoded,
            intended: Some(0),
            scores: vec![0.5, 0.2, 0.1, 0.1],
        };
        let d = [what(0.0, 2.5, 0), what(10.0, 4.0, 0), what(20.0, 11.5, 1)];
        let m = stage_metrics("what", &d.iter().collect::<Vec<_>>());
        assert!((m.mean_time_s - 6.0).abs() < 1e-9, "{}", m.mean_time_s);
        let p = 2.0 / 3.0;
        assert_eq!(m.accuracy, Some(p));
        // Bits of the three decisions over their 18 s in all, not over three fixed windows.
        let want = 3.0 * wolpaw_bits(4, p) * 60.0 / 18.0;
        let itr = m.itr_bits_per_min.unwrap();
        assert!((itr - want).abs() < 1e-9, "{itr} vs {want}");
        assert_eq!(m.confusion[0], [2, 1, 0, 0]);
    }

    #[test]
    fn wolpaw_matches_the_formula() {
        // Perfect selection among 4: 2 bits.
        assert!((wolpaw_bits(4, 1.0) - 2.0).abs() < 1e-12);
        // Chance carries nothing.
        assert_eq!(wolpaw_bits(4, 0.25), 0.0);
        // 2 classes at 90%: 1 - H(0.9) = 0.531 bits.
        assert!((wolpaw_bits(2, 0.9) - 0.531).abs() < 1e-3);
    }
}

/// One task's row over several sessions (in the order given, oldest first).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskSummary {
    pub task: String,
    pub sessions: usize,
    pub solved: usize,
    /// Sessions up to and including the first that solved it.
    pub attempts_until_first_success: Option<usize>,
    /// Means over the solved sessions.
    pub mean_horizon: Option<f64>,
    pub mean_task_time_s: Option<f64>,
    pub mean_human_time_share: Option<f64>,
}

/// The paper's per-task table over sessions' measures, tasks in order of first appearance.
pub fn summarize(sessions: &[Metrics]) -> Vec<TaskSummary> {
    let mut tasks: Vec<String> = Vec::new();
    for m in sessions {
        if !tasks.contains(&m.task) {
            tasks.push(m.task.clone());
        }
    }
    tasks
        .into_iter()
        .map(|task| {
            let of: Vec<&Metrics> = sessions.iter().filter(|m| m.task == task).collect();
            let solved: Vec<&&Metrics> = of.iter().filter(|m| m.solved).collect();
            let mean = |f: &dyn Fn(&Metrics) -> f64| {
                (!solved.is_empty())
                    .then(|| solved.iter().map(|m| f(m)).sum::<f64>() / solved.len() as f64)
            };
            TaskSummary {
                sessions: of.len(),
                solved: solved.len(),
                attempts_until_first_success: of.iter().position(|m| m.solved).map(|i| i + 1),
                mean_horizon: mean(&|m| m.horizon as f64),
                mean_task_time_s: mean(&|m| m.task_time_s),
                mean_human_time_share: mean(&|m| m.human_time_share),
                task,
            }
        })
        .collect()
}

/// The per-task table as Markdown.
pub fn summary_markdown(rows: &[TaskSummary]) -> String {
    let mut s = String::from(
        "# NOIR sessions per task\n\n| task | sessions | solved | attempts until first success | \
         horizon (skills) | task time (s) | human time share |\n|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} |",
            r.task,
            r.sessions,
            r.solved,
            r.attempts_until_first_success
                .map_or("–".into(), |a| a.to_string()),
            num(r.mean_horizon, 1),
            num(r.mean_task_time_s, 1),
            pct(r.mean_human_time_share)
        );
    }
    s
}
