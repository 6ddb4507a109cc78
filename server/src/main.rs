//! `noir`: the NOIR brain-robot interface server.

use std::net::IpAddr;
use std::path::PathBuf;

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use noir_server::Config;
use noir_server::eval::{self, LineNoise, MiEvalOptions, SsvepEvalOptions, SsvepMethod};
use noir_server::recording::{self, convert};

/// NOIR: a brain-robot interface. EEG picks the object, the skill and where to act; a robot does it.
#[derive(Debug, Parser)]
#[command(name = "noir", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Serve the participant and experimenter pages and the websocket (the main job).
    ///
    /// Prints the participant URL, the experimenter URL and the experimenter token, then runs
    /// until SIGINT or SIGTERM, when it tells every page goodbye and exits.
    Serve {
        #[command(flatten)]
        config: ConfigArgs,
    },
    /// Load and validate the configuration, print it (token hidden), and exit.
    CheckConfig {
        #[command(flatten)]
        config: ConfigArgs,
    },
    /// Run a decoder over recorded trials (.npz) and report accuracy and decode time.
    ///
    /// Prints a table (per-class accuracy, confusion matrix) or, with --json, one JSON object.
    /// A progress bar is drawn on stderr when it is a terminal.
    Eval {
        #[command(subcommand)]
        which: EvalCommand,
    },
    /// Record an EEG source to an XDF file and print what the stream did.
    ///
    /// SOURCE is `sim` (the simulated participant), `file:PATH` (an EDF+ or .npz recording,
    /// replayed at real time unless --fast) or `lsl:PROP=VALUE` (e.g. lsl:type=EEG).
    Record {
        #[arg(long, value_name = "SOURCE")]
        source: String,
        /// Seconds of data to record (a shorter recording ends where it ends).
        #[arg(long)]
        seconds: f64,
        /// The XDF file to create (never overwritten).
        #[arg(long, value_name = "FILE.xdf")]
        out: PathBuf,
        /// Replay files as fast as possible on a virtual clock instead of at real time.
        #[arg(long)]
        fast: bool,
        /// Refuse a stream that lacks the configured channel sets or rate ([eeg] section).
        #[arg(long)]
        check: bool,
        #[command(flatten)]
        config: ConfigArgs,
    },
    /// Export a recorded session (XDF) as a BIDS 1.9 EEG dataset (EDF+ data file) into OUT.
    Export {
        #[command(subcommand)]
        which: ExportCommand,
    },
    /// BEHAVIOR task definitions.
    Bddl {
        #[command(subcommand)]
        which: BddlCommand,
    },
    /// The NOIR tasks in config/tasks.
    Tasks {
        #[command(subcommand)]
        which: TasksCommand,
    },
    /// Detect objects in a PNG image (SSD-MobileNetV2 by default) and print each detection's
    /// label, score and box in pixels, best first.
    Detect(DetectArgs),
    /// Run a whole session without a human: the simulated participant is calibrated (or its
    /// stored models reused) and solves the task by its brain signals on the simulated robot.
    ///
    /// Prints both page URLs, then the outcome; writes report.md, report.html, session.json and
    /// the XDF recording into --report. Exits 0 when the task's goal holds.
    // A later --task or --report wins, so `scripts/run --task PourTea` overrides its default.
    #[command(args_override_self = true)]
    Demo(DemoArgs),
    /// Stand in for a lab's robot: NOIR's reference controller with the task's simulator behind
    /// it, in real time. ROS 1: a node on the master of `[robot.ros]` (or, with --roscore, a
    /// roscore of its own); ROS 2 (--middleware ros2): the noir_msgs/action/Skill action on the
    /// DDS domain. Prints where, then runs until SIGINT or SIGTERM.
    ///
    /// Then a session on it: `NOIR_ROBOT__BACKEND=ros NOIR_ROBOT__ROS__MASTER_URI=URI noir
    /// demo --task NAME ...` (ROS 2: NOIR_ROBOT__ROS__TRANSPORT=ros2; add
    /// NOIR_ROBOT__ROS__ROBOT=tiago for a Tiago task).
    RobotSim {
        /// The task whose scene the robot stands in, e.g. WipeSpill.
        #[arg(long)]
        task: String,
        #[arg(long, default_value = "config/tasks")]
        tasks_dir: PathBuf,
        /// Start a roscore of its own on a free loopback port (ROS 1).
        #[arg(long)]
        roscore: bool,
        /// ROS 1 (the topic contract on a master) or ROS 2 (the noir_msgs/action/Skill action
        /// over DDS, on `[robot.ros.ros2] domain_id` or ROS_DOMAIN_ID).
        #[arg(long, value_enum, default_value_t = MiddlewareArg::Ros1)]
        middleware: MiddlewareArg,
        #[command(flatten)]
        config: ConfigArgs,
    },
    /// The paper's per-task table over sessions: reads each session.json `noir demo` or a
    /// dashboard session wrote (oldest first) and prints, per task, the sessions, how many
    /// solved it, the attempts until the first success, and the solved sessions' mean horizon,
    /// task time and human time share (Markdown; --json for one JSON array).
    Report {
        /// session.json files, oldest first.
        #[arg(required = true, value_name = "SESSION.json")]
        sessions: Vec<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Robot learning (the paper's few-shot object + skill retrieval).
    Learn {
        #[command(subcommand)]
        which: LearnCommand,
    },
    /// Convert a public dataset's own files into the .npz trial layout `noir eval` reads.
    Convert {
        #[command(subcommand)]
        which: ConvertCommand,
    },
}

#[derive(Debug, clap::Args)]
struct DemoArgs {
    /// The task (a <Name>.bddl + <Name>.toml in --tasks-dir), e.g. WipeSpill.
    #[arg(long)]
    task: String,
    #[arg(long, default_value = "config/tasks")]
    tasks_dir: PathBuf,
    /// `sim` (the simulated EEG participant), `replay` (real recorded trials answer the same
    /// scripted intent; `[replay]` names the sets) or `person` (a person on the EEG of `[eeg]
    /// source`, e.g. an LSL amplifier, deciding; the session runs as the dashboard's Start
    /// session runs it, once the experimenter acknowledges the photosensitivity warning there).
    #[arg(long, default_value = "sim")]
    participant: String,
    /// Open the participant page in headless Chromium (otherwise open the printed URL).
    #[arg(long)]
    headless: bool,
    /// Folder for the report and the recording (created if missing).
    #[arg(long, value_name = "DIR")]
    report: PathBuf,
    /// Calibrate even when the participant's stored models exist.
    #[arg(long)]
    recalibrate: bool,
    /// The reject-and-retry path: the first selection looks at this object by mistake.
    #[arg(long, value_name = "OBJECT_ID")]
    look_wrong_first: Option<String>,
    /// The interrupt path: clench SECONDS into executing step N (0-based), as `N:SECONDS`.
    #[arg(long, value_name = "N:SECONDS")]
    clench_during: Option<String>,
    /// Longest wait for the participant page, s.
    #[arg(long, default_value_t = 300.0)]
    page_timeout_s: f64,
    #[command(flatten)]
    config: ConfigArgs,
}

#[derive(Debug, Subcommand)]
enum LearnCommand {
    /// Render a task's few-shot dataset with the simulator camera (15 observations per
    /// object-skill pair and split), encode it with the frozen encoder, train the retrieval
    /// model on the training split and print its accuracy on each held-out split (base,
    /// position, pose, instance, context) next to a random and a nearest-class-mean baseline
    /// (Markdown; --json for one JSON object), then the one-shot point prediction's pixel
    /// errors per split next to random, random-on-mask and pixel-similarity baselines. See
    /// docs/learning.md.
    Eval(LearnEvalArgs),
    /// Train the retrieval model (the triplet MLP of [learn.retrieval]) on a participant's
    /// habits, the choices their sessions remembered (models_dir/PARTICIPANT/habits/), and keep
    /// it there: their later sessions rank scenes with it instead of the frozen features.
    Train {
        /// Whose habits [default: session.participant].
        #[arg(long)]
        participant: Option<String>,
        #[command(flatten)]
        config: ConfigArgs,
    },
}

#[derive(Debug, clap::Args)]
struct LearnEvalArgs {
    #[arg(long)]
    json: bool,
    /// Only the one-shot point prediction (no retrieval training).
    #[arg(long)]
    points_only: bool,
    /// A Franka task in --tasks-dir.
    #[arg(long, default_value = "CookPasta")]
    task: String,
    #[arg(long, default_value = "config/tasks")]
    tasks_dir: PathBuf,
    /// Training epochs [default: learn.retrieval.epochs, 100 as in the paper].
    #[arg(long, value_name = "N")]
    epochs: Option<usize>,
    /// Seeds the scene variations and the training.
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,
    /// Observations per object-skill pair in each split.
    #[arg(long, value_name = "N", default_value_t = 15)]
    per_label: usize,
    /// The ONNX encoder [default: learn.encoder.model, else efficientnet_lite0.onnx in the
    /// models folder (docs/models.md)].
    #[arg(long, value_name = "FILE.onnx")]
    model: Option<PathBuf>,
    /// A TOML file whose [learn] table configures the encoder and training (other tables
    /// ignored).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

#[allow(clippy::print_stdout, clippy::print_stderr)]
fn learn_eval(args: &LearnEvalArgs) -> anyhow::Result<()> {
    use noir_server::learning::dataset::DatasetConfig;
    use noir_server::learning::eval::EvalConfig;
    let mut learn = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            noir_learn::LearnConfig::from_toml(&text, path)?
        }
        None => noir_learn::LearnConfig::default(),
    };
    if let Some(epochs) = args.epochs {
        learn.retrieval.epochs = epochs;
    }
    if let Some(model) = &args.model {
        learn.encoder.model = Some(model.clone());
    }
    learn.retrieval.seed = args.seed;
    let config = EvalConfig {
        dataset: DatasetConfig {
            tasks_dir: args.tasks_dir.clone(),
            task: args.task.clone(),
            train_per_label: args.per_label,
            test_per_label: args.per_label,
            seed: args.seed,
            ..DatasetConfig::default()
        },
        learn,
    };
    if args.points_only {
        let report = noir_server::learning::eval::run_points(&config, |line| eprintln!("{line}"))?;
        if args.json {
            println!("{}", serde_json::to_string(&report)?);
        } else {
            print!("{}", report.markdown());
        }
        return Ok(());
    }
    let report = noir_server::learning::eval::run(&config, |line| eprintln!("{line}"))?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", report.markdown());
    }
    Ok(())
}

#[derive(Debug, Subcommand)]
enum TasksCommand {
    /// Run every task's reference solution in the Franka simulator and print per task
    /// whether its BDDL goal holds afterwards, the steps and the simulated time. Exits with
    /// status 1 when any task is unsolved.
    Check {
        /// The folder of <Name>.bddl + <Name>.toml tasks.
        #[arg(long, default_value = "config/tasks")]
        dir: PathBuf,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, Subcommand)]
enum BddlCommand {
    /// Parse BDDL problem files, or every *.bddl under folders, and report what parsed, each
    /// failure with file, line and column, and the object / init-atom / goal-atom totals.
    /// Exits with status 1 when any file failed.
    Check {
        #[arg(value_name = "PATH", required = true)]
        paths: Vec<PathBuf>,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, Subcommand)]
enum ExportCommand {
    /// BIDS-EEG: sub-S/[ses-E/]eeg/ with the EDF+, _eeg.json, _channels.tsv, _events.tsv.
    Bids {
        /// The session recorded by `noir record`.
        #[arg(value_name = "SESSION.xdf")]
        session_file: PathBuf,
        /// The BIDS dataset folder (created if missing; other subjects are kept).
        #[arg(value_name = "OUT")]
        out: PathBuf,
        #[arg(long, default_value = "01")]
        subject: String,
        #[arg(long)]
        session: Option<String>,
        #[arg(long, default_value = "noir")]
        task: String,
        #[arg(long)]
        run: Option<String>,
        /// PowerLineFrequency, Hz [default: the XDF's line_freq, else 50].
        #[arg(long, value_name = "HZ")]
        line_hz: Option<f64>,
        /// EEGReference [default: n/a].
        #[arg(long, default_value = "n/a")]
        reference: String,
        /// Data file format (only edf so far).
        #[arg(long, default_value = "edf", value_parser = ["edf"])]
        format: String,
        /// Replace this recording's files when the subject folder already holds files.
        #[arg(long)]
        overwrite: bool,
        /// The unit of EEG channels whose XDF header states none (V, mV, uV, nV); without it
        /// such channels are refused. A stated unit is always used as stated.
        #[arg(long, value_name = "UNIT")]
        assume_unit: Option<String>,
    },
}

#[derive(Debug, Subcommand)]
enum EvalCommand {
    /// SSVEP: CCA and FBCCA per trial; TRCA and ensemble TRCA (etrca) by k-fold cross-validation.
    Ssvep(SsvepArgs),
    /// Motor imagery: csp-qda, csp-lda, fbcsp or ts-lr, by k-fold cross-validation.
    Mi(MiArgs),
}

#[derive(Debug, clap::Args)]
struct MiArgs {
    /// Trials in the layout of shared/data/eeg/npz (X, y, fs, ch_names, ...).
    #[arg(long, value_name = "FILE")]
    npz: PathBuf,
    /// Decoder: csp-qda (the paper's), csp-lda, fbcsp or ts-lr.
    #[arg(long)]
    method: noir_decode::MiMethod,
    /// Folds of the cross-validation.
    #[arg(long, value_name = "K", default_value_t = 4)]
    folds: usize,
    /// Channels by name, comma-separated [default: every channel].
    #[arg(long, value_name = "NAMES", value_delimiter = ',')]
    channels: Option<Vec<String>>,
    #[command(flatten)]
    output: OutputArgs,
}

#[derive(Debug, clap::Args)]
struct SsvepArgs {
    /// Trials in the layout of shared/data/eeg/npz (X, y, fs, freqs, ch_names, ...).
    #[arg(long, value_name = "FILE")]
    npz: PathBuf,
    /// Decoder: cca, fbcca, trca or etrca.
    #[arg(long)]
    method: SsvepMethod,
    /// Window length, seconds: samples [round(S*fs), round(S*fs) + round(W*fs)) of each trial.
    #[arg(long, value_name = "W")]
    window_s: f64,
    /// Window start after the trial onset, seconds.
    #[arg(long, value_name = "S", default_value_t = 0.5)]
    offset_s: f64,
    /// Mains frequency to notch out, Hz [default: the file's meta line_freq, else no notch].
    #[arg(long, value_name = "HZ", conflicts_with = "no_notch")]
    line_hz: Option<f64>,
    /// Apply no mains notch.
    #[arg(long)]
    no_notch: bool,
    /// Folds of the cross-validation of trca and etrca.
    #[arg(long, value_name = "K", default_value_t = 4)]
    folds: usize,
    /// Channels by name, comma-separated, e.g. O1,O2 [default: the occipital ones].
    #[arg(long, value_name = "NAMES", value_delimiter = ',')]
    channels: Option<Vec<String>>,
    #[command(flatten)]
    output: OutputArgs,
}

#[derive(Debug, clap::Args)]
struct OutputArgs {
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Also write report.json, SVG figures and an index.md linking them into DIR.
    #[arg(long, value_name = "DIR")]
    report: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
enum ConvertCommand {
    /// Kolodziej et al. 2023 LED SSVEP (derived_npy/*.npy) into kolodziej_s{k}.npz, one per subject.
    Kolodziej {
        /// The dataset folder (holds derived_npy/).
        #[arg(long, value_name = "DIR")]
        dir: PathBuf,
        /// Where to write the .npz files.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// Marley DSI-24 LED SSVEP (EDF) into marley_t{1,2}.npz and marley_t{1,2}_rest.npz.
    Marley {
        /// The dataset folder (holds wearable_demo_trial1/ and wearable_demo_trial2/).
        #[arg(long, value_name = "DIR")]
        dir: PathBuf,
        /// Where to write the .npz files.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
}

#[derive(Debug, clap::Args)]
struct ConfigArgs {
    /// TOML file with keys overriding the embedded config/default.toml.
    /// NOIR_<SECTION>__<KEY> environment variables override both.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Override server.port (0 picks a free port).
    #[arg(long)]
    port: Option<u16>,
    /// Override server.bind.
    #[arg(long)]
    bind: Option<IpAddr>,
}

impl ConfigArgs {
    fn load(&self) -> Result<Config, noir_server::ConfigError> {
        let mut config = Config::from_process(self.config.as_deref())?;
        if let Some(port) = self.port {
            config.server.port = port;
        }
        if let Some(bind) = self.bind {
            config.server.bind = bind;
        }
        Ok(config)
    }
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // One line: the cause chain joined.
            #[allow(clippy::print_stderr)]
            {
                eprintln!("noir: {e:#}");
            }
            std::process::ExitCode::FAILURE
        }
    }
}

#[allow(clippy::print_stdout)]
fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::CheckConfig { config } => {
            let mut config = config.load()?;
            if !config.server.experimenter_token.is_empty() {
                config.server.experimenter_token = "(set, hidden)".into();
            }
            if !config.server.participant_pairing_code.is_empty() {
                config.server.participant_pairing_code = "(set, hidden)".into();
            }
            println!("{config:#?}");
            Ok(())
        }
        Command::Eval { which } => match which {
            EvalCommand::Ssvep(args) => eval_ssvep(&args),
            EvalCommand::Mi(args) => eval_mi(&args),
        },
        Command::Record {
            source,
            seconds,
            out,
            fast,
            check,
            config,
        } => {
            use noir_server::acquisition::{record, replay::Pace};
            anyhow::ensure!(
                seconds > 0.0 && seconds.is_finite(),
                "--seconds must be positive, got {seconds}"
            );
            let pace = if fast {
                Pace::AsFastAsPossible
            } else {
                Pace::RealTime
            };
            let mut src = record::open_source(&source, pace, seconds)?;
            if check {
                let eeg = config.load()?.eeg;
                noir_server::acquisition::check::stream_matches(src.info(), &eeg)?;
            }
            let s = record::record(src.as_mut(), seconds, &out)?;
            println!(
                "{}: {} samples of {} channels from {} (nominal {} Hz, measured {}), {} markers, {} gaps ({} samples missing), {} timestamp jumps, {} non-finite frames, {} drift reports",
                out.display(),
                s.samples,
                s.n_channels,
                s.stream,
                s.nominal_hz,
                s.measured_hz.map_or("n/a".into(), |m| format!("{m:.3} Hz")),
                s.markers,
                s.gaps,
                s.missing_samples,
                s.timestamp_jumps,
                s.non_finite,
                s.drift_reports
            );
            Ok(())
        }
        Command::Export {
            which:
                ExportCommand::Bids {
                    session_file,
                    out,
                    subject,
                    session,
                    task,
                    run,
                    line_hz,
                    reference,
                    format: _,
                    overwrite,
                    assume_unit,
                },
        } => {
            use noir_server::recording::bids;
            let opts = bids::BidsOptions {
                subject,
                session,
                task,
                run,
                line_hz,
                reference,
                format: bids::DataFormat::Edf,
                overwrite,
                assume_unit,
            };
            let e = bids::export(&session_file, &out, &opts)?;
            println!(
                "{}: {} channels, {} samples at {} Hz ({} padded), {} events ({} outside the EEG left out), line {} Hz",
                e.data_file.display(),
                e.n_channels,
                e.n_samples,
                e.sfreq_hz,
                e.padded,
                e.events,
                e.events_outside,
                e.line_hz
            );
            if !e.assumed_unit.is_empty() {
                println!(
                    "assumed unit (--assume-unit) for channels that state none: {}",
                    e.assumed_unit.join(", ")
                );
            }
            Ok(())
        }
        Command::Tasks {
            which: TasksCommand::Check { dir, json },
        } => {
            let results = noir_server::tasks::tasks_check::check_dir(&dir)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&results)?);
            } else {
                for r in &results {
                    println!(
                        "{:<14} solved {:<5}  steps {:>2}  sim_time_s {:>6.2}",
                        r.task, r.solved, r.steps, r.sim_time_s
                    );
                    for atom in r.failed_atoms.iter().flatten() {
                        println!("    {atom}");
                    }
                }
            }
            if results.iter().any(|r| !r.solved) {
                std::process::exit(1);
            }
            Ok(())
        }
        Command::Bddl {
            which: BddlCommand::Check { paths, json },
        } => {
            let report = noir_server::tasks::bddl_check::check_paths(&paths)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                println!(
                    "files {}  parsed {}  failed {}  objects {}  init_atoms {}  goal_atoms {}",
                    report.files,
                    report.parsed,
                    report.failed.len(),
                    report.objects,
                    report.init_atoms,
                    report.goal_atoms
                );
                for f in &report.failed {
                    println!("{}:{}:{}: {}", f.file, f.line, f.column, f.message);
                }
                for d in &report.domains_skipped {
                    println!("{d}: a domain definition, not a problem: skipped");
                }
            }
            if !report.failed.is_empty() {
                std::process::exit(1);
            }
            Ok(())
        }
        Command::Detect(args) => detect(&args),
        Command::Learn {
            which: LearnCommand::Eval(args),
        } => learn_eval(&args),
        Command::Learn {
            which:
                LearnCommand::Train {
                    participant,
                    config,
                },
        } => learn_train(participant.as_deref(), &config),
        Command::Convert { which } => {
            let (sets, out) = match which {
                ConvertCommand::Kolodziej { dir, out } => (convert::kolodziej(&dir)?, out),
                ConvertCommand::Marley { dir, out } => (convert::marley(&dir)?, out),
            };
            for (path, c) in convert::write_all(&out, &sets)?.iter().zip(&sets) {
                let t = &c.trials;
                println!(
                    "{}: {} trials, {} channels, {} samples at {} Hz, classes {}",
                    path.display(),
                    t.n_trials,
                    t.n_channels,
                    t.n_samples,
                    t.sfreq_hz,
                    t.class_names.join(" ")
                );
            }
            Ok(())
        }
        Command::Demo(args) => demo(&args),
        Command::RobotSim {
            task,
            tasks_dir,
            roscore,
            middleware,
            config,
        } => robot_sim(&task, &tasks_dir, roscore, middleware, &config),
        Command::Report { sessions, json } => {
            use noir_server::session::report;
            let mut metrics = Vec::with_capacity(sessions.len());
            for path in &sessions {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("cannot read {}", path.display()))?;
                #[derive(serde::Deserialize)]
                struct SessionFile {
                    metrics: report::Metrics,
                }
                let file: SessionFile = serde_json::from_str(&text).with_context(|| {
                    format!(
                        "{}: not a session.json with a `metrics` object",
                        path.display()
                    )
                })?;
                metrics.push(file.metrics);
            }
            let rows = report::summarize(&metrics);
            if json {
                println!("{}", serde_json::to_string_pretty(&rows)?);
            } else {
                print!("{}", report::summary_markdown(&rows));
            }
            Ok(())
        }
        Command::Serve { config } => {
            let config = config.load()?;
            init_tracing(&config.log.filter);
            let rt = tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .thread_name("noir-rt")
                .build()
                .context("cannot start the async runtime")?;
            rt.block_on(serve(config))
        }
    }
}

#[allow(clippy::print_stdout)]
fn learn_train(participant: Option<&str>, config: &ConfigArgs) -> anyhow::Result<()> {
    use noir_server::session::habits::Habits;
    let config = config.load()?;
    let participant = participant.unwrap_or(&config.session.participant);
    let encoder = noir_learn::OnnxEncoder::open(&config.learn.encoder)?;
    let mut habits = Habits::open(
        &config.session.models_dir,
        participant,
        Box::new(encoder),
        config.session.learning.clone(),
    )?;
    let n = habits.memory().len();
    let report = habits.train(&config.learn.retrieval).with_context(|| {
        format!("cannot train on the {n} remembered choices of participant {participant}")
    })?;
    println!(
        "trained on {} choices of {participant} ({} object-skill labels) in {:.1} s, final loss {:.3}; kept in {}",
        report.n_samples,
        report.n_labels,
        report.train_s,
        report.epoch_loss.last().copied().unwrap_or(f32::NAN),
        config
            .session
            .models_dir
            .join(participant)
            .join("habits")
            .join(noir_server::session::habits::RETRIEVAL_DIR)
            .display()
    );
    Ok(())
}

#[allow(clippy::print_stdout)]
fn robot_sim(
    task: &str,
    tasks_dir: &std::path::Path,
    own_roscore: bool,
    middleware: MiddlewareArg,
    config: &ConfigArgs,
) -> anyhow::Result<()> {
    use noir_server::session::stand_in;
    let config = config.load()?;
    init_tracing(&config.log.filter);
    let task = noir_server::tasks::tasks_check::load_task(tasks_dir, task)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("noir-rt")
        .build()
        .context("cannot start the async runtime")?;
    rt.block_on(async {
        let stop = StopSignals::install()?;
        let make = || Ok(noir_server::tasks::tasks_check::simulator(&task)?);
        if middleware == MiddlewareArg::Ros2 {
            anyhow::ensure!(!own_roscore, "--roscore is for --middleware ros1 (ROS 2 has no master)");
            let robot = stand_in::start_ros2_with_camera(&task, &config.robot.ros)?;
            let topics = config.robot.ros.check()?;
            println!(
                "robot-sim: {} ({:?}) on ROS 2 domain {} serving {} (noir_msgs/action/Skill)",
                task.name,
                robot.robot,
                robot.domain_id.unwrap_or_default(),
                topics.action
            );
            println!(
                "run a session on it: NOIR_ROBOT__BACKEND=ros NOIR_ROBOT__ROS__TRANSPORT=ros2 noir demo --task {} --report DIR",
                task.name
            );
            stop.wait().await;
            drop(robot);
            return anyhow::Ok(());
        }
        let robot = stand_in::start(make, &config.robot.ros, own_roscore).await?;
        println!(
            "robot-sim: {} ({:?}) on ROS master {} as node {}",
            task.name,
            robot.robot,
            robot.master_uri,
            stand_in::NODE_NAME
        );
        println!(
            "run a session on it: NOIR_ROBOT__BACKEND=ros NOIR_ROBOT__ROS__MASTER_URI={} noir demo --task {} --report DIR",
            robot.master_uri, task.name
        );
        stop.wait().await;
        drop(robot);
        anyhow::Ok(())
    })
}

#[allow(clippy::print_stdout)]
fn demo(args: &DemoArgs) -> anyhow::Result<()> {
    use noir_server::session::demo::{DemoOptions, DemoParticipant, run_demo};
    let config = args.config.load()?;
    init_tracing(&config.log.filter);
    let participant = match args.participant.as_str() {
        "sim" => DemoParticipant::Sim,
        "replay" => DemoParticipant::Replay,
        "person" => DemoParticipant::Person,
        other => anyhow::bail!("--participant {other:?}: use `sim`, `replay` or `person`"),
    };
    let clench_during = match &args.clench_during {
        None => None,
        Some(text) => {
            let parsed = text
                .split_once(':')
                .and_then(|(n, s)| Some((n.parse().ok()?, s.parse::<f64>().ok()?)))
                .filter(|(_, s)| s.is_finite() && *s >= 0.0);
            Some(parsed.with_context(|| {
                format!("--clench-during {text:?}: expected N:SECONDS, e.g. 0:2.5")
            })?)
        }
    };
    anyhow::ensure!(
        args.page_timeout_s.is_finite() && args.page_timeout_s > 0.0,
        "--page-timeout-s must be positive"
    );
    let opts = DemoOptions {
        task: args.task.clone(),
        tasks_dir: args.tasks_dir.clone(),
        participant,
        headless: args.headless,
        report_dir: args.report.clone(),
        recalibrate: args.recalibrate,
        first_look_wrong: args.look_wrong_first.clone(),
        clench_during,
        page_timeout: std::time::Duration::from_secs_f64(args.page_timeout_s),
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("noir-rt")
        .build()
        .context("cannot start the async runtime")?;
    let outcome = rt.block_on(run_demo(config, &opts, |participant, experimenter| {
        println!("participant page:  {participant}");
        println!("experimenter page: {experimenter}");
    }))?;
    println!(
        "task {}: {}",
        opts.task,
        if outcome.solved {
            "solved"
        } else {
            "not solved"
        }
    );
    if let Some(why) = &outcome.failure {
        println!("stopped: {why}");
    }
    println!("report: {}", outcome.report_md.display());
    println!("report: {}", outcome.report_html.display());
    println!("session: {}", outcome.session_json.display());
    if let Some(xdf) = &outcome.recording {
        println!("recording: {}", xdf.display());
    }
    anyhow::ensure!(outcome.solved, "the task's goal does not hold");
    Ok(())
}

/// A bar on stderr, hidden when stderr is not a terminal; fed `(done, total)`.
fn progress_bar() -> indicatif::ProgressBar {
    let bar =
        indicatif::ProgressBar::with_draw_target(None, indicatif::ProgressDrawTarget::stderr());
    let style = indicatif::ProgressStyle::with_template(
        "{msg} [{bar:40}] {pos}/{len} decisions, {elapsed} (eta {eta})",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    bar.set_style(style.progress_chars("=> "));
    bar
}

#[allow(clippy::print_stdout)]
fn eval_ssvep(args: &SsvepArgs) -> anyhow::Result<()> {
    let set = recording::read_trials(&args.npz)?;
    let line = match (args.no_notch, args.line_hz) {
        (true, _) => LineNoise::Off,
        (false, Some(hz)) => LineNoise::Hz(hz),
        (false, None) => LineNoise::FromRecording,
    };
    let opts = SsvepEvalOptions {
        method: args.method,
        window_s: args.window_s,
        offset_s: args.offset_s,
        line,
        folds: args.folds,
        channels: args.channels.clone(),
    };
    let bar = progress_bar();
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    bar.set_length(set.n_trials as u64);
    bar.set_message(format!("{} {} s", args.method, args.window_s));
    let report = eval::ssvep(&set, &opts, &progress)?;
    let sweep = match &args.output.report {
        Some(_) => {
            bar.set_message(format!("{} window sweep", args.method));
            bar.set_position(0);
            Some(eval::ssvep_window_sweep(&set, &opts, &progress)?)
        }
        None => None,
    };
    bar.finish_and_clear();
    if args.output.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", eval::table::ssvep(&report));
    }
    if let (Some(dir), Some(sweep)) = (&args.output.report, &sweep) {
        let files = eval::write_ssvep_report(dir, &report, sweep)?;
        if !args.output.json {
            println!("\nreport: {}", files.index_md.display());
        }
    }
    Ok(())
}

#[allow(clippy::print_stdout)]
fn eval_mi(args: &MiArgs) -> anyhow::Result<()> {
    let set = recording::read_trials(&args.npz)?;
    let opts = MiEvalOptions {
        method: args.method,
        folds: args.folds,
        channels: args.channels.clone(),
    };
    let bar = progress_bar();
    bar.set_length(set.n_trials as u64);
    bar.set_message(format!("{} {}-fold", args.method, args.folds));
    let report = eval::mi(&set, &opts, &|done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    if args.output.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", eval::table::mi(&report));
    }
    if let Some(dir) = &args.output.report {
        let files = eval::write_mi_report(dir, &report)?;
        if !args.output.json {
            println!("\nreport: {}", files.index_md.display());
        }
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
struct DetectArgs {
    /// The image (PNG, any colour type).
    #[arg(value_name = "IMAGE.png")]
    image: PathBuf,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Drop detections scoring below S, in [0, 1] [default: perception.score_min, 0.3].
    #[arg(long, value_name = "S")]
    min_score: Option<f32>,
    /// The ONNX model [default: perception.model, else ssd_oidv4.onnx in the models folder
    /// (docs/models.md)].
    #[arg(long, value_name = "FILE.onnx")]
    model: Option<PathBuf>,
    /// A TOML file whose [perception] table configures the detector (other tables ignored).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

#[allow(clippy::print_stdout)]
fn detect(args: &DetectArgs) -> anyhow::Result<()> {
    use noir_server::perception::{self, PerceptionConfig, RgbImage};
    let mut config = match &args.config {
        Some(path) => PerceptionConfig::from_file(path)?,
        None => PerceptionConfig::default(),
    };
    if let Some(s) = args.min_score {
        config.score_min = s;
    }
    if let Some(model) = &args.model {
        config.model = Some(model.clone());
    }
    let image = RgbImage::read_png(&args.image)?;
    let mut detector = perception::open_detector(&config)?;
    let t0 = std::time::Instant::now();
    let found = detector.detect(&image)?;
    let detect_ms = t0.elapsed().as_secs_f64() * 1e3;
    if args.json {
        let report = serde_json::json!({
            "image": args.image,
            "width_px": image.width_px(),
            "height_px": image.height_px(),
            "detector": detector.name(),
            "mask_kind": detector.mask_kind(),
            "score_min": config.score_min,
            "detect_ms": detect_ms,
            "detections": found,
        });
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    println!(
        "{}: {}×{} px, {}, {} detection{} at score >= {} in {detect_ms:.1} ms",
        args.image.display(),
        image.width_px(),
        image.height_px(),
        detector.name(),
        found.len(),
        if found.len() == 1 { "" } else { "s" },
        config.score_min
    );
    if !found.is_empty() {
        println!(
            "{:<20} {:>6} {:>9} {:>9} {:>9} {:>9}",
            "label", "score", "x_min_px", "y_min_px", "x_max_px", "y_max_px"
        );
    }
    for d in &found {
        let b = &d.bbox_px;
        println!(
            "{:<20} {:>6.3} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
            d.label, d.score, b.x_min_px, b.y_min_px, b.x_max_px, b.y_max_px
        );
    }
    Ok(())
}

#[allow(clippy::print_stdout)]
async fn serve(config: Config) -> anyhow::Result<()> {
    // Listen for signals before announcing the URLs: whoever reads them may signal at once.
    let stop = StopSignals::install()?;
    let handle = noir_server::start(&config).await?;
    println!("NOIR server listening on {}", handle.base_url());
    println!("  participant page:  {}", handle.participant_url());
    println!("  experimenter page: {}", handle.experimenter_url());
    println!("  experimenter token: {}", handle.experimenter_token());
    match handle.live().recorder().path() {
        Some(path) => println!("  recording:          {}", path.display()),
        None => println!("  recording:          off (recording.dir is empty)"),
    }
    println!("Press Ctrl-C to stop.");
    stop.wait().await;
    tracing::info!("shutting down");
    handle
        .shutdown()
        .await
        .context("server stopped with an error")?;
    tracing::info!("stopped");
    Ok(())
}

/// SIGINT and SIGTERM, registered up front.
struct StopSignals {
    interrupt: tokio::signal::unix::Signal,
    terminate: tokio::signal::unix::Signal,
}

impl StopSignals {
    fn install() -> anyhow::Result<Self> {
        use tokio::signal::unix::{SignalKind, signal};
        Ok(Self {
            interrupt: signal(SignalKind::interrupt()).context("cannot listen for SIGINT")?,
            terminate: signal(SignalKind::terminate()).context("cannot listen for SIGTERM")?,
        })
    }

    async fn wait(mut self) {
        tokio::select! {
            _ = self.interrupt.recv() => {}
            _ = self.terminate.recv() => {}
        }
    }
}

fn init_tracing(filter: &str) {
    // The filter was validated with the config.
    let filter = tracing_subscriber::EnvFilter::try_new(filter)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
}

/// `noir robot-sim --middleware`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum MiddlewareArg {
    Ros1,
    Ros2,
}
