//! `gridlock serve`: the service, until a signal stops it; and `gridlock openapi`.

use std::io::Write;
use std::path::PathBuf;

use clap::Args;

use crate::config::Config;

use super::CliError;

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Config file; every key can be overridden by GRIDLOCK_SECTION__KEY.
    #[arg(long, default_value = "config/default.toml")]
    pub(crate) config: PathBuf,
}

/// Waits for SIGINT or SIGTERM.
pub(crate) async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}

pub async fn serve(args: &ServeArgs) -> Result<(), CliError> {
    let config = Config::load(&args.config)?;
    if let Some(e) = config.network.flat_frame_error() {
        tracing::warn!("{e}");
    }
    // SIGHUP is caught before anything listens: a reload sent as soon as the service
    // answers must not meet the default action (terminate).
    #[cfg(unix)]
    let mut hangup = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup())
        .map_err(|e| CliError::Io(e.to_string()))?;
    let listeners = crate::runtime::Listeners::bind(&config)
        .await
        .map_err(|e| CliError::Io(format!("cannot bind: {e}")))?;
    let running = crate::runtime::start(config, listeners, Some(args.config.clone()))
        .await
        .map_err(|e| CliError::Io(e.to_string()))?;
    let stop = shutdown_signal();
    tokio::pin!(stop);
    loop {
        #[cfg(unix)]
        let reload = hangup.recv();
        #[cfg(not(unix))]
        let reload = std::future::pending::<Option<()>>();
        tokio::select! {
            _ = &mut stop => break,
            _ = reload => {
                // A bad file leaves the running configuration in force.
                if let Err(e) = running.reloader.reload_file(Some("SIGHUP")) {
                    tracing::error!(error = %e, "SIGHUP: configuration not reloaded");
                }
            }
        }
    }
    tracing::info!("shutting down");
    running.stop().await;
    Ok(())
}

pub fn print_openapi() -> Result<(), CliError> {
    let doc = serde_json::to_string_pretty(crate::api::openapi())
        .map_err(|e| CliError::Io(e.to_string()))?;
    writeln!(std::io::stdout(), "{doc}").map_err(|e| CliError::Io(e.to_string()))
}
