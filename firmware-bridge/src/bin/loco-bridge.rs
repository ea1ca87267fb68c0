//! `loco-bridge`: the locomotive's Raspberry Pi. Serves the controller's and the tools' sessions,
//! drives the Arduino, supervises itself ([`firmware_bridge::serve`]).
//!
//! - `loco-bridge --config loco-bridge.toml` runs the bridge until Ctrl-C or SIGTERM (systemd's
//!   stop), then brakes and closes its sessions;
//! - `loco-bridge keygen loco-1.key` writes a fresh pre-shared key (mode 0600) for the
//!   configuration's `key_file` and lab.toml's `key_file` of this locomotive.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use tokio::net::TcpListener;
use tracing::{info, warn};

use firmware_bridge::arduino_link::ArduinoLink;
use firmware_bridge::clock::MonotonicClock;
use firmware_bridge::config::{BridgeConfig, read_key_file, write_new_key_file};
use firmware_bridge::logging::{self, LIFECYCLE};
use firmware_bridge::node::BridgeNode;
use firmware_bridge::secure::Entropy;
use firmware_bridge::serve::Server;

#[derive(Debug, Parser)]
#[command(
    name = "loco-bridge",
    version,
    about = "The locomotive's bridge: shunting-order link, ATO controller, fail-safe, Arduino driver",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    /// The bridge's configuration (see loco-bridge.example.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Write a fresh random pre-shared key to FILE (mode 0600; an existing file is kept).
    Keygen { file: PathBuf },
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    logging::init();
    match (cli.command, cli.config) {
        (Some(Command::Keygen { file }), _) => keygen(&file),
        (None, Some(config)) => serve(&config),
        (None, None) => bail!("say --config FILE to run the bridge, or `keygen FILE`"),
    }
}

fn keygen(file: &Path) -> anyhow::Result<()> {
    write_new_key_file(file)?;
    println!(
        "wrote a new key to {}; copy it (mode 0600) to the lab's keys/ for lab.toml",
        file.display()
    );
    Ok(())
}

fn serve(config_path: &Path) -> anyhow::Result<()> {
    let config = BridgeConfig::load(config_path)?;
    let psk = read_key_file(&config.key_file)?;
    let arduino = ArduinoLink::serial(&config.arduino).with_context(|| {
        format!(
            "cannot start the Arduino threads for {}",
            config.arduino.port.display()
        )
    })?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    // A panic in the loop unwinds through the Arduino link, which brakes as it is dropped; it is
    // caught here so that the bridge exits with a failure (systemd restarts it) instead of
    // aborting half-way.
    let served = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        runtime.block_on(async {
            let listener = TcpListener::bind(config.listen)
                .await
                .with_context(|| format!("cannot listen on {}", config.listen))?;
            let node = BridgeNode::new(config.loco, psk, config.ato_config(), Entropy::Os);
            Server::new(node, MonotonicClock::start())
                .run(listener, arduino, shutdown_signal())
                .await
        })
    }));
    let Ok(counters) = served else {
        bail!("the serve loop panicked; the Arduino was told to brake as it unwound");
    };
    let counters = counters?;
    info!(target: LIFECYCLE, "stopped; {counters}");
    Ok(())
}

/// Completes on Ctrl-C or SIGTERM. A signal that cannot be watched is logged and never completes
/// on its own (the other one, or killing the process, still ends the bridge).
async fn shutdown_signal() {
    use tokio::signal::unix::{SignalKind, signal};
    let terminate = async {
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                term.recv().await;
            }
            Err(e) => {
                warn!("cannot watch SIGTERM: {e}");
                std::future::pending::<()>().await;
            }
        }
    };
    let interrupt = async {
        if let Err(e) = tokio::signal::ctrl_c().await {
            warn!("cannot watch Ctrl-C: {e}");
            std::future::pending::<()>().await;
        }
    };
    tokio::select! {
        () = terminate => info!(target: LIFECYCLE, "SIGTERM"),
        () = interrupt => info!(target: LIFECYCLE, "Ctrl-C"),
    }
}
