//! `noir`: the NOIR brain-robot interface server.

use std::net::IpAddr;
use std::path::PathBuf;

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use noir_server::Config;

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
            println!("{config:#?}");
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
async fn serve(config: Config) -> anyhow::Result<()> {
    // Listen for signals before announcing the URLs: whoever reads them may signal at once.
    let stop = StopSignals::install()?;
    let handle = noir_server::start(&config).await?;
    println!("NOIR server listening on {}", handle.base_url());
    println!("  participant page:  {}", handle.participant_url());
    println!("  experimenter page: {}", handle.experimenter_url());
    println!("  experimenter token: {}", handle.experimenter_token());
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
