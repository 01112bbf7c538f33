//! `gridlock demo`: the service and a simulated network together, with what it registers
//! printed as it goes.

use std::io::Write;

use clap::Args;

use crate::domain::params::{Datum, Param};
use crate::simulate::{ParamError, Scenario};

use super::CliError;
use super::serve::shutdown_signal;

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Data seconds per wall-clock second.
    #[arg(long, default_value_t = 30.0)]
    pub(crate) speed: f64,
    /// Data seconds to stream (at most the scenario's length).
    #[arg(long, default_value_t = 1500.0)]
    pub(crate) duration: f64,
    /// HTTP address of the demo service (dashboard and API).
    #[arg(long, default_value = "127.0.0.1:0")]
    pub(crate) http: String,
    /// Keep serving after the stream ends, until Ctrl-C.
    #[arg(long)]
    pub(crate) linger: bool,
}

/// Prints a line, ignoring a closed stdout (a demo piped into `head` must not panic).
macro_rules! say {
    ($($arg:tt)*) => {{
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

/// The five-radar scenario, embedded so the demo needs no files.
pub(super) const DEMO_SCENARIO: &str = include_str!("../../config/scenarios/five-radar.toml");

pub async fn demo(args: &DemoArgs) -> Result<(), CliError> {
    let mut scenario = Scenario::parse(DEMO_SCENARIO, "five-radar (embedded)", None)?;
    let dir = std::env::temp_dir().join(format!("gridlock-demo-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| CliError::Io(e.to_string()))?;
    let db = dir.join("gridlock.db");
    let mut config = scenario.config.clone();
    config.server.http = args.http.clone();
    config.server.tcp = "127.0.0.1:0".into();
    config.server.database = format!("sqlite://{}", db.display());
    config.network.registration.interval_s = 2.0;
    scenario.config = config.clone();
    let output = scenario.run();
    let listeners = crate::runtime::Listeners::bind(&config)
        .await
        .map_err(|e| CliError::Io(e.to_string()))?;
    let running = crate::runtime::start(config.clone(), listeners, None)
        .await
        .map_err(|e| CliError::Io(e.to_string()))?;
    say!(
        "gridlock demo: five radars (A master, GPS-calibrated; E chained), {} plots",
        output.plots.len()
    );
    say!("  dashboard: http://{}/", running.http_addr);
    say!(
        "  API:      http://{}/api/v1/biases   (also /radars /tracks /quality /runs /metrics)",
        running.http_addr
    );
    say!("  plots:    NDJSON over tcp://{}", running.tcp_addr);
    say!("  database: {}", db.display());
    say!(
        "  streaming {:.0} s of data at {}x; Ctrl-C to stop\n",
        args.duration,
        args.speed
    );

    let stop = shutdown_signal();
    tokio::pin!(stop);
    let interrupted = stream(&running, &output, &config.network, args, &mut stop).await?;
    let t0 = output.plots.first().map_or(0.0, |p| p.time_s);
    // The final run sees everything that was streamed (bounded wait: the consumer is fast).
    let streamed = output
        .plots
        .iter()
        .take_while(|p| p.time_s - t0 <= args.duration)
        .count() as u64;
    for _ in 0..500 {
        let received = running.plots_accepted();
        let queued = running.sink.queue_depth();
        if interrupted || (received >= streamed && queued == 0) {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    if let Err(e) = running
        .runs
        .run(crate::storage::Trigger::Manual, Some("demo".into()))
        .await
    {
        eprintln!("final run failed: {e}");
    }
    say!(
        "{}",
        demo_table(
            &running,
            &output.truth,
            output
                .plots
                .get((streamed as usize).saturating_sub(1))
                .map_or(0.0, |p| p.time_s - t0)
        )
        .await
    );
    if args.linger && !interrupted {
        say!(
            "stream finished; still serving http://{}/ until Ctrl-C",
            running.http_addr
        );
        stop.await;
    }
    running.stop().await;
    say!("done; the database stays at {}", db.display());
    Ok(())
}

/// Streams the scenario's plots over TCP at the demo's speed (its references straight to
/// the ingest queue), printing the table every 10 s: true when interrupted.
async fn stream(
    running: &crate::runtime::Running,
    output: &crate::simulate::SimOutput,
    network: &crate::network::Network,
    args: &DemoArgs,
    stop: &mut std::pin::Pin<&mut impl std::future::Future<Output = ()>>,
) -> Result<bool, CliError> {
    use tokio::io::AsyncWriteExt;
    let mut stream = tokio::net::TcpStream::connect(running.tcp_addr)
        .await
        .map_err(|e| CliError::Io(e.to_string()))?;
    let t0 = output.plots.first().map_or(0.0, |p| p.time_s);
    let wall0 = tokio::time::Instant::now();
    let mut refs = output.references.iter().peekable();
    let mut next_table = 10.0;
    let mut interrupted = false;
    for chunk in output
        .plots
        .iter()
        .take_while(|p| p.time_s - t0 <= args.duration)
        .collect::<Vec<_>>()
        .chunks(64)
    {
        let data_t = chunk[0].time_s - t0;
        let due = wall0 + std::time::Duration::from_secs_f64(data_t / args.speed.max(0.01));
        tokio::select! {
            _ = tokio::time::sleep_until(due) => {},
            _ = stop.as_mut() => {
                interrupted = true;
                break;
            }
        }
        let mut text = String::new();
        for p in chunk {
            text += &p.to_json(network);
            text.push('\n');
        }
        stream
            .write_all(text.as_bytes())
            .await
            .map_err(|e| CliError::Io(e.to_string()))?;
        // GPS/ADS-B references go straight to the ingest queue (in-process).
        let mut batch = Vec::new();
        while let Some(r) = refs.next_if(|r| r.time_s <= chunk[chunk.len() - 1].time_s) {
            batch.push(r.clone());
        }
        if !batch.is_empty() {
            running
                .sink
                .submit(crate::ingest::Batch::References(batch))
                .await;
        }
        if wall0.elapsed().as_secs_f64() >= next_table {
            next_table += 10.0;
            say!("{}", demo_table(running, &output.truth, data_t).await);
        }
    }
    Ok(interrupted)
}

pub(super) async fn demo_table(
    running: &crate::runtime::Running,
    truth: &crate::simulate::Truth,
    data_t: f64,
) -> String {
    let estimates = running.runs.estimates();
    let config = running.sink.config();
    let mut s = format!(
        "data time +{data_t:.0} s\n  {:<6} {:<10} {:<17} {:<9} {:>22} {:>7} {:>22} {:>7} {:>12}\n",
        "radar",
        "against",
        "status",
        "datum",
        "range_offset_m",
        "truth",
        "azimuth_offset_deg",
        "truth",
        "worst err/σ"
    );
    for (i, r) in config.network.indexed_radars() {
        let t = truth.radars.get(&r.id).copied().unwrap_or_default();
        let Some(e) = estimates.latest(i).map(|s| &s.estimate) else {
            s += &format!("  {:<6} (no run yet)\n", r.id);
            continue;
        };
        // A value without a positive sigma shows as inf, never as a good fit.
        let worst = Param::ALL
            .into_iter()
            .filter_map(|p| {
                e.params.get(p).map(|estimate| ParamError {
                    param: p,
                    truth: t.get(p),
                    estimate,
                    sigma: e.sigma.get(p).unwrap_or(0.0),
                })
            })
            .map(|d| d.normalized().abs())
            .fold(0.0, f64::max);
        let cell =
            |v: Option<f64>, prec: usize| v.map_or_else(|| "-".into(), |v| format!("{v:.prec$}"));
        s += &format!(
            "  {:<6} {:<10} {:<17} {:<9} {:>12} ± {:>7} {:>7.1} {:>12} ± {:>7} {:>7.3} {:>12.1}\n",
            r.id,
            e.reference.as_deref().unwrap_or("-"),
            e.status.as_str(),
            e.datum.map_or("-", Datum::as_str),
            cell(e.params.range_offset_m, 1),
            cell(e.sigma.range_offset_m, 1),
            t.range_offset_m,
            cell(e.params.azimuth_offset_deg, 4),
            cell(e.sigma.azimuth_offset_deg, 4),
            t.azimuth_offset_deg,
            worst,
        );
    }
    if let Ok(q) = running
        .pipeline
        .quality(config, running.sink.corrections())
        .await
        && let (Some(raw), Some(corrected)) = (q.raw_median_m, q.corrected_median_m)
    {
        s += &format!(
            "  target splitting (median distance between radars' pictures of one target): raw {raw:.0} m, corrected {corrected:.0} m\n"
        );
    }
    s
}
